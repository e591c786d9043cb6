"""A mocked differential base: the fake every test and the simulator drive.

It integrates commanded twists into a pose (unicycle model) lazily, up to
``clock.now_s()`` on every call, so it runs the same under a FakeClock (a minute of
escort in milliseconds) and under the real clock. It has its own command watchdog,
injects faults, and records a timestamped ``history`` (one :class:`BaseSample` per
send/stop) and ``events`` (watchdog trips, faults, enable/disable, connects).

Spec: ``mock://NAME?opt=value&...``; the options, their units and defaults are in
:mod:`escort_robot.hardware.bases.mock_base_config` (:class:`MockBaseConfig`).

Under a fake clock nothing can wait, so a lost acknowledgement raises
DriverTimeoutError at once (a real driver would wait for its ack timeout), and a
delayed one returns at once but reports its stamp only once it has "arrived".
A failed command is never applied; the watchdog is fed only by received commands.

Odometry noise: the reported speeds get white noise of the given std; the odometry
pose is dead-reckoned with velocity noise of that std correlated over one 100 Hz
encoder sample, so its drift does not depend on how often it is read. With noise off,
the odometry pose equals the true pose (:meth:`MockBase.true_odometry`).
"""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from escort_robot.angles import wrap_angle_rad
from escort_robot.clock import Clock
from escort_robot.types import ZERO_TWIST, Odometry, Twist

from ..errors import (
    DriverDisconnectedError,
    DriverRefusedError,
    DriverTimeoutError,
    HardwareError,
    NotConnectedError,
    ProtocolError,
)
from .mock_base_config import MockBaseConfig
from .motor import MotorDriver

_SUBSTEP_S = 0.002  # integration step while a speed changes (ramps, first-order lag)
_ENCODER_PERIOD_S = 0.01  # correlation time of odometry velocity noise
_SETTLED = 1e-9  # |v - target| below this: snap to the target


class BaseSample(NamedTuple):
    """One command the mock was given, and what the base was doing at that moment.

    A named tuple (immutable): one is kept per command sent, every tick, and a frozen
    dataclass costs three times as much to build."""

    stamp_s: float  # clock time of the call
    kind: str  # "send" or "stop"
    commanded: Twist  # what the caller asked for
    actual: Twist  # the base's true speed at stamp_s
    pose: Odometry  # the base's true pose at stamp_s
    outcome: str  # "ack" or the error class name ("DriverTimeoutError", ...)


@dataclass(frozen=True, slots=True)
class BaseEvent:
    """Something the base did by itself or was told outside send()."""

    stamp_s: float
    kind: str  # connect, reconnect, disconnect, enable, disable, watchdog, silent,
    #            link_lost, refusing, refusal_cleared, drop, garbage, saturated
    detail: str = ""


def _arc(v_mps: float, w_radps: float, dt_s: float) -> tuple[float, float, float]:
    """Exact unicycle displacement in the start body frame: (dx, dy, dyaw)."""
    dyaw = w_radps * dt_s
    if abs(dyaw) < 1e-9:
        # sin/cos expansion to 2nd order; avoids 0/0 on a straight line.
        return v_mps * dt_s, 0.5 * v_mps * dt_s * dyaw, dyaw
    r = v_mps / w_radps
    return r * math.sin(dyaw), r * (1.0 - math.cos(dyaw)), dyaw


def _compose(
    pose: tuple[float, float, float], d: tuple[float, float, float]
) -> tuple[float, float, float]:
    x, y, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    return x + c * d[0] - s * d[1], y + s * d[0] + c * d[1], wrap_angle_rad(yaw + d[2])


