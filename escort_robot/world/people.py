"""Shared person state and the walking dynamics every simulated person uses."""

from __future__ import annotations

import math
from dataclasses import dataclass

from escort_robot.angles import wrap_angle_rad
from escort_robot.world.identity import Appearance
from escort_robot.world.venue import Venue

MAX_TURN_RATE_RADPS = 3.0
PERSONAL_SPACE_M = 0.55  # passers-by do not walk through the escortee or the robot
MAX_YIELD_S = 2.5


@dataclass(frozen=True, slots=True)
class PersonState:
    """A snapshot of one person in the world frame."""

    identity: int
    x_m: float
    y_m: float
    heading_rad: float  # direction the body faces
    speed_mps: float
    gait_phase_rad: float  # advances with walking; 0 and pi: legs passing each other
    is_escortee: bool
    appearance: Appearance
    role: str = "escortee"  # escortee, walker, crosser, stander, shadow


def stride_frequency_hz(speed_mps: float) -> float:
    """Full gait cycles (two steps) per second at a walking speed; 0 when standing.

    Fitted to ~0.95 Hz (a 1.35 m stride) at 1.3 m/s, the comfortable adult pace.
    """
    if speed_mps < 0.05:
        return 0.0
    return min(1.35, max(0.55, 0.53 + 0.32 * speed_mps))


class Walker:
    """Mutable kinematic state: position, velocity, heading, gait phase."""

    __slots__ = (
        "active",
        "appearance",
        "blocked_s",
        "heading",
        "identity",
        "lane_m",
        "params",
        "phase",
        "role",
        "s_m",
        "vx",
        "vy",
        "wait_s",
        "x",
        "y",
    )

    def __init__(self, identity: int, appearance: Appearance, role: str) -> None:
        self.identity = identity
        self.appearance = appearance
        self.role = role
        self.x = self.y = self.vx = self.vy = 0.0
        self.heading = 0.0
        self.phase = 0.0
        self.active = False
        self.s_m = 0.0  # route coordinate, tracked for roles that use it
        self.lane_m = 0.0
        self.wait_s = 0.0  # inactive until this runs out
        self.params: dict[str, float] = {}
        self.blocked_s = 0.0  # how long we have been waiting for someone to pass

    @property
    def speed(self) -> float:
        return math.hypot(self.vx, self.vy)

    def place(self, x: float, y: float, heading: float) -> None:
        self.x, self.y, self.heading = x, y, heading
        self.vx = self.vy = 0.0
        self.active = True

    def drive(
        self,
        venue: Venue,
        dt_s: float,
        vx_des: float,
        vy_des: float,
        accel_mps2: float = 1.5,
        face_xy: tuple[float, float] | None = None,
        keep_clear: tuple[tuple[float, float], ...] = (),
    ) -> bool:
        """Move toward a desired velocity with bounded acceleration; False if a wall stopped us.

        The body turns to face the direction of walking, or ``face_xy`` when nearly still.
        A step that would come within PERSONAL_SPACE_M of a point in ``keep_clear`` (the
        escortee, the robot) is not taken: the person waits, for up to MAX_YIELD_S.
        """
        if keep_clear and self._would_crowd(vx_des, vy_des, dt_s, keep_clear):
            self.vx = self.vy = 0.0
            self.blocked_s += dt_s
            return True
        self.blocked_s = 0.0
        dvx, dvy = vx_des - self.vx, vy_des - self.vy
        dv = math.hypot(dvx, dvy)
        max_dv = accel_mps2 * dt_s
        if dv > max_dv:
            dvx, dvy = dvx * max_dv / dv, dvy * max_dv / dv
        self.vx += dvx
        self.vy += dvy
        moved = True
        nx, ny = self.x + self.vx * dt_s, self.y + self.vy * dt_s
        if venue.walkable_at(nx, ny):
            self.x, self.y = nx, ny
        elif venue.walkable_at(nx, self.y):
            self.x, self.vy = nx, 0.0
        elif venue.walkable_at(self.x, ny):
            self.y, self.vx = ny, 0.0
        else:
            self.vx = self.vy = 0.0
            moved = False
        speed = self.speed
        if speed > 0.25:
            self.turn_toward(math.atan2(self.vy, self.vx), dt_s)
        elif face_xy is not None:
            self.turn_toward(math.atan2(face_xy[1] - self.y, face_xy[0] - self.x), dt_s * 0.5)
        self.phase = (self.phase + 2 * math.pi * stride_frequency_hz(speed) * dt_s) % (2 * math.pi)
        return moved

    def _would_crowd(
        self, vx: float, vy: float, dt_s: float, points: tuple[tuple[float, float], ...]
    ) -> bool:
        if self.blocked_s > MAX_YIELD_S:
            return False  # waited long enough: squeeze past
        nx, ny = self.x + vx * dt_s, self.y + vy * dt_s
        for ox, oy in points:
            d_new = math.hypot(nx - ox, ny - oy)
            if d_new < PERSONAL_SPACE_M and d_new < math.hypot(self.x - ox, self.y - oy):
                return True
        return False

    def turn_toward(self, heading: float, dt_s: float) -> None:
        err = wrap_angle_rad(heading - self.heading)
        step = MAX_TURN_RATE_RADPS * dt_s
        self.heading += max(-step, min(step, err))

    def snapshot(self, is_escortee: bool) -> PersonState:
        return PersonState(
            identity=self.identity,
            x_m=self.x,
            y_m=self.y,
            heading_rad=wrap_angle_rad(self.heading),
            speed_mps=self.speed,
            gait_phase_rad=self.phase,
            is_escortee=is_escortee,
            appearance=self.appearance,
            role=self.role,
        )
