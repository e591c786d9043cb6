"""The crowd around an escort: walkers, crossers, standers and look-alikes.

Everyone lives near the robot's rear view, in route coordinates (arc length ``s`` and
lateral offset) relative to the robot's progress ``robot_s``:

- walkers go along the route, with or against the robot, in lanes at least ~0.6 m off
  the centreline (the other side where one side has no room); fast ones enter from far
  behind, slow ones are overtaken; someone in their lane ahead (the robot, the escortee)
  they pass on the side with room, or, where neither side has any, they hold back
  HOLD_BACK_M behind them, as people do, rather than queue at arm's length;
- crossers walk straight across the route at a point timed to pass between the robot
  and the escortee, so the escortee is really occluded;
- standers stand near walls and shop fronts;
- look-alikes (``CrowdSpec.lookalikes``) wear the escortee's colours; even-numbered ones
  shadow the escortee 3.5-7 m behind the robot a lane to the side, odd ones cross.

People who leave the region (more than 30 m behind or 12 m ahead of the robot, or
stuck) come back as new people (a fresh identity from the pool; look-alikes keep
theirs), so the density in view stays steady however far the robot drives.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from escort_robot.world.identity import (
    IDENTITY_SPLITS,
    appearance_for,
    is_lookalike,
    lookalike_identity,
)
from escort_robot.world.people import PERSONAL_SPACE_M, Walker
from escort_robot.world.route import Route
from escort_robot.world.venue import Venue

BEHIND_LIMIT_M = 30.0
AHEAD_LIMIT_M = 12.0
BODY_ROOM_M = 0.45  # a lane keeps this far from a wall (a shoulder and a little)
# A walker who sees someone within PASS_LOOKAHEAD_M ahead, less than PASS_LATERAL_M
# to the side of its path, moves its lane to pass them PASS_LATERAL_M to the side
# (clear of PERSONAL_SPACE_M, so the keep-clear rule never stops it); with no room on
# either side it walks no nearer than HOLD_BACK_M behind them.
PASS_LOOKAHEAD_M = 3.0
PASS_LATERAL_M = PERSONAL_SPACE_M + 0.25
HOLD_BACK_M = 1.5


@dataclass(frozen=True, slots=True)
class CrowdSpec:
    """How many people, how they move, who they are.

    ``count`` ordinary people plus ``lookalikes`` look-alikes of the escortee.
    Identities are drawn from ``identity_range`` = [start, stop), so a split's crowd
    never contains another split's people.
    """

    count: int = 8
    speed_min_mps: float = 0.8
    speed_max_mps: float = 1.6
    crossing_fraction: float = 0.3  # share of ordinary people who cross the route
    lookalikes: int = 1
    standing_fraction: float = 0.2
    seed: int = 0
    identity_range: tuple[int, int] = IDENTITY_SPLITS["train"]

    def __post_init__(self) -> None:
        if self.count < 0 or self.lookalikes < 0:
            raise ValueError("crowd count and lookalikes must be >= 0")
        if self.lookalikes > 16:
            raise ValueError(f"at most 16 look-alikes, got {self.lookalikes}")
        if not 0 < self.speed_min_mps <= self.speed_max_mps <= 3.0:
            raise ValueError(
                f"need 0 < speed_min_mps <= speed_max_mps <= 3, got "
                f"{self.speed_min_mps}, {self.speed_max_mps}"
            )
        for name in ("crossing_fraction", "standing_fraction"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {value}")
        if self.crossing_fraction + self.standing_fraction > 1.0:
            raise ValueError("crossing_fraction + standing_fraction must be <= 1")
        lo, hi = self.identity_range
        if not 0 <= lo < hi:
            raise ValueError(
                f"identity_range must be [start, stop) with start < stop, got {lo, hi}"
            )


class Crowd:
    def __init__(
        self,
        spec: CrowdSpec,
        venue: Venue,
        route: Route,
        rng: np.random.Generator,
        escortee_identity: int,
        robot_s_m: float,
    ) -> None:
        self.spec = spec
        self.venue = venue
        self.route = route
        self.rng = rng
        self.escortee_identity = escortee_identity
        self.used: set[int] = {escortee_identity}
        self.people: list[Walker] = []
        for _ in range(spec.count):
            u = rng.random()
            if u < spec.crossing_fraction:
                role = "crosser"
            elif u < spec.crossing_fraction + spec.standing_fraction:
                role = "stander"
            else:
                role = "walker"
            identity = self._new_identity()
            self.people.append(Walker(identity, appearance_for(identity), role))
        for k in range(spec.lookalikes):
            identity = lookalike_identity(escortee_identity, k)
            role = "shadow" if k % 2 == 0 else "crosser"
            self.people.append(Walker(identity, appearance_for(identity), role))
        # The role each person returns to when they come back (a shadow that gave up
        # waiting walks on, but its next life is a shadow again).
        self.home_roles = [p.role for p in self.people]
        self._clear: tuple[tuple[float, float], ...] = ()
        for p in self.people:
            self._spawn(p, robot_s_m, 0.0, initial=True)

    def _new_identity(self) -> int:
        lo, hi = self.spec.identity_range
        for _ in range(100):
            identity = int(self.rng.integers(lo, hi))
            if identity not in self.used:
                self.used.add(identity)
                return identity
        raise RuntimeError(f"identity range {lo, hi} is exhausted")

    def _cruise(self) -> float:
        return float(self.rng.uniform(self.spec.speed_min_mps, self.spec.speed_max_mps))

    def _clearance(self, s_m: float, side: float) -> float:
        x, y, h = self.route.point_at(s_m)
        nx, ny = -math.sin(h) * side, math.cos(h) * side
        return self.venue.clearance_m(x, y, nx, ny, max_m=8.0)

    def _lane(self, s_m: float, min_m: float = 0.7) -> float:
        side = 1.0 if self.rng.random() < 0.5 else -1.0
        room = self._clearance(s_m, side) - BODY_ROOM_M
        if room < min_m:
            # No room for a lane on that side (a pillar, a wall): the other side, else
            # the walker would spawn on the centreline, the robot's own path.
            other = self._clearance(s_m, -side) - BODY_ROOM_M
            if other > room:
                side, room = -side, other
        lo = min(min_m, max(room - 0.1, 0.0))
        return side * float(self.rng.uniform(lo, max(lo, room)))

    def _spawn(self, p: Walker, robot_s: float, robot_speed: float, initial: bool) -> None:
        p.params = {}
        p.active = False
        rng = self.rng
        if p.role == "crosser":
            # Cross between robot and escortee: aim where the gap will be when we get there.
            cruise = self._cruise()
            side = 1.0 if rng.random() < 0.5 else -1.0
            for _ in range(4):
                dist = float(rng.uniform(0.6, 5.0))
                start_l = self._clearance(robot_s, side) - 0.35
                lead = robot_speed * max(start_l, 0.5) / cruise
                s_c = robot_s + lead - dist
                start_l = max(0.6, self._clearance(s_c, side) - 0.35)
                end_l = max(0.6, self._clearance(s_c, -side) - 0.35)
                ax, ay = self.route.offset_point(s_c, side * start_l)
                bx, by = self.route.offset_point(s_c, -side * end_l)
                if self.venue.walkable_at(ax, ay) and self.venue.walkable_at(bx, by):
                    p.place(ax, ay, math.atan2(by - ay, bx - ax))
                    p.params = {"bx": bx, "by": by, "cruise": cruise}
                    p.s_m = s_c
                    return
            p.wait_s = 0.5
            return
        for _ in range(6):
            if p.role == "shadow":
                s = robot_s - float(rng.uniform(3.5, 7.0))
                lane = self._lane(s, min_m=0.8)
            elif initial:
                s = robot_s + float(rng.uniform(-22.0, 6.0))
                lane = self._lane(s)
            elif p.role == "walker" and rng.random() < 0.4:
                s = robot_s - float(rng.uniform(18.0, 26.0))
                lane = self._lane(s)
            else:
                s = robot_s + float(rng.uniform(3.0, 9.0))
                lane = self._lane(s, min_m=1.2)
            x, y = self.route.offset_point(s, lane)
            if self.venue.walkable_at(x, y):
                break
        else:
            p.wait_s = 0.5
            return
        _, _, h = self.route.point_at(s)
        p.s_m, p.lane_m = s, lane
        if p.role == "stander":
            # Window shopping: face the nearer wall, or anywhere.
            face = h + (math.pi / 2 if lane > 0 else -math.pi / 2)
            p.place(x, y, face if rng.random() < 0.6 else float(rng.uniform(-math.pi, math.pi)))
            return
        if p.role == "shadow":
            p.params = {"gap": robot_s - s, "cruise": self._cruise() + 0.2, "patience": 2.0}
            p.place(x, y, h + math.pi)
            return
        # Walker: with the robot (+1) or against it (-1); fast ones came from behind.
        direction = 1.0 if s < robot_s - 10 else (1.0 if rng.random() < 0.5 else -1.0)
        p.params = {"dir": direction, "cruise": self._cruise()}
        p.place(x, y, h if direction > 0 else h + math.pi)

    def step(
        self,
        dt_s: float,
        robot_s: float,
        robot_speed: float,
        keep_clear: tuple[tuple[float, float], ...] = (),
    ) -> None:
        """Advance everyone; nobody steps within personal space of a ``keep_clear`` point."""
        self._clear = keep_clear
        for p, home_role in zip(self.people, self.home_roles, strict=True):
            if not p.active:
                p.wait_s -= dt_s
                if p.wait_s <= 0:
                    p.role = home_role
                    self._respawn(p, robot_s, robot_speed)
                continue
            if p.role == "crosser":
                self._step_crosser(p, dt_s)
            elif p.role == "stander":
                p.drive(self.venue, dt_s, 0.0, 0.0, keep_clear=())
            elif p.role == "shadow":
                self._step_shadow(p, dt_s, robot_s, robot_speed)
            else:
                self._step_walker(p, dt_s)
            if p.role != "crosser":
                p.s_m, _ = self.route.project(p.x, p.y, s_hint_m=p.s_m)
            if p.active and not (robot_s - BEHIND_LIMIT_M < p.s_m < robot_s + AHEAD_LIMIT_M):
                self._retire(p, wait_s=0.0)

    def _retire(self, p: Walker, wait_s: float) -> None:
        p.active = False
        p.wait_s = wait_s

    def _respawn(self, p: Walker, robot_s: float, robot_speed: float) -> None:
        if not is_lookalike(p.identity):
            p.identity = self._new_identity()  # a new person takes the place
            p.appearance = appearance_for(p.identity)
        self._spawn(p, robot_s, robot_speed, initial=False)

    def _step_crosser(self, p: Walker, dt_s: float) -> None:
        bx, by, cruise = p.params["bx"], p.params["by"], p.params["cruise"]
        dx, dy = bx - p.x, by - p.y
        dist = math.hypot(dx, dy)
        if dist < 0.3:
            self._retire(p, wait_s=float(self.rng.uniform(0.5, 3.0)))
            return
        vx, vy = cruise * dx / dist, cruise * dy / dist
        if not p.drive(self.venue, dt_s, vx, vy, accel_mps2=3.0, keep_clear=self._clear):
            self._retire(p, wait_s=1.0)

    def _step_walker(self, p: Walker, dt_s: float) -> None:
        direction, cruise = p.params["dir"], p.params["cruise"]
        held_m, in_way = self._steer_round(p)
        if held_m is not None:
            # Nowhere to pass: slow down to stand HOLD_BACK_M behind them.
            cruise = min(cruise, max(0.0, held_m - HOLD_BACK_M))
        # A sidestep is sharp (aiming 1 m ahead): a person about to walk into someone
        # steps aside, rather than drifting over 2.5 m and stopping at their back.
        look_m = 1.0 if in_way and held_m is None else 2.5
        tx, ty = self.route.offset_point(p.s_m + direction * look_m, p.lane_m)
        dx, dy = tx - p.x, ty - p.y
        # Walk along the current heading, which turns (rate-limited) toward the lane.
        p.turn_toward(math.atan2(dy, dx), dt_s)
        vx, vy = cruise * math.cos(p.heading), cruise * math.sin(p.heading)
        ok = p.drive(self.venue, dt_s, vx, vy, 3.0, keep_clear=self._clear)
        if not ok:
            p.lane_m *= 0.7  # squeezed by a corner: move toward the centreline
            p.params["stuck_s"] = p.params.get("stuck_s", 0.0) + dt_s
            if p.params["stuck_s"] > 1.0:
                self._retire(p, wait_s=0.5)

    def _steer_round(self, p: Walker) -> tuple[float | None, bool]:
        """Pass whoever is in the walker's way ahead (the robot, the escortee): its lane
        moves PASS_LATERAL_M to one side of them, the nearest such lane with room from
        the walls and clear of everyone else ahead. Returns how far ahead the nearest
        one is when no lane passes (the walker holds back; else None), and whether
        someone is still in the walker's path as it walks now (it sidesteps).

        Without this a walker on the robot's line (a lane squeezed toward the centreline
        by a corner or a pillar) caught up with a slow robot and stood at the keep-clear
        distance, 0.58 m behind it, through every lead-off, hiding the escortee for good
        (fuzz_s1_0128): nobody walks at arm's length behind a robot for a minute.
        """
        c, sn = math.cos(p.heading), math.sin(p.heading)
        ahead: list[tuple[float, float, float]] = []  # (ahead_m, s_m, lane_m) of each
        blocked = in_way = False
        for qx, qy in self._clear:
            dx, dy = qx - p.x, qy - p.y
            ahead_m = dx * c + dy * sn
            if not 0.0 < ahead_m < PASS_LOOKAHEAD_M:
                continue
            q_s, q_lane = self.route.project(qx, qy, s_hint_m=p.s_m)
            ahead.append((ahead_m, q_s, q_lane))
            blocked = blocked or abs(q_lane - p.lane_m) < PASS_LATERAL_M - 0.05
            in_way = in_way or abs(dy * c - dx * sn) < PASS_LATERAL_M - 0.05
        if not blocked:
            return None, in_way
        lanes = [q_lane + side * PASS_LATERAL_M for _, _, q_lane in ahead for side in (1, -1)]
        lanes.sort(key=lambda lane: abs(lane - p.lane_m))
        for lane in lanes:
            clear = all(abs(lane - q_lane) >= PASS_LATERAL_M - 0.05 for _, _, q_lane in ahead)
            if clear and all(
                abs(lane) + BODY_ROOM_M <= self._clearance(q_s, 1.0 if lane >= 0 else -1.0)
                for _, q_s, _ in ahead
            ):
                p.lane_m = lane
                return None, in_way
        return min(a for a, _, _ in ahead), in_way

    def _step_shadow(self, p: Walker, dt_s: float, robot_s: float, robot_speed: float) -> None:
        if robot_speed < 0.1:
            p.params["patience"] -= dt_s
            if p.params["patience"] <= 0:
                # Nobody waits for someone else's robot: walk on past it.
                p.role = "walker"
                p.params = {"dir": 1.0, "cruise": p.params["cruise"]}
                return
        tx, ty = self.route.offset_point(robot_s - p.params["gap"], p.lane_m)
        _, _, h = self.route.point_at(robot_s - p.params["gap"])
        vx = robot_speed * math.cos(h) + 0.8 * (tx - p.x)
        vy = robot_speed * math.sin(h) + 0.8 * (ty - p.y)
        v = math.hypot(vx, vy)
        cap = p.params["cruise"]
        if v > cap:
            vx, vy = vx * cap / v, vy * cap / v
        p.drive(self.venue, dt_s, vx, vy, keep_clear=self._clear)
