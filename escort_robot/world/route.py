"""A route through a venue: waypoints in world metres, corners rounded into arcs.

The robot drives along the route; the escortee and the crowd use its arc length ``s``
and lateral offset (positive to the left of the direction of travel) as a coordinate
system. Before the start and past the end the route continues straight, so a person
standing behind the robot at the start still has a well-defined ``s < 0``.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

_STEP_M = 0.1  # spacing of the dense samples


@dataclass(frozen=True, eq=False)
class Route:
    """Waypoints ``(x_m, y_m)`` in the world frame; corners become arcs of ``corner_radius_m``."""

    waypoints: tuple[tuple[float, float], ...]
    corner_radius_m: float = 3.0
    _xy: np.ndarray = field(init=False, repr=False)  # [M, 2] dense samples
    _s: np.ndarray = field(init=False, repr=False)  # [M] arc length of each sample
    _tangent: np.ndarray = field(init=False, repr=False)  # [M, 2] unit tangents
    _lists: tuple[list[float], ...] = field(init=False, repr=False)  # s, x, y, tx, ty

    def __post_init__(self) -> None:
        pts = np.asarray(self.waypoints, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2:
            raise ValueError("a route needs at least two (x_m, y_m) waypoints")
        if not np.all(np.isfinite(pts)):
            raise ValueError("route waypoints must be finite")
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        if np.any(seg < 1e-6):
            raise ValueError("consecutive route waypoints must differ")
        if self.corner_radius_m < 0:
            raise ValueError(f"corner_radius_m must be >= 0, got {self.corner_radius_m}")
        xy = _densify(pts, self.corner_radius_m)
        d = np.linalg.norm(np.diff(xy, axis=0), axis=1)
        keep = np.concatenate([[True], d > 1e-9])
        xy = xy[keep]
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
        tangent = np.gradient(xy, axis=0)
        tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
        object.__setattr__(self, "_xy", xy)
        object.__setattr__(self, "_s", s)
        object.__setattr__(self, "_tangent", tangent)
        # Plain lists for the scalar path: bisect + lerp is ~20x faster than np.interp
        # on one value, and people query the route several times per step.
        lists = (s.tolist(), xy[:, 0].tolist(), xy[:, 1].tolist(), *tangent.T.tolist())
        object.__setattr__(self, "_lists", lists)

    @classmethod
    def from_points(cls, points: Sequence[Sequence[float]], corner_radius_m: float = 3.0) -> Route:
        return cls(tuple((float(p[0]), float(p[1])) for p in points), corner_radius_m)

    @property
    def length_m(self) -> float:
        return float(self._s[-1])

    @property
    def dense_xy(self) -> np.ndarray:
        """[M, 2] samples every ~0.1 m along the rounded route (read-only view)."""
        v = self._xy.view()
        v.flags.writeable = False
        return v

    def points_at(self, s_m: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Positions and headings at arc lengths ``s_m`` (any shape): (x_m, y_m, heading_rad)."""
        s = np.asarray(s_m, dtype=float)
        x = np.interp(s, self._s, self._xy[:, 0])
        y = np.interp(s, self._s, self._xy[:, 1])
        tx = np.interp(s, self._s, self._tangent[:, 0])
        ty = np.interp(s, self._s, self._tangent[:, 1])
        # Straight continuation before the start and past the end.
        before = s < 0.0
        after = s > self._s[-1]
        if np.any(before):
            t0 = self._tangent[0]
            x = np.where(before, self._xy[0, 0] + s * t0[0], x)
            y = np.where(before, self._xy[0, 1] + s * t0[1], y)
        if np.any(after):
            t1 = self._tangent[-1]
            extra = s - self._s[-1]
            x = np.where(after, self._xy[-1, 0] + extra * t1[0], x)
            y = np.where(after, self._xy[-1, 1] + extra * t1[1], y)
        return x, y, np.arctan2(ty, tx)

    def point_at(self, s_m: float) -> tuple[float, float, float]:
        """(x_m, y_m, heading_rad) at arc length ``s_m``."""
        ss, xs, ys, txs, tys = self._lists
        s = float(s_m)
        if s <= 0.0:
            return xs[0] + s * txs[0], ys[0] + s * tys[0], math.atan2(tys[0], txs[0])
        if s >= ss[-1]:
            e = s - ss[-1]
            return xs[-1] + e * txs[-1], ys[-1] + e * tys[-1], math.atan2(tys[-1], txs[-1])
        i = bisect.bisect_right(ss, s) - 1
        f = (s - ss[i]) / (ss[i + 1] - ss[i])
        x = xs[i] + f * (xs[i + 1] - xs[i])
        y = ys[i] + f * (ys[i + 1] - ys[i])
        tx = txs[i] + f * (txs[i + 1] - txs[i])
        ty = tys[i] + f * (tys[i + 1] - tys[i])
        return x, y, math.atan2(ty, tx)

    def offset_point(self, s_m: float, lateral_m: float) -> tuple[float, float]:
        """World point ``lateral_m`` to the left of the route at ``s_m``."""
        x, y, h = self.point_at(s_m)
        return x - lateral_m * math.sin(h), y + lateral_m * math.cos(h)

    def project(
        self, x_m: float, y_m: float, s_hint_m: float | None = None, window_m: float = 8.0
    ) -> tuple[float, float]:
        """Nearest route coordinate of a point: (s_m, lateral_m, positive left).

        With ``s_hint_m`` only samples within ``window_m`` of it are searched, so a
        point is not snapped onto another leg of a route that passes near itself.
        """
        lo, hi = 0, len(self._s)
        if s_hint_m is not None:
            lo = int(np.searchsorted(self._s, s_hint_m - window_m))
            hi = int(np.searchsorted(self._s, s_hint_m + window_m)) + 1
            lo, hi = max(0, min(lo, len(self._s) - 1)), max(lo + 1, min(hi, len(self._s)))
        d2 = (self._xy[lo:hi, 0] - x_m) ** 2 + (self._xy[lo:hi, 1] - y_m) ** 2
        i = lo + int(np.argmin(d2))
        t = self._tangent[i]
        dx, dy = x_m - self._xy[i, 0], y_m - self._xy[i, 1]
        along = dx * t[0] + dy * t[1]
        lateral = t[0] * dy - t[1] * dx
        s = float(self._s[i] + along)
        if 0 < i < len(self._s) - 1:
            # Inside the route the along-track correction is at most one sample.
            s = float(np.clip(s, self._s[i - 1], self._s[i + 1]))
        return s, float(lateral)


