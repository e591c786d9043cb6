"""The escort world: a venue, a route, an escortee following a script, and a crowd.

``World.step(dt_s, robot_pose, robot_speed_mps)`` advances time by ``dt_s``. The robot is
not simulated here: whoever drives it (the dataset's stand-in policy, or the closed-loop
simulator with the real controller) passes its pose in, and the people react to it.

The escortee's script is a list of timed segments, counted from the world's start:

- ``follow``: walk ~``follow_gap_m`` (1.2-1.6 m) behind the robot along its route;
- ``lag``: the same, but no faster than ``speed_factor`` x their own walking speed, so
  the gap grows past 2 m while the robot keeps going;
- ``stop``: stand still (facing the robot);
- ``step_aside``: walk sideways (``side`` of the route) to leave the camera's view,
  then stand there; with ``beside`` set, keep level with the robot instead (walk
  alongside it), so a robot that moves on does not bring them back into view;
- ``rejoin``: walk briskly back to the follow position.

After the last segment the escortee keeps following. With ``behaviour`` (a
``world.escortee_behaviour.BehaviourParams``) the escortee reacts to the robot instead of
following a script (``script`` is then ignored); ``hear_prompt`` tells it what the robot
said. ``escortee_appearance`` overrides
the appearance of ``escortee_identity`` (a scenario's "escortee in a red coat").
Everything is deterministic for a seed: all randomness comes from generators seeded by
(seed, crowd.seed).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from escort_robot.world.crowd import Crowd as _Crowd
from escort_robot.world.crowd import CrowdSpec
from escort_robot.world.escortee_behaviour import BehaviourParams, ReactiveEscortee
from escort_robot.world.identity import Appearance, appearance_for
from escort_robot.world.people import PersonState, Walker, stride_frequency_hz
from escort_robot.world.route import Route
from escort_robot.world.venue import Venue

__all__ = [
    "SEGMENT_KINDS",
    "CrowdSpec",
    "EscortScript",
    "PersonState",
    "Segment",
    "World",
    "stride_frequency_hz",
]

SEGMENT_KINDS: tuple[str, ...] = ("follow", "lag", "stop", "step_aside", "rejoin")


@dataclass(frozen=True, slots=True)
class Segment:
    kind: str  # one of SEGMENT_KINDS
    duration_s: float
    speed_factor: float = 0.5  # lag: fraction of the escortee's own walking speed
    side: str = "left"  # step_aside: "left" or "right" of the direction of travel
    beside: bool = False  # step_aside: keep level with the robot rather than stand

    def __post_init__(self) -> None:
        if self.kind not in SEGMENT_KINDS:
            raise ValueError(
                f"unknown segment kind {self.kind!r}; allowed: {', '.join(SEGMENT_KINDS)}"
            )
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ValueError(f"segment duration_s must be positive, got {self.duration_s}")
        if not 0.05 <= self.speed_factor <= 1.0:
            raise ValueError(f"speed_factor must be in [0.05, 1], got {self.speed_factor}")
        if self.side not in ("left", "right"):
            raise ValueError(f"side must be 'left' or 'right', got {self.side!r}")


@dataclass(frozen=True, slots=True)
class EscortScript:
    segments: tuple[Segment, ...] = ()
    follow_gap_m: float = 1.4  # preferred gap while following (base centre to person)
    walk_speed_mps: float = 1.25  # the escortee's own comfortable pace

    def __post_init__(self) -> None:
        object.__setattr__(self, "segments", tuple(self.segments))
        if not 0.8 <= self.follow_gap_m <= 1.9:
            raise ValueError(f"follow_gap_m must be in [0.8, 1.9], got {self.follow_gap_m}")
        if not 0.3 <= self.walk_speed_mps <= 2.5:
            raise ValueError(f"walk_speed_mps must be in [0.3, 2.5], got {self.walk_speed_mps}")

    @property
    def duration_s(self) -> float:
        return float(sum(s.duration_s for s in self.segments))

    def segment_at(self, t_s: float) -> tuple[int, Segment | None]:
        """(index, segment) active at ``t_s``; (len, None) after the last one."""
        end = 0.0
        for i, seg in enumerate(self.segments):
            end += seg.duration_s
            if t_s < end:
                return i, seg
        return len(self.segments), None


@dataclass(slots=True)
class _EscorteeMemory:
    segment_index: int = -1
    anchor_s_m: float = 0.0  # where a step-aside started, along the route
    aside_lateral_m: float = 0.0
    lane_phase: float = 0.0
    lane_hz: float = 0.05
    gap_phase: float = 0.0
    s_m: float = 0.0


class World:
    def __init__(
        self,
        venue: Venue,
        route: Route | None = None,
        script: EscortScript | Sequence[Segment] | None = None,
        crowd: CrowdSpec | None = None,
        seed: int = 0,
        escortee_identity: int = 0,
        robot_start_s_m: float = 0.0,
        escortee_appearance: Appearance | None = None,
        behaviour: BehaviourParams | None = None,
    ) -> None:
        self.venue = venue
        self.route = route if route is not None else venue.route
        if script is None:
            script = EscortScript()
        elif not isinstance(script, EscortScript):
            script = EscortScript(tuple(script))
        self.script: EscortScript = script
        self.crowd_spec = crowd if crowd is not None else CrowdSpec(count=0, lookalikes=0)
        self.seed = int(seed)
        self.escortee_identity = int(escortee_identity)
        self._rng = np.random.default_rng(np.random.SeedSequence([self.seed, 0xE5C0]))
        self._t = 0.0
        self._robot_s = float(robot_start_s_m)
        self._robot_start_s = float(robot_start_s_m)
        self._mem = _EscorteeMemory(
            lane_phase=float(self._rng.uniform(0, 2 * math.pi)),
            lane_hz=float(self._rng.uniform(0.03, 0.08)),
            gap_phase=float(self._rng.uniform(0, 2 * math.pi)),
        )
        if escortee_appearance is None:
            escortee_appearance = appearance_for(self.escortee_identity)
        self._escortee = Walker(self.escortee_identity, escortee_appearance, "escortee")
        self._behaviour: ReactiveEscortee | None = None
        start_gap_m = script.follow_gap_m
        if behaviour is not None:
            # Its own generator: the script's draws above stay as they were.
            behaviour_rng = np.random.default_rng(np.random.SeedSequence([self.seed, 0xBE4A]))
            self._behaviour = ReactiveEscortee(behaviour, self.route, venue, behaviour_rng)
            start_gap_m = behaviour.preferred_gap_m
        s_e = self._robot_s - start_gap_m
        ex, ey = self.route.offset_point(s_e, 0.0)
        rx, ry, _ = self.route.point_at(self._robot_s)
        self._escortee.place(ex, ey, math.atan2(ry - ey, rx - ex))
        self._mem.s_m = s_e
        crowd_rng = np.random.default_rng(
            np.random.SeedSequence([self.seed, self.crowd_spec.seed, 0xC80D])
        )
        self._crowd = _Crowd(
            self.crowd_spec, venue, self.route, crowd_rng, self.escortee_identity, self._robot_s
        )

    # Read-only views -------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        return self._t

    @property
    def escortee(self) -> PersonState:
        return self._escortee.snapshot(is_escortee=True)

    @property
    def people(self) -> tuple[PersonState, ...]:
        """Everyone present now, the escortee first."""
        crowd = tuple(p.snapshot(is_escortee=False) for p in self._crowd.people if p.active)
        return (self.escortee, *crowd)

    @property
    def robot_start_pose(self) -> tuple[float, float, float]:
        """(x_m, y_m, yaw_rad) where the robot is expected to start."""
        return self.route.point_at(self._robot_start_s)

    @property
    def robot_s_m(self) -> float:
        """The robot's progress along the route as of the last step."""
        return self._robot_s

    @property
    def escortee_segment(self) -> str:
        """The script segment in force now ("follow" after the script ends), or the
        reacting escortee's intent (world.escortee_behaviour)."""
        if self._behaviour is not None:
            return self._behaviour.intent
        _, seg = self.script.segment_at(self._t)
        return seg.kind if seg is not None else "follow"

    @property
    def escortee_willing(self) -> bool:
        """Would the escortee follow if led now (a scripted one: not in a stop)."""
        if self._behaviour is not None:
            return self._behaviour.willing
        return self.escortee_segment != "stop"

    def hear_prompt(self, t_s: float, lost: bool = False) -> None:
        """The robot prompted at ``t_s`` (``lost``: "I can't see you"): a reacting
        escortee answers (a script does not)."""
        if self._behaviour is not None:
            self._behaviour.hear_prompt(t_s, lost)

    # Stepping --------------------------------------------------------------------------
    def step(
        self, dt_s: float, robot_pose: tuple[float, float, float], robot_speed_mps: float
    ) -> None:
        """Advance by ``dt_s`` with the robot at ``robot_pose`` moving at ``robot_speed_mps``."""
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"dt_s must be positive and finite, got {dt_s}")
        if not all(math.isfinite(v) for v in (*robot_pose, robot_speed_mps)):
            raise ValueError(
                f"robot pose and speed must be finite, got {robot_pose}, {robot_speed_mps}"
            )
        # Long steps are split so the people's dynamics stay stable.
        n = max(1, math.ceil(dt_s / 0.05))
        for _ in range(n):
            self._substep(dt_s / n, robot_pose, robot_speed_mps)

    def _substep(
        self, dt_s: float, robot_pose: tuple[float, float, float], robot_speed: float
    ) -> None:
        rx, ry, _ = robot_pose
        self._robot_s, _ = self.route.project(rx, ry, s_hint_m=self._robot_s)
        self._step_escortee(dt_s, (rx, ry), max(0.0, robot_speed))
        e = self._escortee
        self._crowd.step(dt_s, self._robot_s, max(0.0, robot_speed), ((e.x, e.y), (rx, ry)))
        self._t += dt_s

    def _step_escortee(
        self, dt_s: float, robot_xy: tuple[float, float], robot_speed: float
    ) -> None:
        e, mem, script = self._escortee, self._mem, self.script
        mem.s_m, _ = self.route.project(e.x, e.y, s_hint_m=mem.s_m)
        if self._behaviour is not None:
            vx, vy, accel = self._behaviour.velocity(
                self._t, (e.x, e.y), mem.s_m, robot_xy, self._robot_s, robot_speed, e.speed
            )
            e.drive(self.venue, dt_s, vx, vy, accel_mps2=accel, face_xy=robot_xy)
            return
        index, seg = script.segment_at(self._t)
        kind = seg.kind if seg is not None else "follow"
        if index != mem.segment_index:
            mem.segment_index = index
            if seg is not None and kind == "step_aside":
                side = 1.0 if seg.side == "left" else -1.0
                # Step up beside the robot: off its rear axis by far more than the
                # camera's half field of view, so the rear camera really loses them.
                anchor_s = max(mem.s_m, self._robot_s - 0.2)
                x, y, h = self.route.point_at(anchor_s)
                room = self.venue.clearance_m(x, y, -math.sin(h) * side, math.cos(h) * side, 6.0)
                mem.anchor_s_m = anchor_s
                mem.aside_lateral_m = side * max(0.3, min(2.8, room - 0.45))
        walk = script.walk_speed_mps
        accel = 1.5
        if kind == "stop":
            vx_des = vy_des = 0.0
            accel = 2.5  # people stop within a step
        elif kind == "step_aside":
            if seg is not None and seg.beside:
                mem.anchor_s_m = max(mem.anchor_s_m, self._robot_s - 0.2)
            tx, ty = self.route.offset_point(mem.anchor_s_m, mem.aside_lateral_m)
            vx_des, vy_des = _capped(1.5 * (tx - e.x), 1.5 * (ty - e.y), 0.9)
            if math.hypot(tx - e.x, ty - e.y) < 0.15:
                vx_des = vy_des = 0.0
        else:
            t = self._t
            gap = script.follow_gap_m + 0.15 * math.sin(0.3 * t + mem.gap_phase)
            lane = 0.25 * math.sin(2 * math.pi * mem.lane_hz * t + mem.lane_phase)
            target_s = self._robot_s - gap
            tx, ty = self.route.offset_point(target_s, lane)
            _, _, h = self.route.point_at(target_s)
            gain = 1.6 if kind == "rejoin" else 1.0
            # Feed-forward of the robot's speed plus a pull toward the follow position.
            vx_des = robot_speed * math.cos(h) + gain * (tx - e.x)
            vy_des = robot_speed * math.sin(h) + gain * (ty - e.y)
            cap = {"follow": 1.35 * walk, "rejoin": 1.45 * walk}.get(kind, 0.0)
            if kind == "lag" and seg is not None:
                cap = seg.speed_factor * walk
            vx_des, vy_des = _capped(vx_des, vy_des, cap)
            if robot_speed < 0.1 and math.hypot(tx - e.x, ty - e.y) < 0.25:
                vx_des = vy_des = 0.0  # arrived behind a waiting robot: stand
        e.drive(self.venue, dt_s, vx_des, vy_des, accel_mps2=accel, face_xy=robot_xy)


def _capped(vx: float, vy: float, cap: float) -> tuple[float, float]:
    v = math.hypot(vx, vy)
    if v > cap and v > 0:
        return vx * cap / v, vy * cap / v
    return vx, vy
