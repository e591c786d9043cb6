"""The mocked base's options: :class:`MockBaseConfig`, from a robot or a ``mock://`` spec.

Spec: ``mock://NAME?opt=value&...`` (NAME is optional, shown in ``info``). Durations
take ``_s`` or ``_ms`` (``latency_ms=20`` == ``latency_s=0.02``). Options, with units:

==================  ==========  ===================================================
option              unit        meaning (default)
==================  ==========  ===================================================
latency             s / ms      a command takes effect this long after send (0)
tau                 s / ms      first-order response time constant; 0 = ideal (0)
watchdog            s / ms      no command received this long: the base brakes to
                                zero at its own deceleration; 0 = no watchdog
                                (robot.command_watchdog_s, else 0.5 s)
decel_mps2          m/s^2       the base's own braking deceleration (watchdog,
                                disable, refusal) (robot emergency linear accel, 1.5)
decel_radps2        rad/s^2     same, angular (robot emergency angular accel, 4.0)
max_mps             m/s         the base saturates |linear| here (robot limit, 1.5)
max_radps           rad/s       the base saturates |angular| here (robot limit, 1.5)
noise               m/s, rad/s  std of odometry speed noise, both axes (0)
noise_linear_mps    m/s         std of odometry linear-speed noise (overrides noise)
noise_angular_radps rad/s       std of odometry angular-speed noise (overrides noise)
seed                integer     seeds the noise and fault draws (0)
drop                probability a send is silently lost: DriverTimeoutError (0)
garbage             probability a reply is garbled: ProtocolError; ``true`` = 0.02 (0)
silent_after        s / ms      from this long after the first connect, the base
                                acknowledges no command: send, stop, enable and
                                disable raise DriverTimeoutError and nothing is
                                applied; odometry still reads (never)
disconnect_after    s / ms      at this time the link drops once:
                                DriverDisconnectedError until connect() (never)
refuse_after        s / ms      from this time the base latches an error, brakes and
                                refuses every command: DriverRefusedError (never)
refuse_until        s / ms      the error clears at this time; the base stays at
                                rest until the next command (never)
delay               s / ms      acknowledgements arrive this late: ``last_ack_s``
                                lags by it (0)
history_max         integer     samples kept in ``history`` (100000)
==================  ==========  ===================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

from escort_robot.config import RobotConfig

from ..errors import SpecError
from ..spec import Spec, duration_option_names, parse_spec

DEFAULT_GARBAGE_PROBABILITY = 0.02

# field -> (min, max), inclusive; shared by __post_init__ and from_spec.
_RANGES: dict[str, tuple[float, float]] = {
    "latency_s": (0.0, 5.0),
    "response_time_s": (0.0, 10.0),
    "watchdog_s": (0.0, 60.0),
    "brake_decel_mps2": (1e-3, 50.0),
    "brake_decel_radps2": (1e-3, 100.0),
    "max_linear_mps": (1e-3, 20.0),
    "max_angular_radps": (1e-3, 50.0),
    "noise_linear_mps": (0.0, 10.0),
    "noise_angular_radps": (0.0, 10.0),
    "drop_probability": (0.0, 1.0),
    "garbage_probability": (0.0, 1.0),
    "silent_after_s": (0.0, 1e7),
    "disconnect_after_s": (0.0, 1e7),
    "refuse_after_s": (0.0, 1e7),
    "refuse_until_s": (0.0, 1e7),
    "ack_delay_s": (0.0, 60.0),
}


@dataclass(frozen=True)
class MockBaseConfig:
    """Every option of the mocked base; see the module docstring for the spec names."""

    name: str = "mock"
    latency_s: float = 0.0
    response_time_s: float = 0.0  # first-order time constant tau; 0: speed = command
    watchdog_s: float = 0.5  # 0: no watchdog (a base that keeps going: for demos)
    brake_decel_mps2: float = 1.5
    brake_decel_radps2: float = 4.0
    max_linear_mps: float = 1.5
    max_angular_radps: float = 1.5
    noise_linear_mps: float = 0.0
    noise_angular_radps: float = 0.0
    seed: int = 0
    drop_probability: float = 0.0
    garbage_probability: float = 0.0
    silent_after_s: float | None = None  # all after the first connect()
    disconnect_after_s: float | None = None
    refuse_after_s: float | None = None
    refuse_until_s: float | None = None  # the refusal ends (needs refuse_after_s)
    ack_delay_s: float = 0.0
    history_max: int = 100_000

    def __post_init__(self) -> None:
        for name, (lo, hi) in _RANGES.items():
            value = getattr(self, name)
            if value is None:
                continue
            if not (math.isfinite(value) and lo <= value <= hi):
                raise ValueError(
                    f"MockBaseConfig.{name}={value!r}: expected a number in [{lo:g}, {hi:g}]"
                )
        if self.drop_probability + self.garbage_probability > 1.0:
            raise ValueError("MockBaseConfig: drop_probability + garbage_probability must be <= 1")
        if self.refuse_until_s is not None and (
            self.refuse_after_s is None or self.refuse_until_s <= self.refuse_after_s
        ):
            raise ValueError(
                f"MockBaseConfig.refuse_until_s={self.refuse_until_s}: needs refuse_after_s "
                f"(= {self.refuse_after_s}) before it"
            )
        if self.history_max < 1:
            raise ValueError(f"MockBaseConfig.history_max={self.history_max}: expected >= 1")

    @classmethod
    def from_robot(cls, robot: RobotConfig | None = None) -> MockBaseConfig:
        """Defaults taken from the robot: its watchdog, braking and speed limits."""
        if robot is None:
            return cls()
        em = robot.limits.emergency
        return cls(
            name=robot.name,
            watchdog_s=robot.command_watchdog_s,
            brake_decel_mps2=em.linear.acceleration,
            brake_decel_radps2=em.angular.acceleration,
            max_linear_mps=max(em.linear.velocity, robot.limits.normal.linear.velocity),
            max_angular_radps=max(em.angular.velocity, robot.limits.normal.angular.velocity),
        )

    @classmethod
    def from_spec(cls, spec: Spec | str, robot: RobotConfig | None = None) -> MockBaseConfig:
        """Parse ``mock://NAME?latency_ms=20&noise=0.01&watchdog_ms=500&drop=0.05&seed=1``."""
        sp = parse_spec(spec) if isinstance(spec, str) else spec
        if sp.scheme != "mock":
            raise ValueError(f"{sp.raw}: not a mock:// spec")
        durations = {
            "latency": "latency_s",
            "tau": "response_time_s",
            "watchdog": "watchdog_s",
            "silent_after": "silent_after_s",
            "disconnect_after": "disconnect_after_s",
            "refuse_after": "refuse_after_s",
            "refuse_until": "refuse_until_s",
            "delay": "ack_delay_s",
        }
        plain = {
            "decel_mps2": "brake_decel_mps2",
            "decel_radps2": "brake_decel_radps2",
            "max_mps": "max_linear_mps",
            "max_radps": "max_angular_radps",
            "noise_linear_mps": "noise_linear_mps",
            "noise_angular_radps": "noise_angular_radps",
            "drop": "drop_probability",
        }
        sp.check_known(
            [*duration_option_names(*durations), *plain, "noise", "garbage", "seed", "history_max"]
        )
        base = cls.from_robot(robot)
        values: dict[str, Any] = {f.name: getattr(base, f.name) for f in fields(cls)}
        if sp.path:
            values["name"] = sp.path
        noise = sp.get_float("noise", None, min=0.0, max=_RANGES["noise_linear_mps"][1])
        if noise is not None:
            values["noise_linear_mps"] = values["noise_angular_radps"] = noise
        for stem, name in durations.items():
            lo, hi = _RANGES[name]
            values[name] = sp.get_duration_s(stem, values[name], min_s=lo, max_s=hi)
        for option, name in plain.items():
            lo, hi = _RANGES[name]
            values[name] = sp.get_float(option, values[name], min=lo, max=hi)
        values["garbage_probability"] = _garbage_option(sp)
        values["seed"] = sp.get_int("seed", base.seed, min=0)
        values["history_max"] = sp.get_int("history_max", base.history_max, min=1)
        try:
            return cls(**values)
        except ValueError as exc:  # cross-option rules (drop + garbage <= 1, refuse window)
            raise SpecError(f"{sp.raw}: {exc}") from None


def _garbage_option(sp: Spec) -> float:
    text = sp.get_str("garbage", None)
    if text is None:
        return 0.0
    if text.strip().lower() in ("true", "yes", "on"):
        return DEFAULT_GARBAGE_PROBABILITY
    if text.strip().lower() in ("false", "no", "off"):
        return 0.0
    return sp.get_float("garbage", 0.0, min=0.0, max=1.0)
