"""Walls, shop fronts and pillars: static geometry built once per venue, drawn per frame.

Every wall is cut into pieces of at most PIECE_M so that sorting by distance (the
painter's algorithm) orders them correctly. A piece carries its details (skirting,
shop frames, glass, shelves, signs, doors, windows, hand rails) as quads in the wall's
plane, drawn right after the piece. A detail whose smaller side would be under
MIN_DETAIL_PX on screen is skipped: far shop fronts cost one quad, not twelve.

Pillars are prisms (square, or octagons for round ones) whose faces join the wall
pieces: one list of one-sided quads, back faces culled, sorted far to near.

Drawing goes into a uint16 index buffer; the colours live in a palette
(palette.Palette). The drawn quads are returned as ``Occluders`` so that people
standing behind them can be erased where they are covered.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from escort_robot.world.camera import PinholeCamera
from escort_robot.world.palette import SHIFT, Palette, to_draw_coords
from escort_robot.world.venue import Pillar, Storefront, Venue

PIECE_M = 2.0
MAX_DEPTH_M = 45.0
NEAR_CLIP_M = 0.1
MIN_DETAIL_PX = 2.0  # details whose smaller side is under this on screen are skipped

# A detail: (s0_m, s1_m, z0_m, z1_m, bgr, self_lit): a quad in the wall's plane, s along it.
# Self-lit details (glass, signs) keep some of their colour in dim zones.
_Detail = tuple[float, float, float, float, tuple[float, ...], bool]


@dataclass(frozen=True, slots=True)
class Occluders:
    """The quads drawn this frame, for erasing the people standing behind them.

    A quad hides a person where it covers them if the person is on its back side:
    (p - point) . normal < 0. That is exact for walls and for the faces of convex
    pillars, whatever the distances.
    """

    polys: list[np.ndarray]  # [K, 2] int32 draw coordinates (SHIFT bits), K >= 3
    bbox_px: np.ndarray  # [n, 4] int x0, y0, x1, y1 (inclusive whole pixels)
    point_xy: np.ndarray  # [n, 2] a point on each quad's plane
    normal_xy: np.ndarray  # [n, 2] unit normals pointing into free space

    def hiding(
        self, bbox_px: tuple[float, float, float, float], xy: tuple[float, float]
    ) -> np.ndarray:
        """Indices of the quads that hide part of a person with this box standing at xy."""
        if not self.polys:
            return np.zeros(0, np.int64)
        x0, y0, x1, y1 = bbox_px
        b = self.bbox_px
        overlap = (b[:, 2] >= x0) & (b[:, 0] <= x1) & (b[:, 3] >= y0) & (b[:, 1] <= y1)
        side = (xy[0] - self.point_xy[:, 0]) * self.normal_xy[:, 0] + (
            xy[1] - self.point_xy[:, 1]
        ) * self.normal_xy[:, 1]
        return np.flatnonzero(overlap & (side < -0.05))


def _storefront_details(f: Storefront, ceiling_m: float, rng: np.random.Generator) -> list[_Detail]:
    s0, s1 = f.s0_m, f.s1_m
    w = s1 - s0
    mid = 0.5 * (s0 + s1)
    frame = tuple(float(c) for c in f.frame_bgr)
    sign = tuple(float(c) for c in f.sign_bgr)
    interior = np.asarray(f.interior_bgr, float)
    top = min(3.6, ceiling_m - 0.3)
    out: list[_Detail] = []
    if f.kind == "shop":
        glass_top = min(2.7, top - 0.7)
        glass = tuple(0.55 * interior + 0.45 * np.array([120.0, 110.0, 95.0]))
        lit = tuple(np.clip(0.6 * interior + 0.4 * np.array([235.0, 240.0, 245.0]), 0, 255))
        out += [
            (s0, s1, 0.0, top, frame, False),
            (s0 + 0.1, s1 - 0.1, 0.06, glass_top, glass, True),
            (s0 + 0.1, s1 - 0.1, glass_top - 0.45, glass_top, lit, True),
            (s0 + 0.3, s1 - 0.3, 0.9, 0.97, tuple(0.5 * interior), True),
            (s0 + 0.3, s1 - 0.3, 1.6, 1.67, tuple(0.5 * interior), True),
        ]
        for _ in range(int(rng.integers(2, 5))):  # goods on the shelves
            a = float(rng.uniform(s0 + 0.3, s1 - 0.6))
            z = 0.97 if rng.random() < 0.5 else 1.67
            goods = tuple(float(c) for c in rng.integers(40, 230, size=3))
            out.append((a, a + float(rng.uniform(0.2, 0.5)), z, z + 0.3, goods, True))
        out += [
            (mid - 0.82, mid - 0.78, 0.06, glass_top, frame, False),
            (mid + 0.78, mid + 0.82, 0.06, glass_top, frame, False),
            (s0, s1, glass_top + 0.05, top - 0.05, sign, True),
            (s0 + 0.25 * w, s1 - 0.25 * w, glass_top + 0.2, top - 0.2, _ink(sign), True),
        ]
    elif f.kind == "door":
        leaf = tuple(np.clip(0.5 * interior + 0.5 * np.array([200.0, 200.0, 200.0]), 0, 255))
        out += [
            (s0, s1, 0.0, 2.25, frame, False),
            (s0 + 0.06, s1 - 0.06, 0.0, 2.19, leaf, False),
            (s0 + 0.3 * w, s1 - 0.3 * w, 1.3, 1.9, (90.0, 80.0, 70.0), False),
            (s1 - 0.2, s1 - 0.1, 1.0, 1.08, (40.0, 40.0, 40.0), False),
            (s1 + 0.12, s1 + 0.42, 1.5, 1.7, sign, False),
        ]
    elif f.kind == "window":
        sky = tuple(float(c) for c in rng.uniform([215, 205, 180], [245, 235, 215]))
        z0, z1 = 0.3, ceiling_m - 0.4
        out += [
            (s0, s1, z0, z1, frame, False),
            (s0 + 0.08, s1 - 0.08, z0 + 0.08, z1 - 0.08, sky, True),
            (s0 + 0.08, s1 - 0.08, z0 + 0.08, z0 + 0.9, tuple(0.8 * np.asarray(sky)), True),
            (s0 + 0.08, s1 - 0.08, 2.45, 2.53, frame, False),
        ]
        n_mullions = max(1, round(w / 1.5))
        for k in range(1, n_mullions):
            a = s0 + k * w / n_mullions
            out.append((a - 0.04, a + 0.04, z0, z1, frame, False))
    else:  # gate: glass doors under a dark board with yellow lettering
        out += [
            (s0 + 0.5, s1 - 0.5, 0.0, 2.4, (95.0, 85.0, 70.0), True),
            (mid - 0.03, mid + 0.03, 0.0, 2.4, frame, False),
            (s0 + 0.2, s0 + 1.9, 2.5, 3.1, (45.0, 40.0, 40.0), True),
            (s0 + 0.35, s0 + 1.2, 2.62, 2.98, (20.0, 200.0, 250.0), True),
        ]
    return out


def _ink(bgr: tuple[float, ...]) -> tuple[float, float, float]:
    luminance = 0.114 * bgr[0] + 0.587 * bgr[1] + 0.299 * bgr[2]
    return (245.0, 245.0, 245.0) if luminance < 150 else (30.0, 30.0, 30.0)


class WallScene:
    """Wall pieces, pillar faces and their details as flat arrays, projected each frame."""

    def __init__(self, venue: Venue) -> None:
        self.venue = venue
        style = venue.style
        height = venue.ceiling_height_m
        rng = np.random.default_rng(np.random.SeedSequence([venue.seed, 0x5C3E]))
        by_wall: dict[int, list[Storefront]] = {}
        for f in venue.storefronts:
            by_wall.setdefault(f.wall_index, []).append(f)
        corners: list[list[list[float]]] = []
        normals: list[tuple[float, float]] = []
        base: list[tuple[float, ...]] = []  # unlit colour of each quad
        lit_at: list[tuple[float, float]] = []  # where each quad takes its light from
        starts: list[int] = []
        det_corners: list[list[list[float]]] = []
        det_base: list[tuple[float, ...]] = []
        det_owner: list[int] = []
        det_self_lit: list[bool] = []
        det_size: list[float] = []
        for wi, wall in enumerate(venue.walls):
            length = wall.length_m
            ux, uy = (wall.x2_m - wall.x1_m) / length, (wall.y2_m - wall.y1_m) / length
            details: list[_Detail] = [(0.0, length, 0.0, 0.1, style.skirting_bgr, False)]
            if style.kind == "mall":
                details.append((0.0, length, height - 0.35, height, (0.0, 0.0, 0.0), False))
            if style.kind == "hospital":
                details.append((0.0, length, 0.85, 0.93, (60.0, 110.0, 150.0), False))
            for f in by_wall.get(wi, []):
                details += _storefront_details(f, height, rng)
            wall_bgr = tuple(float(c) for c in venue.rooms[wall.room_index].wall_bgr)
            cornice = tuple(0.85 * c for c in wall_bgr)
            n = max(1, math.ceil(length / PIECE_M))
            for k in range(n):
                a, b = k * length / n, (k + 1) * length / n
                pa = (wall.x1_m + ux * a, wall.y1_m + uy * a)
                pb = (wall.x1_m + ux * b, wall.y1_m + uy * b)
                lit_at.append(
                    (
                        (pa[0] + pb[0]) / 2 + 0.3 * wall.normal_x,
                        (pa[1] + pb[1]) / 2 + 0.3 * wall.normal_y,
                    )
                )
                starts.append(len(det_base))
                corners.append([[*pa, 0.0], [*pb, 0.0], [*pb, height], [*pa, height]])
                normals.append((wall.normal_x, wall.normal_y))
                base.append(wall_bgr)
                for s0, s1, z0, z1, bgr, self_lit in details:
                    c0, c1 = max(s0, a), min(s1, b)
                    if c1 - c0 < 0.005:
                        continue
                    p0 = (wall.x1_m + ux * c0, wall.y1_m + uy * c0)
                    p1 = (wall.x1_m + ux * c1, wall.y1_m + uy * c1)
                    det_corners.append([[*p0, z0], [*p1, z0], [*p1, z1], [*p0, z1]])
                    det_base.append(cornice if bgr == (0.0, 0.0, 0.0) else bgr)
                    det_owner.append(len(corners) - 1)
                    det_self_lit.append(self_lit)
                    det_size.append(min(c1 - c0, z1 - z0))
        for p in venue.pillars:
            for quad, normal, shade in _pillar_faces(p, height):
                starts.append(len(det_base))
                corners.append(quad)
                normals.append(normal)
                base.append(tuple(shade * c for c in p.bgr))
                lit_at.append((p.x_m, p.y_m))
        starts.append(len(det_base))
        where = np.asarray(lit_at, float)
        gain = venue.light_at(where[:, 0], where[:, 1])  # [N, 3], one lookup for all quads
        self.corners = np.asarray(corners, float)  # [N, 4, 3] world
        self.normals = np.asarray(normals, float)  # [N, 2]
        self.colours = np.asarray(base, float) * gain  # [N, 3] lit BGR
        self.centres = self.corners[:, :2, :2].mean(axis=1)  # [N, 2]
        self.det_start = np.asarray(starts, np.int64)  # [N + 1]: details of quad i
        self.det_corners = np.asarray(det_corners, float).reshape(-1, 4, 3)  # [D, 4, 3]
        # Self-lit details (glass, signs) keep some of their colour in dim zones.
        g = gain[np.asarray(det_owner, np.int64)].reshape(-1, 3)
        glows = np.asarray(det_self_lit, bool).reshape(-1, 1)
        det_gain = np.where(glows, 0.55 + 0.45 * g, g)
        self.det_colours = np.asarray(det_base, float).reshape(-1, 3) * det_gain
        self.det_size_m = np.asarray(det_size, float)  # smaller side of each detail
        self.height_m = height

    def draw(
        self,
        buf: np.ndarray,
        palette: Palette,
        camera: PinholeCamera,
        rot: np.ndarray,
        trans: np.ndarray,
        cam_xy: tuple[float, float],
        fog_bgr: np.ndarray,
    ) -> Occluders:
        """Draw the visible quads far to near into ``buf``; return them as occluders."""
        rel = self.centres - np.asarray(cam_xy)
        dist = np.hypot(rel[:, 0], rel[:, 1])
        facing = (self.normals * -rel).sum(axis=1) > 0
        cand = np.flatnonzero(facing & (dist < MAX_DEPTH_M))
        empty = Occluders([], np.zeros((0, 4), int), np.zeros((0, 2)), np.zeros((0, 2)))
        if not len(cand):
            return empty
        cam_c = self.corners[cand] @ rot.T + trans  # [n, 4, 3] camera frame
        z = cam_c[..., 2]
        ahead = z > NEAR_CLIP_M
        all_ahead = ahead.all(axis=1)
        xn = cam_c[..., 0] / np.where(ahead, z, 1.0)
        lim = 0.5 * camera.width_px / camera.fx_px * 1.05
        outside = all_ahead & ((xn > lim).all(axis=1) | (xn < -lim).all(axis=1))
        keep = ahead.any(axis=1) & ~outside
        quads, cam_c, all_ahead = cand[keep], cam_c[keep], all_ahead[keep]
        if not len(quads):
            return empty
        d = dist[quads]
        # Details of the kept quads, in quad order, if at least ~1.2 px on screen.
        counts = self.det_start[quads + 1] - self.det_start[quads]
        owner = np.repeat(np.arange(len(quads)), counts)
        offsets = np.concatenate([[0], np.cumsum(counts)])
        det = self.det_start[quads][owner] + (np.arange(offsets[-1]) - offsets[:-1][owner])
        big = self.det_size_m[det] * camera.fy_px / d[owner] >= MIN_DETAIL_PX
        det, owner = det[big], owner[big]
        det_c = self.det_corners[det] @ rot.T + trans
        dz = det_c[..., 2]
        d_ahead = dz > NEAR_CLIP_M
        dxn = det_c[..., 0] / np.where(d_ahead, dz, 1.0)
        d_out = d_ahead.all(axis=1) & ((dxn > lim).all(axis=1) | (dxn < -lim).all(axis=1))
        shown = d_ahead.any(axis=1) & ~d_out
        det, owner, det_c = det[shown], owner[shown], det_c[shown]
        det_ahead = d_ahead[shown].all(axis=1)
        det_off = np.searchsorted(owner, np.arange(len(quads) + 1))
        fog = np.clip((d - 10.0) / 45.0, 0.0, 0.55)[:, None]
        q_first = palette.add_many(self.colours[quads] * (1 - fog) + fog_bgr * fog)
        dfog = fog[owner]
        d_first = palette.add_many(self.det_colours[det] * (1 - dfog) + fog_bgr * dfog)
        q_pts = _project_all(camera, cam_c)
        d_pts = _project_all(camera, det_c)
        polys: list[np.ndarray] = []
        drawn: list[int] = []
        for r in np.argsort(-d, kind="stable").tolist():
            pts = q_pts[r] if all_ahead[r] else _project_clipped(camera, cam_c[r])
            if pts is None:
                continue
            cv2.fillConvexPoly(buf, pts, q_first + r, cv2.LINE_8, SHIFT)
            polys.append(pts)
            drawn.append(r)
            for j in range(int(det_off[r]), int(det_off[r + 1])):
                dp = d_pts[j] if det_ahead[j] else _project_clipped(camera, det_c[j])
                if dp is not None:
                    cv2.fillConvexPoly(buf, dp, d_first + j, cv2.LINE_8, SHIFT)
        if not polys:
            return empty
        idx = np.asarray(drawn)
        lo = np.stack([p.min(axis=0) for p in polys]) >> SHIFT
        hi = np.stack([p.max(axis=0) for p in polys]) >> SHIFT
        return Occluders(
            polys,
            np.concatenate([lo, hi], axis=1),
            self.corners[quads[idx], 0, :2],
            self.normals[quads[idx]],
        )


def _pillar_faces(
    p: Pillar, height: float
) -> list[tuple[list[list[float]], tuple[float, float], float]]:
    """Outward faces of a pillar: 4 for a square one, 8 (an octagon) for a round one."""
    n = 8 if p.round else 4
    r = p.half_size_m / math.cos(math.pi / n) if p.round else p.half_size_m * math.sqrt(2)
    phase = math.pi / n if p.round else math.pi / 4
    faces = []
    for k in range(n):
        a0, a1 = phase + 2 * math.pi * k / n, phase + 2 * math.pi * (k + 1) / n
        x0, y0 = p.x_m + r * math.cos(a0), p.y_m + r * math.sin(a0)
        x1, y1 = p.x_m + r * math.cos(a1), p.y_m + r * math.sin(a1)
        mid = 0.5 * (a0 + a1)
        normal = (math.cos(mid), math.sin(mid))
        # Light from +x, a little from +y: faces turned away are darker.
        shade = 0.78 + 0.22 * max(0.0, 0.8 * normal[0] + 0.6 * normal[1])
        quad = [[x0, y0, 0.0], [x1, y1, 0.0], [x1, y1, height], [x0, y0, height]]
        faces.append((quad, normal, shade))
    return faces


def _project_all(camera: PinholeCamera, cam_pts: np.ndarray) -> np.ndarray:
    """[n, K, 3] camera-frame points -> [n, K, 2] draw coordinates (garbage where z <= near)."""
    z = np.where(cam_pts[..., 2] > NEAR_CLIP_M, cam_pts[..., 2], 1.0)
    uv = np.empty((*cam_pts.shape[:-1], 2))
    uv[..., 0] = camera.fx_px * cam_pts[..., 0] / z + camera.cx_px
    uv[..., 1] = camera.fy_px * cam_pts[..., 1] / z + camera.cy_px
    return to_draw_coords(uv)


def _project_clipped(camera: PinholeCamera, cam_pts: np.ndarray) -> np.ndarray | None:
    """Clip a convex polygon (camera frame, [K, 3]) at the near plane and project it.

    Plain Python on purpose: a handful of points, where numpy's per-call cost dominates.
    """
    poly = cam_pts.tolist()
    out = []
    n = len(poly)
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        ina, inb = a[2] > NEAR_CLIP_M, b[2] > NEAR_CLIP_M
        if ina:
            out.append(a)
        if ina != inb:
            t = (NEAR_CLIP_M - a[2]) / (b[2] - a[2])
            out.append([a[k] + t * (b[k] - a[k]) for k in range(3)])
    if len(out) < 3:
        return None
    fx, fy, cx, cy = camera.fx_px, camera.fy_px, camera.cx_px - 0.5, camera.cy_px - 0.5
    scale = float(1 << SHIFT)
    lim = float(1 << 26)
    pts = [
        [
            round(max(-lim, min(lim, (fx * x / z + cx) * scale))),
            round(max(-lim, min(lim, (fy * y / z + cy) * scale))),
        ]
        for x, y, z in out
    ]
    return np.array(pts, np.int32)
