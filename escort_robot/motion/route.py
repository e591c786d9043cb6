"""Where the robot goes: the angular speed along a route, and arrival.

The behaviours own the linear speed (they pace the escortee); a heading source only
steers. :class:`PurePursuit` follows a polyline of world-frame waypoints;
:class:`ExternalHeading` lets an external navigation stack supply the path, a
heading or an angular rate instead. Both satisfy :class:`HeadingSource`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from itertools import pairwise
from typing import Protocol

from escort_robot.angles import wrap_angle_rad
from escort_robot.types import Odometry

# Below this |linear| the robot counts as standing (m/s).
_STANDING_MPS = 1e-3


class HeadingSource(Protocol):
    def command(self, pose: Odometry, linear_mps: float) -> tuple[float, bool]:
        """(angular speed in rad/s, at_goal) for the robot at ``pose`` moving at ``linear_mps``."""
        ...


def route_length_m(waypoints: Sequence[tuple[float, float]]) -> float:
    """Length of the polyline through ``waypoints`` (0 for fewer than two)."""
    return sum(math.hypot(x1 - x0, y1 - y0) for (x0, y0), (x1, y1) in pairwise(waypoints))


def _clean_waypoints(waypoints: Sequence[tuple[float, float]]) -> list[tuple[float, float]]:
    points: list[tuple[float, float]] = []
    for i, p in enumerate(waypoints):
        try:
            x, y = float(p[0]), float(p[1])
        except (TypeError, ValueError, IndexError):
            raise ValueError(f"waypoint {i} must be an (x_m, y_m) pair, got {p!r}") from None
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError(f"waypoint {i} must be finite, got ({x}, {y})")
        # Repeated points make zero-length segments with no direction: drop them.
        if not points or math.hypot(x - points[-1][0], y - points[-1][1]) > 1e-9:
            points.append((x, y))
    if not points:
        raise ValueError("a route needs at least one waypoint")
    return points


class PurePursuit:
    """Pure pursuit along a polyline, with progress that only moves forward.

    Each tick the robot is projected onto the route near its last progress (so a
    route that passes close to itself is not short-cut), the goal point is
    max(lookahead_m, lookahead_time_s * |v|) further along the route (past the end:
    along the last segment's extension, which keeps the steering calm near the goal),
    and with alpha the goal point's bearing in the robot frame and L its distance:

        curvature = 2 sin(alpha) / L,   angular = clamp(v * curvature, ±max_angular)

    Why the lookahead grows with speed: the angular speed reaches the base through the
    jerk-limited profiler, which lags a step in demand. Measured on a 90° corner with
    the default venue limits and the profiler in the loop (tests/motion/test_route.py
    checks the 1.0 m/s case), peak cross-track error with a fixed 1.0 m lookahead:
    0.20 / 0.24 / 0.54 / 0.85 m at 0.6 / 0.8 / 1.0 / 1.2 m/s; with 1.3 s x v (min
    1.0 m): 0.20 / 0.23 / 0.29 / 0.33 m. Without the profiler (an ideal unicycle) the
    fixed lookahead gives 0.21 / 0.21 / 0.24 / 0.40 m, the scaled 0.21 / 0.21 / 0.27 /
    0.32 m. ``lookahead_time_s=0`` gives the classic fixed lookahead.

    A route of one waypoint starts at the robot's pose on the first command.
    ``at_goal`` latches once the robot is within ``arrival_radius_m`` of the last
    waypoint near the end of the route. Standing still (v = 0), the robot does not
    turn, except before it first moves when ``allow_turn_in_place`` is set: then it
    turns on the spot towards the route at up to ``turn_in_place_radps`` until the
    goal point is within ``align_tolerance_rad`` of straight ahead. Reversing is not
    steered (angular 0).
    """

    def __init__(
        self,
        waypoints: Sequence[tuple[float, float]],
        lookahead_m: float = 1.0,
        arrival_radius_m: float = 0.5,
        max_angular_radps: float = 1.0,
        *,
        lookahead_time_s: float = 1.3,
        allow_turn_in_place: bool = False,
        turn_in_place_radps: float = 0.3,
        align_tolerance_rad: float = 0.15,
    ) -> None:
        for name, value in (
            ("lookahead_m", lookahead_m),
            ("arrival_radius_m", arrival_radius_m),
            ("max_angular_radps", max_angular_radps),
            ("turn_in_place_radps", turn_in_place_radps),
            ("align_tolerance_rad", align_tolerance_rad),
        ):
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be a positive number, got {value}")
        self._points = _clean_waypoints(waypoints)
        if not (math.isfinite(lookahead_time_s) and lookahead_time_s >= 0.0):
            raise ValueError(f"lookahead_time_s must be >= 0, got {lookahead_time_s}")
        self.lookahead_m = float(lookahead_m)
        self.lookahead_time_s = float(lookahead_time_s)
        self.arrival_radius_m = float(arrival_radius_m)
        self.max_angular_radps = float(max_angular_radps)
        self.allow_turn_in_place = allow_turn_in_place
        self.turn_in_place_radps = float(turn_in_place_radps)
        self.align_tolerance_rad = float(align_tolerance_rad)
        self._cum_m: list[float] = []
        if len(self._points) >= 2:
            self._build()
        self._progress_m = 0.0
        self._seg = 0
        self._at_goal = False
        self._started = False
        self.cross_track_m = 0.0  # distance from the route at the last command

    def _build(self) -> None:
        self._cum_m = [0.0]
        for (x0, y0), (x1, y1) in pairwise(self._points):
            self._cum_m.append(self._cum_m[-1] + math.hypot(x1 - x0, y1 - y0))

    @property
    def waypoints(self) -> tuple[tuple[float, float], ...]:
        return tuple(self._points)

    @property
    def length_m(self) -> float:
        return self._cum_m[-1] if self._cum_m else 0.0

    @property
    def progress_m(self) -> float:
        """Arc length along the route of the robot's projection."""
        return self._progress_m

    @property
    def remaining_m(self) -> float:
        return max(self.length_m - self._progress_m, 0.0)

    @property
    def at_goal(self) -> bool:
        return self._at_goal

    # ------------------------------------------------------------------- tick

    def command(self, pose: Odometry, linear_mps: float) -> tuple[float, bool]:
        if not (
            math.isfinite(pose.x_m) and math.isfinite(pose.y_m) and math.isfinite(pose.yaw_rad)
        ):
            return 0.0, self._at_goal
        if len(self._points) == 1:
            # One waypoint: the route starts where the robot stands now (unless it is
            # there already).
            gx, gy = self._points[0]
            if math.hypot(pose.x_m - gx, pose.y_m - gy) <= self.arrival_radius_m:
                self._at_goal = True
            else:
                self._points.insert(0, (pose.x_m, pose.y_m))
                self._build()
        if self._at_goal:
            return 0.0, True
        if not math.isfinite(linear_mps) or linear_mps < -_STANDING_MPS:
            return 0.0, False
        self._project(pose.x_m, pose.y_m)
        last = self._points[-1]
        # Near the last waypoint *and* near the end of the route: a route that starts
        # or passes close to its own goal does not count as arrived early.
        if (
            math.hypot(pose.x_m - last[0], pose.y_m - last[1]) <= self.arrival_radius_m
            and self.remaining_m <= self.arrival_radius_m + self.lookahead_m
        ):
            self._at_goal = True
            return 0.0, True

        lookahead_m = max(self.lookahead_m, self.lookahead_time_s * abs(linear_mps))
        tx, ty = self._point_at(self._progress_m + lookahead_m)
        dx, dy = tx - pose.x_m, ty - pose.y_m
        c, s = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
        x_r, y_r = c * dx + s * dy, -s * dx + c * dy  # goal point in the robot frame
        dist_m = math.hypot(x_r, y_r)
        alpha = math.atan2(y_r, x_r)

        if linear_mps <= _STANDING_MPS:
            turn = self.allow_turn_in_place and not self._started
            if turn and abs(alpha) > self.align_tolerance_rad:
                return math.copysign(min(self.turn_in_place_radps, abs(alpha)), alpha), False
            return 0.0, False
        self._started = True
        curvature = 2.0 * math.sin(alpha) / max(dist_m, 1e-6)
        angular = linear_mps * curvature
        return max(-self.max_angular_radps, min(self.max_angular_radps, angular)), False

    # ---------------------------------------------------------------- geometry

    def _project(self, x: float, y: float) -> None:
        """Move progress forward to the nearest route point within a search window."""
        window_end = self._progress_m + 2.0 * self.lookahead_m + self.arrival_radius_m
        best_d, best_s, best_seg = math.inf, self._progress_m, self._seg
        seg = self._seg
        while seg < len(self._points) - 1 and self._cum_m[seg] <= window_end:
            (x0, y0), (x1, y1) = self._points[seg], self._points[seg + 1]
            seg_len = self._cum_m[seg + 1] - self._cum_m[seg]
            ux, uy = (x1 - x0) / seg_len, (y1 - y0) / seg_len
            t = (x - x0) * ux + (y - y0) * uy
            # Never behind the current progress, never past the segment's end.
            t_min = max(self._progress_m - self._cum_m[seg], 0.0)
            t = min(max(t, t_min), seg_len)
            px, py = x0 + t * ux, y0 + t * uy
            d = math.hypot(x - px, y - py)
            if d < best_d:
                best_d, best_s, best_seg = d, self._cum_m[seg] + t, seg
            seg += 1
        self._progress_m, self._seg, self.cross_track_m = best_s, best_seg, best_d

    def _point_at(self, s_m: float) -> tuple[float, float]:
        """The route point at arc length ``s_m``; beyond the end, on the extension."""
        n = len(self._points)
        seg = self._seg
        while seg < n - 2 and self._cum_m[seg + 1] < s_m:
            seg += 1
        (x0, y0), (x1, y1) = self._points[seg], self._points[seg + 1]
        seg_len = self._cum_m[seg + 1] - self._cum_m[seg]
        t = s_m - self._cum_m[seg]
        return x0 + (x1 - x0) * t / seg_len, y0 + (y1 - y0) * t / seg_len


class ExternalHeading:
    """Steering supplied by an external navigation stack.

    The stack pushes one of: a path (``set_path``: followed with :class:`PurePursuit`),
    a heading to hold (``set_heading``: angular = clamp(gain * heading error)) or an
    angular rate (``set_angular``), the last two stamped on the controller's clock.
    A heading or rate older than ``max_age_s`` at the pose's stamp is stale and gives
    angular 0, so a navigation stack that dies cannot keep the robot turning.
    ``set_goal_reached`` reports arrival. Standing still, the robot turns only when
    ``allow_turn_in_place`` is set. Each setter replaces the whole command, so a
    navigation thread may call them while the control loop runs.
    """

    def __init__(
        self,
        max_age_s: float = 0.5,
        lookahead_m: float = 1.0,
        arrival_radius_m: float = 0.5,
        max_angular_radps: float = 1.0,
        *,
        heading_gain_per_s: float = 1.5,
        allow_turn_in_place: bool = False,
    ) -> None:
        for name, value in (
            ("max_age_s", max_age_s),
            ("max_angular_radps", max_angular_radps),
            ("heading_gain_per_s", heading_gain_per_s),
        ):
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be a positive number, got {value}")
        self.max_age_s = float(max_age_s)
        self.lookahead_m = float(lookahead_m)
        self.arrival_radius_m = float(arrival_radius_m)
        self.max_angular_radps = float(max_angular_radps)
        self.heading_gain_per_s = float(heading_gain_per_s)
        self.allow_turn_in_place = allow_turn_in_place
        # (kind, value, stamp_s): kind "path" | "heading" | "angular"; one tuple so a
        # setter on another thread swaps it atomically.
        self._cmd: tuple[str, PurePursuit | float, float] | None = None
        self._goal_reached = False

    def set_path(self, waypoints: Sequence[tuple[float, float]]) -> None:
        follower = PurePursuit(
            waypoints,
            lookahead_m=self.lookahead_m,
            arrival_radius_m=self.arrival_radius_m,
            max_angular_radps=self.max_angular_radps,
            allow_turn_in_place=self.allow_turn_in_place,
        )
        self._goal_reached = False
        self._cmd = ("path", follower, math.nan)

    def set_heading(self, heading_rad: float, stamp_s: float) -> None:
        self._cmd = ("heading", self._finite("heading_rad", heading_rad), float(stamp_s))

    def set_angular(self, angular_radps: float, stamp_s: float) -> None:
        self._cmd = ("angular", self._finite("angular_radps", angular_radps), float(stamp_s))

    def set_goal_reached(self) -> None:
        self._goal_reached = True

    @staticmethod
    def _finite(name: str, value: float) -> float:
        if not math.isfinite(value):
            raise ValueError(f"{name} must be finite, got {value}")
        return float(value)

    def command(self, pose: Odometry, linear_mps: float) -> tuple[float, bool]:
        cmd = self._cmd
        if self._goal_reached:
            return 0.0, True
        if cmd is None:
            return 0.0, False
        kind, value, stamp_s = cmd
        if isinstance(value, PurePursuit):
            return value.command(pose, linear_mps)
        age_s = pose.stamp_s - stamp_s
        if not (abs(age_s) <= self.max_age_s):
            return 0.0, False
        if abs(linear_mps) <= _STANDING_MPS and not self.allow_turn_in_place:
            return 0.0, False
        if kind == "heading":
            angular = self.heading_gain_per_s * wrap_angle_rad(value - pose.yaw_rad)
        else:
            angular = value
        return max(-self.max_angular_radps, min(self.max_angular_radps, angular)), False