class MockBase(MotorDriver):
    """A simulated base behind the MotorDriver interface (see the module docstring)."""

    def __init__(self, config: MockBaseConfig, clock: Clock) -> None:
        self.config = config
        self._clock = clock
        self._lock = threading.RLock()
        self.history: deque[BaseSample] = deque(maxlen=config.history_max)
        self.events: list[BaseEvent] = []
        self._fault_rng = np.random.default_rng([config.seed, 1])
        self._noise_rng = np.random.default_rng([config.seed, 2])
        self._opened = False
        self._link_up = False
        self._connects = 0
        self._enabled = True
        self._silent = False
        self._refusing = False
        self._saturated = False
        self._t_s: float | None = None  # physics time; starts at the first connect()
        self._faults_at: dict[str, float] = {}  # kind -> absolute clock time, until fired
        self._pose = (0.0, 0.0, 0.0)  # true (x_m, y_m, yaw_rad)
        self._odom = (0.0, 0.0, 0.0)  # dead-reckoned
        self._v_mps = 0.0
        self._w_radps = 0.0
        self._target = ZERO_TWIST
        self._braking = False  # ramp at the base's own deceleration instead of tracking
        self._pending: deque[tuple[float, Twist]] = deque()  # (arrival_s, twist)
        self._last_rx_s: float | None = None
        self._watchdog_tripped = False
        self._acks: deque[float] = deque()  # send stamps whose ack has not "arrived"
        self._last_ack_s: float | None = None

    # ---------------------------------------------------------------- lifecycle

    def connect(self) -> None:
        with self._lock:
            now = self._clock.now_s()
            if self._t_s is None:
                self._t_s = now
                cfg = self.config
                for kind, after in (
                    ("silent", cfg.silent_after_s),
                    ("link_lost", cfg.disconnect_after_s),
                    ("refusing", cfg.refuse_after_s),
                    ("refusal_cleared", cfg.refuse_until_s),
                ):
                    if after is not None:
                        self._faults_at[kind] = now + after
            self._advance(now)
            if self._opened and self._link_up:
                return
            self._event(now, "reconnect" if self._connects else "connect")
            self._connects += 1
            self._opened = self._link_up = True

    def disconnect(self) -> None:
        with self._lock:
            if not self._opened:
                return
            self._command(ZERO_TWIST, "stop", swallow=True)
            self._opened = self._link_up = False
            self._event(self._clock.now_s(), "disconnect")

    @property
    def is_connected(self) -> bool:
        with self._lock:
            self._advance(self._clock.now_s())
            return self._opened and self._link_up

    # ----------------------------------------------------------------- commands

    def send(self, twist: Twist) -> None:
        self._command(twist, "send", swallow=False)

    def stop(self) -> None:
        self._command(ZERO_TWIST, "stop", swallow=True)

    def enable(self) -> None:
        with self._lock:
            now = self._check(self._clock.now_s(), "enable")
            if not self._enabled:
                self._enabled = True
                self._event(now, "enable")

    def disable(self) -> None:
        with self._lock:
            now = self._check(self._clock.now_s(), "disable")
            if self._enabled:
                self._enabled = False
                self._brake()
                self._event(now, "disable")

    def odometry(self) -> Odometry:
        with self._lock:
            now = self._check_open(self._clock.now_s(), "read odometry")
            nl, na = self.config.noise_linear_mps, self.config.noise_angular_radps
            v = self._v_mps + (self._noise_rng.normal(0.0, nl) if nl > 0 else 0.0)
            w = self._w_radps + (self._noise_rng.normal(0.0, na) if na > 0 else 0.0)
            x, y, yaw = self._odom  # positional: a starred call with keywords costs more
            return Odometry(now, x, y, yaw, float(v), float(w))

    def true_odometry(self) -> Odometry:
        """Ground truth (no noise, no faults, works while disconnected): for the simulator."""
        with self._lock:
            now = self._clock.now_s()
            self._advance(now)
            return Odometry(now, *self._pose, linear_mps=self._v_mps, angular_radps=self._w_radps)

    @property
    def last_ack_s(self) -> float | None:
        with self._lock:
            now = self._clock.now_s()
            while self._acks and self._acks[0] + self.config.ack_delay_s <= now:
                self._last_ack_s = self._acks.popleft()
            return self._last_ack_s

    @property
    def enabled(self) -> bool:
        return self._enabled

    @property
    def info(self) -> dict[str, str]:
        with self._lock:
            self._advance(self._clock.now_s())
            return {
                "model": "MockBase",
                "firmware": "mock-1",
                "name": self.config.name,
                "state": self._state(),
                "watchdog_s": f"{self.config.watchdog_s:g}",
                "latency_s": f"{self.config.latency_s:g}",
            }

    # ---------------------------------------------------------------- internals

    def _state(self) -> str:
        if not self._opened:
            return "closed"
        if not self._link_up:
            return "link lost"
        if self._silent:
            return "silent"
        if self._refusing:
            return "refusing"
        if not self._enabled:
            return "disabled"
        return "watchdog" if self._watchdog_tripped and self._braking else "ok"

    def _event(self, stamp_s: float, kind: str, detail: str = "") -> None:
        self.events.append(BaseEvent(stamp_s, kind, detail))

    def _check_open(self, now: float, action: str) -> float:
        """Advance physics to now; raise unless the link is open and up."""
        self._advance(now)
        if not self._opened:
            raise NotConnectedError(self.config.name, action)
        if not self._link_up:
            raise DriverDisconnectedError(f"{self.config.name}: link lost; cannot {action}")
        return now

    def _check(self, now: float, action: str) -> float:
        """As _check_open, and a command must be acknowledged (not silent)."""
        self._check_open(now, action)
        if self._silent:
            raise DriverTimeoutError(f"{self.config.name}: no acknowledgement ({action})")
        return now

    def _command(self, twist: Twist, kind: str, *, swallow: bool) -> None:
        with self._lock:
            now = self._clock.now_s()
            try:
                self._check(now, "send")
                self._transact(now, twist)
            except HardwareError as exc:
                self._sample(now, kind, twist, type(exc).__name__)
                if swallow:
                    return
                raise
            self._acks.append(now)
            self._sample(now, kind, twist, "ack")

    def _transact(self, now: float, twist: Twist) -> None:
        name = self.config.name
        if not twist.is_finite():
            raise DriverRefusedError(f"{name}: refused non-finite command {twist}")
        p_garbage, p_drop = self.config.garbage_probability, self.config.drop_probability
        if p_garbage > 0.0 or p_drop > 0.0:
            u = float(self._fault_rng.random())  # one draw per send: stable sequences
            if u < p_garbage:
                self._event(now, "garbage")
                raise ProtocolError(f"{name}: garbled reply (bad checksum)")
            if u < p_garbage + p_drop:
                self._event(now, "drop")
                raise DriverTimeoutError(f"{name}: command lost, no acknowledgement")
        if self._refusing:
            raise DriverRefusedError(f"{name}: controller in error state, refusing commands")
        moving = twist.linear_mps != 0.0 or twist.angular_radps != 0.0
        if moving and not self._enabled:
            raise DriverRefusedError(f"{name}: power stage disabled; call enable() first")
        lin = max(-self.config.max_linear_mps, min(self.config.max_linear_mps, twist.linear_mps))
        ang = max(
            -self.config.max_angular_radps, min(self.config.max_angular_radps, twist.angular_radps)
        )
        saturated = (lin, ang) != (twist.linear_mps, twist.angular_radps)
        if saturated and not self._saturated:
            self._event(now, "saturated", f"{twist} -> ({lin:g}, {ang:g})")
        self._saturated = saturated
        # Within the limits min/max hand back the very floats given: the command itself
        # is what the base applies (no copy; every send).
        same = lin is twist.linear_mps and ang is twist.angular_radps
        applied = twist if same else Twist(lin, ang)
        if self.config.latency_s > 0.0:
            self._pending.append((now + self.config.latency_s, applied))
        else:
            self._arrive(now, applied)

    def _sample(self, now: float, kind: str, twist: Twist, outcome: str) -> None:
        v, w = self._v_mps, self._w_radps
        # A base without lag moves at the command it was just given (the same floats):
        # the sample shares that twist instead of copying it, every send.
        actual = twist if v is twist.linear_mps and w is twist.angular_radps else Twist(v, w)
        x, y, yaw = self._pose
        pose = Odometry(now, x, y, yaw, v, w)
        self.history.append(BaseSample(now, kind, twist, actual, pose, outcome))

    def _arrive(self, t_s: float, twist: Twist) -> None:
        """A command reaches the motor controller."""
        self._last_rx_s = t_s
        self._watchdog_tripped = False
        if self._refusing or not self._enabled:
            return  # only zero got through (checked at send); keep braking
        self._target = twist
        self._braking = False
        if self.config.response_time_s == 0.0:
            self._v_mps, self._w_radps = twist.linear_mps, twist.angular_radps

    def _brake(self) -> None:
        self._target = ZERO_TWIST
        self._braking = True

    def _watchdog_deadline(self) -> float | None:
        if self.config.watchdog_s <= 0.0 or self._watchdog_tripped or self._last_rx_s is None:
            return None
        return self._last_rx_s + self.config.watchdog_s

    def _advance(self, t_end: float) -> None:
        """Integrate up to t_end, handling arrivals, faults and the watchdog in time order."""
        if self._t_s is None:
            return
        self._process_due(self._t_s)  # faults scheduled "0 s after connect"
        while self._t_s < t_end:
            t_next = t_end
            if self._pending:
                t_next = min(t_next, self._pending[0][0])
            deadline = self._watchdog_deadline()
            if deadline is not None:
                t_next = min(t_next, deadline)
            if self._faults_at:
                t_next = min(t_next, *self._faults_at.values())
            t_next = max(t_next, self._t_s)
            self._integrate(t_next - self._t_s)
            self._t_s = t_next
            self._process_due(t_next)

    def _process_due(self, t_s: float) -> None:
        while self._pending and self._pending[0][0] <= t_s:
            self._arrive(*self._pending.popleft())
        faults_at = self._faults_at
        # Sorted only when a fault is scheduled (most bases have none, every call).
        for kind, at_s in sorted(faults_at.items(), key=lambda kv: kv[1]) if faults_at else ():
            if at_s > t_s:
                continue
            del self._faults_at[kind]
            self._event(at_s, kind)
            if kind == "silent":
                self._silent = True
            elif kind == "link_lost":
                self._link_up = False
            elif kind == "refusal_cleared":
                self._refusing = False
            else:
                self._refusing = True
                self._brake()
        deadline = self._watchdog_deadline()
        if deadline is not None and deadline <= t_s:
            self._watchdog_tripped = True
            if self._target != ZERO_TWIST or self._v_mps != 0.0 or self._w_radps != 0.0:
                self._brake()
                self._event(deadline, "watchdog", f"no command for {self.config.watchdog_s:g} s")

    def _integrate(self, dt_s: float) -> None:
        remaining = dt_s
        while remaining > 0.0:
            tv, tw = self._target.linear_mps, self._target.angular_radps
            if abs(self._v_mps - tv) < _SETTLED and abs(self._w_radps - tw) < _SETTLED:
                self._v_mps, self._w_radps = tv, tw
                self._move(tv, tw, remaining)  # constant speed: one exact arc
                return
            h = min(remaining, _SUBSTEP_S)
            v1 = self._axis(self._v_mps, tv, self.config.brake_decel_mps2, h)
            w1 = self._axis(self._w_radps, tw, self.config.brake_decel_radps2, h)
            self._move(0.5 * (self._v_mps + v1), 0.5 * (self._w_radps + w1), h)
            self._v_mps, self._w_radps = v1, w1
            remaining -= h

    def _axis(self, v: float, target: float, decel: float, h_s: float) -> float:
        if self._braking:
            step = decel * h_s
            return target if abs(target - v) <= step else v + math.copysign(step, target - v)
        tau = self.config.response_time_s
        if tau <= 0.0:
            return target
        return target + (v - target) * math.exp(-h_s / tau)  # first-order lag

    def _move(self, v_mps: float, w_radps: float, dt_s: float) -> None:
        d = _arc(v_mps, w_radps, dt_s)
        self._pose = _compose(self._pose, d)
        nl, na = self.config.noise_linear_mps, self.config.noise_angular_radps
        if not (nl > 0.0 or na > 0.0):
            # Noise off: both poses start at the origin and take the same steps, so the
            # odometry is the true pose, to the bit; not composed a second time.
            self._odom = self._pose
            return
        # Velocity noise correlated over one encoder sample integrates to a random
        # walk: std of the distance error = noise * sqrt(T_enc * dt).
        k = math.sqrt(_ENCODER_PERIOD_S * dt_s)
        ds = float(self._noise_rng.normal(0.0, nl * k)) if nl > 0 else 0.0
        dth = float(self._noise_rng.normal(0.0, na * k)) if na > 0 else 0.0
        d = (d[0] + ds, d[1], d[2] + dth)
        self._odom = _compose(self._odom, d)
