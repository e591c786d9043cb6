"""People who react: an escortee who answers what the robot does, not a timeline.

A scripted escortee (world.world's segments) does the same at the same time whatever the
robot does; this one keeps a preferred gap behind the robot at no more than a preferred
speed, so it waits when the robot waits and follows when the robot creeps off, both
after a reaction time (it sees the robot as it was ``reaction_time_s`` ago, and expects
it to have moved on at the speed it saw; a robot slowing down it notices sooner), and
it hears the robot's prompts. Now and then (``episodes``, each from a start time on the
world's clock, one at a time, in order) it does something else:

- ``lag``: walk at ``speed_factor`` x the preferred speed for ``duration_s``;
- ``hesitate``: stand for ``duration_s``, then walk on unprompted;
- ``stop``: stand until prompted (then walk on after the reaction time), or for
  ``duration_s`` if no prompt comes;
- ``never_resume``: stand from ``start_s`` on and ignore every prompt (the escort must
  be given up);
- ``step_out``: walk to the ``side`` of the route (out of the camera's view) and stand
  there for ``duration_s`` (or until prompted), then come back;
- ``close``: keep ``gap_m`` (closer than the camera's view reaches) for ``duration_s``,
  or until prompted (then drop back to the preferred gap).

A prompt heard while simply waiting behind a halted robot is answered with a small step
toward it (``answer_step_m``): a person says "I'm here" with their feet, not more. The
"I can't see you, step behind me" prompt (``lost``) is answered by stepping back to at
least LOST_GAP_M directly behind the robot, on its rear axis, where its camera looks
(round a corner the route's own track may be out of sight), and ends a ``close``
episode so.

``willing`` is what the fuzz's invariants read: the escortee would follow if led (False
while hesitating, stopped and not yet answered, or never resuming).

Everything is a function of the world's clock (injected: ``t_s`` is passed in) and of
one seeded generator, so a run is the same twice.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from escort_robot.world.route import Route
from escort_robot.world.venue import Venue

EPISODE_KINDS: tuple[str, ...] = ("lag", "hesitate", "stop", "never_resume", "step_out", "close")
UNWILLING = frozenset({"hesitate", "stop", "never_resume"})
ANSWERABLE = frozenset({"stop", "step_out", "close"})  # a prompt ends these early

STAND_RADIUS_M = 0.25  # this near the follow point behind a still robot: stand
STILL_ROBOT_MPS = 0.1
FOLLOW_GAIN_PER_S = 1.0  # pull toward the follow point (as the scripted escortee)
REJOIN_SPEED_FACTOR = 1.2  # coming back from a step out: a little brisker
COLLISION_M = 0.45  # nobody walks into the robot
WALK_ACCEL_MPS2 = 1.5
STOP_ACCEL_MPS2 = 2.5  # people slow down and stop within a step
ANSWER_HOLD_S = 1.5  # how long the answering step lasts
BRAKE_REACTION_S = 0.3  # a leader slowing close in front is noticed this fast
LOST_GAP_M = 1.3  # "I can't see you, step behind me": at least this far back


@dataclass(frozen=True, slots=True)
class Episode:
    kind: str  # one of EPISODE_KINDS
    start_s: float  # on the world's clock; later if the previous episode is still on
    duration_s: float = 5.0
    speed_factor: float = 0.5  # lag: fraction of the preferred speed
    side: str = "left"  # step_out: "left" or "right" of the direction of travel
    gap_m: float = 0.7  # close: the gap kept meanwhile

    def __post_init__(self) -> None:
        if self.kind not in EPISODE_KINDS:
            raise ValueError(
                f"unknown episode kind {self.kind!r}; allowed: {', '.join(EPISODE_KINDS)}"
            )
        if not (math.isfinite(self.start_s) and self.start_s >= 0):
            raise ValueError(f"episode start_s must be >= 0, got {self.start_s}")
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ValueError(f"episode duration_s must be positive, got {self.duration_s}")
        if not 0.05 <= self.speed_factor <= 1.0:
            raise ValueError(f"speed_factor must be in [0.05, 1], got {self.speed_factor}")
        if self.side not in ("left", "right"):
            raise ValueError(f"side must be 'left' or 'right', got {self.side!r}")
        if not 0.4 <= self.gap_m <= 2.5:
            raise ValueError(f"close gap_m must be in [0.4, 2.5], got {self.gap_m}")


@dataclass(frozen=True, slots=True)
class BehaviourParams:
    """How one escortee walks and answers; units in the names."""

    preferred_gap_m: float = 1.4  # base centre to person while following (0.8-2.5)
    preferred_speed_mps: float = 1.3  # their own comfortable pace, the most they walk (0.8-1.8)
    reaction_time_s: float = 0.8  # to the robot's moves and to prompts
    answer_step_m: float = 0.3  # prompted while waiting behind a halted robot: step closer
    gap_wobble_m: float = 0.15  # the gap breathes by this much (amplitude)
    episodes: tuple[Episode, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "episodes", tuple(self.episodes))
        checks = (
            ("preferred_gap_m", self.preferred_gap_m, 0.8, 2.5),
            ("preferred_speed_mps", self.preferred_speed_mps, 0.8, 1.8),
            ("reaction_time_s", self.reaction_time_s, 0.0, 5.0),
            ("answer_step_m", self.answer_step_m, 0.0, 1.0),
            ("gap_wobble_m", self.gap_wobble_m, 0.0, 0.5),
        )
        for name, value, lo, hi in checks:
            if not (math.isfinite(value) and lo <= value <= hi):
                raise ValueError(f"{name} must be in [{lo}, {hi}], got {value}")

    @property
    def keeps_following(self) -> bool:
        """Walks on in the end whatever happens (no ``never_resume`` episode)."""
        return all(e.kind != "never_resume" for e in self.episodes)


@dataclass(slots=True)
class _Active:
    episode: Episode
    index: int
    began_s: float
    ends_s: float  # inf for never_resume; moved earlier by an answered prompt
    anchor_s_m: float = 0.0  # step_out: where along the route they stepped aside
    lateral_m: float = 0.0  # step_out: how far aside


class ReactiveEscortee:
    """Desired velocity of the escortee, each world sub-step (see the module docstring)."""

    def __init__(
        self, params: BehaviourParams, route: Route, venue: Venue, rng: np.random.Generator
    ) -> None:
        self.params = params
        self.route = route
        self.venue = venue
        self._gap_phase = float(rng.uniform(0.0, 2 * math.pi))
        self._lane_phase = float(rng.uniform(0.0, 2 * math.pi))
        self._lane_hz = float(rng.uniform(0.03, 0.08))
        # What the person has seen of the robot: (t_s, s_m along the route, speed_mps).
        self._seen: deque[tuple[float, float, float]] = deque()
        self._next = 0  # index of the next episode to begin
        self._active: _Active | None = None
        self._rejoining = False  # walking back after a step out
        self._answer_at_s: float | None = None  # a prompt heard: act on it then
        self._answer_lost = False  # ... and it was "I can't see you"
        self._answer_step_until_s = -math.inf
        self._dropping_back = False  # stepping back behind a still robot to be seen
        self.intent = "follow"

    # ------------------------------------------------------------------ the robot's side
    def hear_prompt(self, t_s: float, lost: bool = False) -> None:
        """The robot spoke at ``t_s``: "please follow me", or with ``lost`` "I can't see
        you, please step behind me"."""
        if self._answer_at_s is None:
            self._answer_at_s = t_s + self.params.reaction_time_s
            self._answer_lost = lost

    @property
    def willing(self) -> bool:
        return self.intent not in UNWILLING

    # --------------------------------------------------------------------------- a step
    def velocity(
        self,
        t_s: float,
        xy: tuple[float, float],
        s_m: float,
        robot_xy: tuple[float, float],
        robot_s_m: float,
        robot_speed_mps: float,
        speed_mps: float = 0.0,
    ) -> tuple[float, float, float]:
        """(vx_des, vy_des, accel_mps2) for the person at ``xy`` (route coordinate ``s_m``,
        walking at ``speed_mps``) at world time ``t_s``, the robot at ``robot_xy``
        (``robot_s_m``) now."""
        p = self.params
        seen_s, seen_speed = self._perceive(t_s, robot_s_m, robot_speed_mps)
        self._advance_episodes(t_s, s_m)
        answer_now = self._answer_at_s is not None and t_s >= self._answer_at_s
        if answer_now:
            self._answer_at_s = None
            self._answer(t_s, seen_speed)
        self._update_intent()
        kind = self.intent
        if kind in UNWILLING:
            return 0.0, 0.0, STOP_ACCEL_MPS2
        if kind == "step_out":
            a = self._active
            assert a is not None
            tx, ty = self.route.offset_point(a.anchor_s_m, a.lateral_m)
            vx, vy = _capped(1.5 * (tx - xy[0]), 1.5 * (ty - xy[1]), 0.9)
            if math.hypot(tx - xy[0], ty - xy[1]) < 0.15:
                vx = vy = 0.0
            return vx, vy, WALK_ACCEL_MPS2
        gap = p.preferred_gap_m + p.gap_wobble_m * math.sin(0.3 * t_s + self._gap_phase)
        cap = p.preferred_speed_mps
        if kind == "close" and self._active is not None:
            gap = self._active.episode.gap_m
        elif kind == "lag" and self._active is not None:
            cap = self._active.episode.speed_factor * p.preferred_speed_mps
        elif kind == "rejoin":
            cap = REJOIN_SPEED_FACTOR * p.preferred_speed_mps
        lane = 0.25 * math.sin(2 * math.pi * self._lane_hz * t_s + self._lane_phase)
        if t_s < self._answer_step_until_s:
            gap = max(0.7, gap - p.answer_step_m)
        if self._dropping_back:
            gap, lane = max(gap, LOST_GAP_M), 0.0
            if seen_speed >= STILL_ROBOT_MPS:
                self._dropping_back = False  # it moves on: follow as ever
        # Where they expect the robot now: as seen, moved on at the speed seen (a person
        # keeping pace does not fall back by their reaction time).
        target_s = seen_s + seen_speed * p.reaction_time_s - gap
        tx, ty = self.route.offset_point(target_s, lane)
        _, _, h = self.route.point_at(target_s)
        if self._dropping_back:
            # Straight behind the robot (its heading: the route's where it stands).
            _, _, rh = self.route.point_at(robot_s_m)
            bx, by = robot_xy[0] - gap * math.cos(rh), robot_xy[1] - gap * math.sin(rh)
            if self.venue.walkable_at(bx, by):
                tx, ty, h = bx, by, rh
        # Feed-forward of the robot's speed (as seen) plus a pull toward the follow point.
        vx = seen_speed * math.cos(h) + FOLLOW_GAIN_PER_S * (tx - xy[0])
        vy = seen_speed * math.sin(h) + FOLLOW_GAIN_PER_S * (ty - xy[1])
        vx, vy = _capped(vx, vy, cap)
        near_target = math.hypot(tx - xy[0], ty - xy[1]) < STAND_RADIUS_M
        backing = self._dropping_back and not near_target
        if seen_speed < STILL_ROBOT_MPS and (near_target or s_m > target_s) and not backing:
            vx = vy = 0.0  # behind a waiting robot (nearer than they like, too): wait
        dx, dy = robot_xy[0] - xy[0], robot_xy[1] - xy[1]
        if math.hypot(dx, dy) < COLLISION_M and vx * dx + vy * dy > 0:
            vx = vy = 0.0  # about to walk into the robot: stop
        if kind == "rejoin" and math.hypot(tx - xy[0], ty - xy[1]) < 0.5:
            self._rejoining = False
        slowing = math.hypot(vx, vy) < speed_mps - 0.05
        return vx, vy, STOP_ACCEL_MPS2 if slowing else WALK_ACCEL_MPS2

    # ------------------------------------------------------------------------- helpers
    def _perceive(self, t_s: float, robot_s_m: float, speed_mps: float) -> tuple[float, float]:
        """The robot as the person sees it: as it was ``reaction_time_s`` ago when it sets
        off or speeds up, but at most BRAKE_REACTION_S ago when it slows down (a leader
        who slows close in front is seen at once: the gap looms)."""
        self._seen.append((t_s, robot_s_m, speed_mps))
        horizon = t_s - self.params.reaction_time_s
        while len(self._seen) > 1 and self._seen[1][0] <= horizon + 1e-9:
            self._seen.popleft()
        _, s, v = self._seen[0]
        brake_horizon = t_s - min(BRAKE_REACTION_S, self.params.reaction_time_s)
        for t_b, s_b, v_b in reversed(self._seen):
            if t_b <= brake_horizon + 1e-9:
                if v_b < v - 0.05:
                    # Slowing, seen sooner: where it is then, moved on at the speed seen.
                    return s_b + v_b * (t_s - t_b) - v_b * self.params.reaction_time_s, v_b
                break
        return s, v

    def _advance_episodes(self, t_s: float, s_m: float) -> None:
        a = self._active
        if a is not None and t_s >= a.ends_s:
            if a.episode.kind == "step_out":
                self._rejoining = True
            self._active = a = None
        episodes = self.params.episodes
        if a is None and self._next < len(episodes) and t_s >= episodes[self._next].start_s:
            e = episodes[self._next]
            ends = math.inf if e.kind == "never_resume" else t_s + e.duration_s
            a = _Active(e, self._next, t_s, ends)
            if e.kind == "step_out":
                side = 1.0 if e.side == "left" else -1.0
                x, y, h = self.route.point_at(s_m)
                room = self.venue.clearance_m(x, y, -math.sin(h) * side, math.cos(h) * side, 6.0)
                a.anchor_s_m = s_m
                a.lateral_m = side * max(0.3, min(2.8, room - 0.45))
            self._active = a
            self._next += 1
            self._rejoining = False

    def _answer(self, t_s: float, seen_speed: float) -> None:
        a = self._active
        if a is not None and a.episode.kind in ANSWERABLE:
            a.ends_s = min(a.ends_s, t_s)
            if a.episode.kind == "step_out":
                self._rejoining = True
            if a.episode.kind == "close":
                self._dropping_back = seen_speed < STILL_ROBOT_MPS
            self._active = None
        elif a is None and seen_speed < STILL_ROBOT_MPS:
            if self._answer_lost:
                self._dropping_back = True
            else:
                self._answer_step_until_s = t_s + ANSWER_HOLD_S

    def _update_intent(self) -> None:
        if self._active is not None:
            self.intent = self._active.episode.kind
        elif self._rejoining:
            self.intent = "rejoin"
        else:
            self.intent = "follow"


def _capped(vx: float, vy: float, cap: float) -> tuple[float, float]:
    v = math.hypot(vx, vy)
    if v > cap and v > 0:
        return vx * cap / v, vy * cap / v
    return vx, vy
