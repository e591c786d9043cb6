"""Random escort sequences for data: a script, a crowd, a venue, and a robot to drive.

``random_spec`` draws everything a sequence needs from one generator; ``run_sequence``
renders it frame by frame. The robot here is ``StandInRobot``, a deliberately simple
speed policy (cruise ~1 m/s, slow down when the gap grows, halt when the escortee
stops, resume after a pause). It is a stand-in for the real controller, which drives
the robot in the closed-loop simulator instead; the labels do not depend on it (they
follow the paper's rule on what the escortee actually does).

The stand-in sees the escortee's true speed, so its reaction to a stop is drawn afresh
for every stop (0.4-3 s, ``REACTION_S``): with a fixed, quick reaction the robot's own
deceleration -- an input of the action head (``ego``) -- would announce every stop
0.4 s after it began, a cue the real controller cannot give, since it decelerates only
once perception has called the stop.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from escort_robot.angles import wrap_angle_rad
from escort_robot.world.camera import PinholeCamera
from escort_robot.world.labels import STATIONARY_SPEED_MPS, FrameLabels
from escort_robot.world.render import Renderer
from escort_robot.world.route import Route
from escort_robot.world.venue import VENUE_KINDS, Venue
from escort_robot.world.world import CrowdSpec, EscortScript, Segment, World

WARMUP_S = 2.0  # simulated before the first frame, so sequences start mid-escort


@dataclass(frozen=True, slots=True)
class SequenceSpec:
    venue_kind: str
    venue_seed: int
    escortee_identity: int
    script: EscortScript
    crowd: CrowdSpec
    world_seed: int
    start_s_m: float  # where the robot starts along the venue's route
    frames: int
    fps: float
    cruise_mps: float


def random_script(rng: np.random.Generator, duration_s: float) -> EscortScript:
    """A mix of follow / lag / stop / step_aside + rejoin covering ``duration_s``."""
    segments = [Segment("follow", WARMUP_S + float(rng.uniform(1.0, 3.0)))]
    total = segments[0].duration_s
    while total < duration_s + WARMUP_S:
        u = rng.random()
        if u < 0.3:
            segments.append(
                Segment("lag", float(rng.uniform(3.0, 6.0)), float(rng.uniform(0.35, 0.7)))
            )
        elif u < 0.55:
            segments.append(Segment("stop", float(rng.uniform(2.0, 5.0))))
        elif u < 0.75:
            side = "left" if rng.random() < 0.5 else "right"
            segments.append(Segment("step_aside", float(rng.uniform(2.5, 4.0)), side=side))
            segments.append(Segment("rejoin", float(rng.uniform(2.0, 4.0))))
        else:
            segments.append(Segment("follow", float(rng.uniform(2.0, 5.0))))
        total = sum(s.duration_s for s in segments)
    return EscortScript(
        tuple(segments),
        follow_gap_m=float(rng.uniform(1.2, 1.6)),
        walk_speed_mps=float(rng.uniform(1.0, 1.45)),
    )


def random_crowd(rng: np.random.Generator, kind: str, identity_range: tuple[int, int]) -> CrowdSpec:
    busy = {"mall": (4, 14), "airport": (4, 16), "hospital": (2, 8)}[kind]
    lookalikes = int(rng.choice([0, 1, 1, 2, 2, 3]))
    return CrowdSpec(
        count=int(rng.integers(busy[0], busy[1] + 1)),
        speed_min_mps=float(rng.uniform(0.6, 1.0)),
        speed_max_mps=float(rng.uniform(1.2, 1.7)),
        crossing_fraction=float(rng.uniform(0.2, 0.5)),
        lookalikes=lookalikes,
        standing_fraction=float(rng.uniform(0.1, 0.3)),
        seed=int(rng.integers(0, 2**31)),
        identity_range=identity_range,
    )


def random_spec(
    rng: np.random.Generator,
    escortee_identity: int,
    identity_range: tuple[int, int],
    frames: int,
    fps: float = 30.0,
    venue_pool: int = 1_000_000,
) -> SequenceSpec:
    """A random sequence; venues are drawn from ``venue_pool`` seeds per kind (a small
    pool lets on-the-fly rendering reuse venues and their textures)."""
    kind = VENUE_KINDS[int(rng.integers(len(VENUE_KINDS)))]
    venue_seed = int(rng.integers(0, venue_pool))
    duration = frames / fps
    cruise = float(rng.uniform(0.85, 1.15))
    return SequenceSpec(
        venue_kind=kind,
        venue_seed=venue_seed,
        escortee_identity=int(escortee_identity),
        script=random_script(rng, duration),
        crowd=random_crowd(rng, kind, identity_range),
        world_seed=int(rng.integers(0, 2**31)),
        start_s_m=float(rng.uniform(10.0, 40.0)),
        frames=int(frames),
        fps=float(fps),
        cruise_mps=cruise,
    )


class StandInRobot:
    """A simple speed policy for dataset sequences (not the real controller)."""

    ACCEL_MPS2 = 0.5
    DECEL_MPS2 = 0.9
    SLOW_GAP_M = 2.5
    LOST_GAP_M = 6.0
    HALT_S = 2.0
    REACTION_S = (0.4, 3.0)  # escortee still this long (uniform, drawn per stop): halt

    def __init__(
        self,
        route: Route,
        start_s_m: float,
        cruise_mps: float,
        speed_mps: float = 0.0,
        seed: int = 0,
    ) -> None:
        self.route = route
        self.s_m = start_s_m
        self.cruise_mps = cruise_mps
        self.speed_mps = speed_mps
        self.yaw_rate_radps = 0.0
        self._mode = "cruise"
        self._timer_s = 0.0
        self._still_s = 0.0
        self._rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5A11]))
        self._reaction_s = self._draw_reaction()

    def _draw_reaction(self) -> float:
        return float(self._rng.uniform(*self.REACTION_S))

    @property
    def pose(self) -> tuple[float, float, float]:
        return self.route.point_at(self.s_m)

    def step(self, dt_s: float, world: World) -> None:
        x, y, yaw = self.pose
        e = world.escortee
        gap = math.hypot(e.x_m - x, e.y_m - y)
        if e.speed_mps < STATIONARY_SPEED_MPS:
            self._still_s += dt_s
        elif self._still_s > 0.0:  # the stop is over: the next one gets its own reaction
            self._still_s, self._reaction_s = 0.0, self._draw_reaction()
        target = self.cruise_mps if gap <= self.SLOW_GAP_M else 0.5 * self.cruise_mps
        if self._mode == "cruise":
            if (self._still_s > self._reaction_s and gap > 1.0) or gap > self.LOST_GAP_M:
                self._mode, self._timer_s = "halt", 0.0
        elif self._mode == "halt":
            target = 0.0
            self._timer_s += dt_s
            moving = e.speed_mps > 0.3 and gap < self.LOST_GAP_M
            if self._timer_s >= self.HALT_S and (moving or self._timer_s > 2 * self.HALT_S):
                self._mode, self._timer_s = "resume", 0.0
        else:  # resume: go, whatever the escortee does, for a while
            self._timer_s += dt_s
            if self._timer_s > 2.5:
                self._mode = "cruise"
        if self.s_m > self.route.length_m - 2.0:
            target = 0.0  # end of the route
        dv = target - self.speed_mps
        limit = (self.ACCEL_MPS2 if dv > 0 else self.DECEL_MPS2) * dt_s
        self.speed_mps = max(0.0, self.speed_mps + max(-limit, min(limit, dv)))
        self.s_m += self.speed_mps * dt_s
        new_yaw = self.pose[2]
        self.yaw_rate_radps = wrap_angle_rad(new_yaw - yaw) / dt_s


@dataclass(frozen=True, slots=True)
class RenderedFrame:
    index: int
    image: np.ndarray  # [H, W, 3] uint8 BGR
    labels: FrameLabels
    robot_pose: tuple[float, float, float]
    robot_speed_mps: float


@functools.lru_cache(maxsize=8)
def _venue_and_renderer(kind: str, seed: int, camera: PinholeCamera) -> tuple[Venue, Renderer]:
    # Both are immutable once built (the renderer keeps no per-frame state), so reusing
    # them changes nothing but the time spent building venues and their light maps.
    venue = Venue.generate(seed, kind)
    return venue, Renderer(camera, venue)


def run_sequence(
    spec: SequenceSpec, camera: PinholeCamera, render_every: int = 1
) -> Iterator[RenderedFrame]:
    """Render ``spec`` frame by frame (deterministic for the spec).

    With ``render_every`` n > 1 only frames 0, n, 2n, ... are rendered and yielded (the
    world still steps at the spec's fps).
    """
    venue, renderer = _venue_and_renderer(spec.venue_kind, spec.venue_seed, camera)
    start = min(spec.start_s_m, max(2.0, venue.route.length_m - spec.frames / spec.fps * 1.2 - 6.0))
    world = World(
        venue,
        script=spec.script,
        crowd=spec.crowd,
        seed=spec.world_seed,
        escortee_identity=spec.escortee_identity,
        robot_start_s_m=start,
    )
    robot = StandInRobot(venue.route, start, spec.cruise_mps, seed=spec.world_seed)
    rng = np.random.default_rng(np.random.SeedSequence([spec.world_seed, 0x4E01]))
    dt = 1.0 / spec.fps
    for _ in range(round(WARMUP_S * spec.fps)):
        robot.step(dt, world)
        world.step(dt, robot.pose, robot.speed_mps)
    for i in range(spec.frames):
        if i % render_every == 0:
            image, labels = renderer.render(
                world, robot.pose, robot.speed_mps, rng, robot.yaw_rate_radps
            )
            labels = dataclasses.replace(labels, stamp_s=i * dt)  # sequence time, from frame 0
            yield RenderedFrame(i, image, labels, robot.pose, robot.speed_mps)
        robot.step(dt, world)
        world.step(dt, robot.pose, robot.speed_mps)
