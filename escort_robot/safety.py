"""The last stage every command passes before the motor driver.

:class:`SafetyLayer` trusts nothing above it. Per tick, in order:

1. latched (after ``latch()``, a non-finite command or a silent base): ignore the
   input; brake jerk-limited from the last output to rest at the emergency
   acceleration and jerk, then send zeros until an explicit ``reset()`` (accepted
   only once the brake has finished);
2. a non-finite command: rejected, fault named by field, and the layer latches (a
   NaN reaching the final stage means nothing above it can be trusted);
3. after a ``reset()``: zeros until the input itself has come to rest once, so a
   stale command left over from before the stop cannot restart the robot;
4. each speed clamped to the most restrictive limit: min of the normal and
   emergency velocity limits and any ``extra_speed_cap_mps`` a caller set (a
   hospital zone); the caller passes venue and robot limits already combined;
5. the change from the previous output clamped to the emergency acceleration, a
   last line of defence that never binds while the profiler above works.

``assess`` watches the base's acknowledgements: a command left unacknowledged for
longer than ``driver_ack_timeout_s`` is a fault, and latches the layer.
Stale perception is not a fault here (it makes the estimate "not seen" and the
behaviours halt); :func:`perception_stale` is the shared test for it.
"""

from __future__ import annotations

import math
from collections import deque
from typing import NamedTuple

from escort_robot.config import Limits
from escort_robot.motion.profile import JerkLimitedBrake
from escort_robot.types import ZERO_TWIST, Mode, Twist

# Input below this (m/s and rad/s) counts as "at rest" for re-arming after a reset.
_REST_EPS = 1e-3
# Relative slack on the acceleration clamp, so that float noise on a command that
# sits exactly on the limit is not reported as clamped.
_RATE_RTOL = 1e-6


class SafetyVerdict(NamedTuple):
    """What the layer lets through: ``twist`` to send; ``fault`` raised this tick
    (None: none); ``clamped``: the output differs from the input.

    A named tuple (immutable, as the records are): one is built every tick and read at
    once by the control stack, and a frozen dataclass costs twice as much to build."""

    twist: Twist
    fault: str | None = None
    clamped: bool = False


def perception_stale(now_s: float, last_perception_s: float | None, max_age_s: float) -> bool:
    """True when no perception arrived, or the newest is older than ``max_age_s``."""
    if last_perception_s is None or not math.isfinite(last_perception_s):
        return True
    return not (now_s - last_perception_s <= max_age_s)