def _densify(pts: np.ndarray, radius_m: float) -> np.ndarray:
    out: list[np.ndarray] = [pts[:1]]
    cursor = pts[0]
    for i in range(1, len(pts)):
        corner = pts[i]
        if i == len(pts) - 1:
            out.append(_line(cursor, corner))
            break
        a = corner - pts[i - 1]
        b = pts[i + 1] - corner
        la, lb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
        a, b = a / la, b / lb
        turn = math.atan2(a[0] * b[1] - a[1] * b[0], float(a @ b))
        if abs(turn) < 1e-3 or radius_m == 0.0:
            out.append(_line(cursor, corner))
            cursor = corner
            continue
        tangent_len = min(radius_m * math.tan(abs(turn) / 2), 0.45 * la, 0.45 * lb)
        r = tangent_len / math.tan(abs(turn) / 2)
        start = corner - a * tangent_len
        out.append(_line(cursor, start))
        left = np.array([-a[1], a[0]]) * (1.0 if turn > 0 else -1.0)
        centre = start + left * r
        phi0 = math.atan2(start[1] - centre[1], start[0] - centre[0])
        n = max(2, math.ceil(abs(turn) * r / _STEP_M))
        phis = phi0 + np.linspace(0.0, turn, n + 1)[1:]
        out.append(np.stack([centre[0] + r * np.cos(phis), centre[1] + r * np.sin(phis)], axis=1))
        cursor = corner + b * tangent_len
    return np.concatenate(out, axis=0)


def _line(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    n = max(1, math.ceil(float(np.linalg.norm(q - p)) / _STEP_M))
    t = np.linspace(0.0, 1.0, n + 1)[1:, None]
    return p[None, :] + t * (q - p)[None, :]
