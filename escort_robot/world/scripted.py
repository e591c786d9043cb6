"""A scripted escortee for closed-loop tests of the controller, without rendering.

The escortee lives in the world frame and reacts to the robot: in ``follow`` it
walks to a point ``follow_gap_m`` behind the robot, in ``lag`` it walks at a
fraction of the robot's speed, in ``stop`` it stands still, in ``hide`` it keeps
following but perception does not see it (occlusion), and ``impostor`` makes
perception report a different person standing ``impostor_offset_m`` to the side.
Observations carry the box the rear camera would see (through the same geometry the
tracker inverts), optional noise, and action probabilities from the paper's rule.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from escort_robot.config import RANGE_OFFSET_M, CameraMount
from escort_robot.tracking.geometry import RearCamera
from escort_robot.types import Action, Observation, Odometry, PersonDetection

PhaseKind = Literal["follow", "lag", "stop", "hide", "impostor"]
FOLLOW_GAP_RULE_M = 2.0  # the paper's rule: following when the gap is under 2 m
STATIONARY_MPS = 0.15


@dataclass(frozen=True)
class Phase:
    kind: PhaseKind
    duration_s: float
    speed_factor: float = 0.5  # lag: walking speed as a fraction of the robot's cruise
    impostor_offset_m: float = 3.0  # impostor: lateral offset of the wrong person


@dataclass(frozen=True)
class ScriptNoise:
    box_px: float = 0.0  # std of box-edge noise
    miss_probability: float = 0.0  # chance a visible escortee is not detected
    probs_noise: float = 0.0  # std of noise added to the action probabilities


class ScriptedSubject:
    def __init__(
        self,
        phases: Sequence[Phase],
        mount: CameraMount,
        start_gap_m: float = 1.5,
        follow_gap_m: float = 1.5,
        walk_speed_mps: float = 1.3,
        person_height_m: float = 1.7,
        noise: ScriptNoise | None = None,
        seed: int = 0,
        start_s: float = 0.0,
        range_offset_m: float = RANGE_OFFSET_M,
    ) -> None:
        self.phases = list(phases)
        self.start_s = start_s  # clock time at which the script starts
        self.camera = RearCamera.from_mount(mount)
        self.follow_gap_m = follow_gap_m
        self.walk_speed_mps = walk_speed_mps
        self.person_height_m = person_height_m
        self.range_offset_m = range_offset_m  # the box shows the near side (as a render)
        self.noise = noise or ScriptNoise()
        self.rng = np.random.default_rng(seed)
        self.x_m = -start_gap_m
        self.y_m = 0.0
        self.speed_mps = 0.0
        self._t_s: float | None = None
        self._frame = 0
        self._lag_speed_mps: float | None = None

    # ---------------------------------------------------------------- script

    def phase_at(self, t_s: float) -> Phase:
        """The phase at clock time ``t_s``."""
        t_s -= self.start_s
        elapsed = 0.0
        for phase in self.phases:
            elapsed += phase.duration_s
            if t_s < elapsed:
                return phase
        return Phase("follow", math.inf)

    def phase_start_s(self, kind: PhaseKind, occurrence: int = 0) -> float:
        """Clock time at which the ``occurrence``-th phase of ``kind`` starts."""
        elapsed, seen = self.start_s, 0
        for phase in self.phases:
            if phase.kind == kind:
                if seen == occurrence:
                    return elapsed
                seen += 1
            elapsed += phase.duration_s
        raise ValueError(f"no phase {kind!r} #{occurrence}")

    # ----------------------------------------------------------------- world

    def step(self, t_s: float, robot: Odometry) -> None:
        """Advance the escortee to ``t_s`` given the robot's pose."""
        dt = 0.0 if self._t_s is None else t_s - self._t_s
        self._t_s = t_s
        if dt <= 0.0:
            return
        phase = self.phase_at(t_s)
        # Follow point: follow_gap_m behind the robot along its heading.
        c, s = math.cos(robot.yaw_rad), math.sin(robot.yaw_rad)
        fx = robot.x_m - self.follow_gap_m * c
        fy = robot.y_m - self.follow_gap_m * s
        dx, dy = fx - self.x_m, fy - self.y_m
        dist = math.hypot(dx, dy)
        if phase.kind == "stop":
            self._lag_speed_mps = None
            vx = vy = 0.0
        elif phase.kind == "lag":
            if self._lag_speed_mps is None:
                self._lag_speed_mps = phase.speed_factor * max(abs(robot.linear_mps), 0.6)
            ux, uy = (dx / dist, dy / dist) if dist > 1e-6 else (c, s)
            vx, vy = self._lag_speed_mps * ux, self._lag_speed_mps * uy
        else:
            # A person keeping station: match the robot's velocity, close the error.
            self._lag_speed_mps = None
            gain_per_s = 1.2
            vx = robot.linear_mps * c + gain_per_s * dx
            vy = robot.linear_mps * s + gain_per_s * dy
        speed = math.hypot(vx, vy)
        if speed > self.walk_speed_mps:
            vx, vy = vx * self.walk_speed_mps / speed, vy * self.walk_speed_mps / speed
        self.x_m += vx * dt
        self.y_m += vy * dt
        self.speed_mps = math.hypot(vx, vy)

    def gap_m(self, robot: Odometry) -> float:
        return math.hypot(self.x_m - robot.x_m, self.y_m - robot.y_m)

    def true_action(self, robot: Odometry) -> Action:
        if self.speed_mps < STATIONARY_MPS:
            return Action.STOPPING
        return Action.FOLLOWING if self.gap_m(robot) < FOLLOW_GAP_RULE_M else Action.LAGGING

    # ------------------------------------------------------------ perception

    def _to_robot(self, x_m: float, y_m: float, robot: Odometry) -> tuple[float, float]:
        dx, dy = x_m - robot.x_m, y_m - robot.y_m
        c, s = math.cos(robot.yaw_rad), math.sin(robot.yaw_rad)
        return c * dx + s * dy, -s * dx + c * dy

    def observe(self, t_s: float, robot: Odometry) -> Observation:
        """What perception would report for a frame captured at ``t_s``."""
        self._frame += 1
        phase = self.phase_at(t_s)
        subject: PersonDetection | None = None
        hidden = phase.kind == "hide" or self.rng.random() < self.noise.miss_probability
        if not hidden:
            x, y = self.x_m, self.y_m
            if phase.kind == "impostor":
                # The wrong person: standing off to the side of the real escortee.
                x -= phase.impostor_offset_m * math.sin(robot.yaw_rad)
                y += phase.impostor_offset_m * math.cos(robot.yaw_rad)
            rx, ry = self._to_robot(x, y, robot)
            box = self.camera.project_person(rx, ry, self.person_height_m, self.range_offset_m)
            if self.noise.box_px > 0:
                jitter = self.rng.normal(0.0, self.noise.box_px, 4)
                box = type(box)(
                    box.x1_px + jitter[0],
                    box.y1_px + jitter[1],
                    box.x2_px + jitter[2],
                    box.y2_px + jitter[3],
                )
            subject = PersonDetection(box=box, score=0.9, reid_distance=0.5)
        probs: tuple[float, float, float] | None = None
        if subject is not None:
            p = np.full(3, 0.05)
            p[int(self.true_action(robot))] = 0.9
            if self.noise.probs_noise > 0:
                p = np.clip(p + self.rng.normal(0, self.noise.probs_noise, 3), 1e-3, None)
            p = p / p.sum()
            probs = (float(p[0]), float(p[1]), float(p[2]))
        return Observation(
            stamp_s=t_s,
            frame_index=self._frame,
            subject=subject,
            people=(subject,) if subject else (),
            action_probs=probs,
        )
