"""RoboClaw settings and the differential-drive kinematics, in encoder counts.

:class:`RoboClawConfig` holds the ``roboclaw://`` spec options (documented, with units
and defaults, in :mod:`~escort_robot.hardware.bases.roboclaw`); :class:`DiffDrive` converts
body twists to wheel speeds in quadrature counts per second and back::

    v_left  = v - w * b / 2          v = (v_left + v_right) / 2
    v_right = v + w * b / 2          w = (v_right - v_left) / b
    counts/s = v_wheel / (2 * pi * r) * N

with wheel radius r, track width b and N quadrature counts per wheel revolution.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from escort_robot.config import KinematicsConfig, RobotConfig
from escort_robot.types import Twist

from ..errors import SpecError
from ..spec import Spec, duration_option_names, parse_spec
from . import roboclaw_protocol as rp

BAUD_RATES = (2400, 9600, 19200, 38400, 57600, 115200, 230400, 460800)


@dataclass(frozen=True)
class RoboClawConfig:
    """Link and controller settings; see the module docstring for the spec options."""

    port: str
    baud: int = 38400
    address: int = 0x80
    timeout_s: float = 0.03
    retries: int = 2
    serial_timeout_s: float = 0.5
    accel_mps2: float = 2.4

    def __post_init__(self) -> None:
        if not self.port:
            raise ValueError("RoboClawConfig.port is empty; expected a device such as /dev/ttyACM0")
        if self.baud not in BAUD_RATES:
            raise ValueError(f"RoboClawConfig.baud={self.baud}: expected one of {BAUD_RATES}")
        rp.check_address(self.address)
        checks = (
            ("timeout_s", self.timeout_s, 0.001, 2.0),
            ("retries", self.retries, 0, 10),
            ("serial_timeout_s", self.serial_timeout_s, 0.1, rp.SERIAL_TIMEOUT_MAX_S),
            ("accel_mps2", self.accel_mps2, 0.01, 50.0),
        )
        for name, value, lo, hi in checks:
            if not (math.isfinite(value) and lo <= value <= hi):
                raise ValueError(f"RoboClawConfig.{name}={value!r}: expected in [{lo:g}, {hi:g}]")
        tenths = self.serial_timeout_s / rp.SERIAL_TIMEOUT_STEP_S
        if abs(tenths - round(tenths)) > 1e-6:
            raise ValueError(
                f"RoboClawConfig.serial_timeout_s={self.serial_timeout_s:g}: the controller "
                "counts tenths of a second; expected a multiple of 0.1 s"
            )

    @classmethod
    def from_robot(cls, port: str, robot: RobotConfig | None = None) -> RoboClawConfig:
        """Defaults from the robot: its command watchdog and its emergency profile."""
        if robot is None:
            return cls(port=port)
        tenths = max(1, math.floor(robot.command_watchdog_s / rp.SERIAL_TIMEOUT_STEP_S + 1e-9))
        em = robot.limits.emergency
        wheel_accel = em.linear.acceleration + em.angular.acceleration * (
            0.5 * robot.kinematics.track_width_m
        )
        return cls(
            port=port,
            serial_timeout_s=round(tenths * rp.SERIAL_TIMEOUT_STEP_S, 1),
            accel_mps2=min(50.0, wheel_accel),
        )

    @classmethod
    def from_spec(cls, spec: Spec | str, robot: RobotConfig | None = None) -> RoboClawConfig:
        """Parse ``roboclaw:///dev/ttyACM0?baud=38400&address=128&timeout_ms=30``."""
        sp = parse_spec(spec) if isinstance(spec, str) else spec
        if sp.scheme != "roboclaw":
            raise SpecError(f"{sp.raw}: not a roboclaw:// spec")
        if not sp.path:
            raise SpecError(
                f"{sp.raw}: no serial device; expected roboclaw:///dev/ttyACM0?baud=38400"
            )
        sp.check_known(
            [
                "baud",
                "address",
                "retries",
                "accel_mps2",
                *duration_option_names("timeout", "serial_timeout"),
            ]
        )
        base = cls.from_robot(sp.path, robot)
        baud = sp.get_int("baud", base.baud, min=min(BAUD_RATES), max=max(BAUD_RATES))
        if baud not in BAUD_RATES:
            raise sp.error("baud", str(baud), "one of " + ", ".join(map(str, BAUD_RATES)))
        serial_timeout = sp.get_duration_s(
            "serial_timeout", base.serial_timeout_s, min_s=0.1, max_s=rp.SERIAL_TIMEOUT_MAX_S
        )
        assert serial_timeout is not None
        tenths = serial_timeout / rp.SERIAL_TIMEOUT_STEP_S
        if abs(tenths - round(tenths)) > 1e-6:
            raise SpecError(
                f"{sp.raw}: serial_timeout {serial_timeout:g} s is not a multiple of 0.1 s "
                "(the controller counts tenths of a second)"
            )
        timeout = sp.get_duration_s("timeout", base.timeout_s, min_s=0.001, max_s=2.0)
        assert timeout is not None
        return cls(
            port=sp.path,
            baud=baud,
            address=sp.get_int("address", base.address, min=rp.ADDRESS_MIN, max=rp.ADDRESS_MAX),
            timeout_s=timeout,
            retries=sp.get_int("retries", base.retries, min=0, max=10),
            serial_timeout_s=round(serial_timeout, 1),
            accel_mps2=sp.get_float("accel_mps2", base.accel_mps2, min=0.01, max=50.0),
        )


@dataclass(frozen=True)
class DiffDrive:
    """Differential-drive kinematics in encoder counts (see the module docstring)."""

    wheel_radius_m: float
    track_width_m: float
    counts_per_rev: int

    @classmethod
    def from_config(cls, k: KinematicsConfig) -> DiffDrive:
        return cls(k.wheel_radius_m, k.track_width_m, k.encoder_counts_per_rev)

    @property
    def counts_per_m(self) -> float:
        return self.counts_per_rev / (2.0 * math.pi * self.wheel_radius_m)

    def wheel_cps(self, twist: Twist) -> tuple[float, float]:
        """(left, right) wheel speeds in counts/s."""
        half = 0.5 * self.track_width_m * twist.angular_radps
        k = self.counts_per_m
        return (twist.linear_mps - half) * k, (twist.linear_mps + half) * k

    def body_twist(self, left_cps: float, right_cps: float) -> Twist:
        left, right = left_cps / self.counts_per_m, right_cps / self.counts_per_m
        return Twist(0.5 * (left + right), (right - left) / self.track_width_m)