class SafetyLayer:
    """Final command filter and driver watchdog (see the module docstring)."""

    def __init__(
        self,
        limits: Limits,
        period_s: float,
        driver_ack_timeout_s: float,
        *,
        extra_speed_cap_mps: float | None = None,
    ) -> None:
        if not (math.isfinite(period_s) and period_s > 0.0):
            raise ValueError(f"period_s must be a positive number of seconds, got {period_s}")
        if not (math.isfinite(driver_ack_timeout_s) and driver_ack_timeout_s > 0.0):
            raise ValueError(f"driver_ack_timeout_s must be positive, got {driver_ack_timeout_s}")
        self.limits = limits
        self.period_s = float(period_s)
        self.driver_ack_timeout_s = float(driver_ack_timeout_s)
        self._extra_cap_mps: float | None = None
        # What filter() clamps to every tick, worked out once from the limits (frozen)
        # and again when the extra cap changes: the caps and each axis' speed step.
        emerg = limits.emergency
        self._steps = (
            emerg.linear.acceleration * self.period_s,
            emerg.angular.acceleration * self.period_s,
        )
        self._caps = (0.0, 0.0)
        self.extra_speed_cap_mps = extra_speed_cap_mps

        self._out = [0.0, 0.0]  # last output (linear, angular)
        self._out_accel = [0.0, 0.0]  # finite-difference acceleration of the last output
        self._latch_reason: str | None = None
        self._brakes: tuple[JerkLimitedBrake, JerkLimitedBrake] | None = None
        self._brake_elapsed_s = 0.0
        self._armed = True
        # Stamps of commands sent and not yet acknowledged, oldest first.
        self._unacked_s: deque[float] = deque(maxlen=100_000)

    perception_stale = staticmethod(perception_stale)

    # -------------------------------------------------------------- settings

    @property
    def extra_speed_cap_mps(self) -> float | None:
        """An extra |linear| cap set by a caller (None: none); the smallest cap wins."""
        return self._extra_cap_mps

    @extra_speed_cap_mps.setter
    def extra_speed_cap_mps(self, cap_mps: float | None) -> None:
        if cap_mps is not None and not (math.isfinite(cap_mps) and cap_mps >= 0.0):
            raise ValueError(f"extra_speed_cap_mps must be None or >= 0 m/s, got {cap_mps}")
        self._extra_cap_mps = None if cap_mps is None else float(cap_mps)
        lin = min(self.limits.normal.linear.velocity, self.limits.emergency.linear.velocity)
        if self._extra_cap_mps is not None:
            lin = min(lin, self._extra_cap_mps)
        ang = min(self.limits.normal.angular.velocity, self.limits.emergency.angular.velocity)
        self._caps = (lin, ang)

    def speed_caps(self) -> tuple[float, float]:
        """(|linear| m/s, |angular| rad/s) caps in force now."""
        return self._caps

    # ----------------------------------------------------------------- latch

    @property
    def latched(self) -> bool:
        return self._latch_reason is not None

    @property
    def latch_reason(self) -> str | None:
        return self._latch_reason

    @property
    def braking(self) -> bool:
        """Latched and the brake to rest has not finished yet."""
        return self._brakes is not None

    def latch(self, reason: str) -> None:
        """Stop: brake to rest at the emergency limits, then zeros until ``reset()``.

        Latching again keeps the first reason and the brake already running.
        """
        if self._latch_reason is not None:
            return
        self._latch_reason = str(reason) or "latched"
        emerg = self.limits.emergency
        self._brakes = (
            JerkLimitedBrake(self._out[0], self._out_accel[0], emerg.linear),
            JerkLimitedBrake(self._out[1], self._out_accel[1], emerg.angular),
        )
        self._brake_elapsed_s = 0.0

    def reset(self) -> bool:
        """The operator's explicit reset: clear the latch once the brake has finished.

        Returns False (and stays latched) while still braking. Never commands motion:
        the output stays zero until the input has itself been at rest once.
        """
        if self._latch_reason is None:
            return True
        if self._brakes is not None:
            return False
        self._latch_reason = None
        self._armed = False
        return True

    # ------------------------------------------------------------------ tick

    def assess(self, now_s: float, last_ack_s: float | None) -> str | None:
        """A fault text when the base has left a command unacknowledged too long.

        An acknowledgement at ``last_ack_s`` covers every command filtered at or
        before it (same clock). Nothing sent yet: nothing expected, None.
        """
        if last_ack_s is not None and math.isfinite(last_ack_s):
            while self._unacked_s and self._unacked_s[0] <= last_ack_s:
                self._unacked_s.popleft()
        if not self._unacked_s:
            return None
        waited_s = now_s - self._unacked_s[0]
        if waited_s <= self.driver_ack_timeout_s:
            return None
        since = "never acknowledged" if last_ack_s is None else f"last ack at {last_ack_s:.3f} s"
        fault = (
            f"motor driver silent: command from {self._unacked_s[0]:.3f} s unacknowledged "
            f"for {waited_s:.3f} s (timeout {self.driver_ack_timeout_s} s, {since})"
        )
        self.latch(fault)
        return fault

    def filter(self, twist: Twist, now_s: float, mode: Mode | None = None) -> SafetyVerdict:
        """The twist to send this tick. ``mode`` only labels fault texts."""
        self._unacked_s.append(float(now_s))
        fault: str | None = None
        latched = self._latch_reason is not None  # self.latched, without the property call
        if not latched and not twist.is_finite():
            bad = [
                f"{name}={value}"
                for name, value in (
                    ("linear_mps", twist.linear_mps),
                    ("angular_radps", twist.angular_radps),
                )
                if not math.isfinite(value)
            ]
            where = f" in mode {mode.value}" if mode is not None else ""
            fault = f"non-finite command rejected{where}: {', '.join(bad)}"
            self.latch(fault)
            latched = True
        if latched:
            out = self._brake_step()
            return SafetyVerdict(out, fault, clamped=not _same(out, twist))

        if not self._armed:
            at_rest = abs(twist.linear_mps) <= _REST_EPS and abs(twist.angular_radps) <= _REST_EPS
            self._armed = at_rest
            self._emit(0.0, 0.0)
            return SafetyVerdict(ZERO_TWIST, None, clamped=not _same(ZERO_TWIST, twist))

        lin_cap, ang_cap = self._caps
        lin = self._limit(0, twist.linear_mps, lin_cap)
        ang = self._limit(1, twist.angular_radps, ang_cap)
        self._emit(lin, ang)
        if lin is twist.linear_mps and ang is twist.angular_radps:
            # Let through unchanged (_limit hands back the very float it was given): the
            # input is the output, not a copy of it (one object fewer a tick).
            return SafetyVerdict(twist, None, clamped=False)
        out = Twist(lin, ang)
        return SafetyVerdict(out, None, clamped=not _same(out, twist))

    # -------------------------------------------------------------- helpers

    def _limit(self, i: int, value: float, cap: float) -> float:
        """``value`` within ``cap`` and within one emergency-deceleration step of the last
        output on axis ``i``."""
        value = max(-cap, min(cap, value))
        step = self._steps[i]
        prev = self._out[i]
        if abs(value - prev) <= step * (1.0 + _RATE_RTOL):
            return value
        return prev + math.copysign(step, value - prev)

    def _emit(self, lin: float, ang: float) -> None:
        # In place: the two lists are this layer's own, read only by latch() and _limit.
        out, accel, period_s = self._out, self._out_accel, self.period_s
        accel[0] = (lin - out[0]) / period_s
        accel[1] = (ang - out[1]) / period_s
        out[0], out[1] = lin, ang

    def _brake_step(self) -> Twist:
        if self._brakes is None:
            self._emit(0.0, 0.0)
            return ZERO_TWIST
        self._brake_elapsed_s += self.period_s
        (lin, _), (ang, _) = (b.sample(self._brake_elapsed_s) for b in self._brakes)
        if all(b.ended(self._brake_elapsed_s) for b in self._brakes):
            self._brakes = None
        self._emit(lin, ang)
        return Twist(lin, ang)


def _same(a: Twist, b: Twist) -> bool:
    return a.linear_mps == b.linear_mps and a.angular_radps == b.angular_radps
