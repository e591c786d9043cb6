"""Jerk-limited speed profiles: ruckig's velocity interface, run open loop.

One :class:`SpeedProfiler` turns the behaviours' target twist into a commanded twist
whose acceleration and jerk stay inside the active profile's limits, sampled at the
control period. Two degrees of freedom, linear (m/s) and angular (rad/s), planned
independently (``Synchronization.No``: the angular axis is never slowed to finish
with the linear one).

Why the profile is run open loop: the commanded state (v, a) of one tick is the
exact state ruckig's trajectory reaches one period later (``pass_to_input``), so
velocity and acceleration are continuous and the finite-difference jerk of the
commanded speeds is a weighted mean of the true jerk, never above ``j_max``:

    j_fd[k] = (v[k] - 2 v[k-1] + v[k-2]) / dt**2 = ∫ j(t) · tri(t) dt,  ∫ tri = 1

Feeding noisy odometry back as the current velocity every tick would break that
continuity. Odometry only resynchronises the profile when it disagrees by more than
a threshold (a blocked or pushed base); that tick's commanded speed jumps to the
measured one, so the finite differences that straddle it (the accel at that tick,
the jerk at that tick and the next) are not bounded by the limits.
``MotionSample.resynced`` marks it. A faithful base never triggers it.

Profiles. ``emergency=True`` selects the emergency limits (always at least the
normal acceleration and jerk, so switching to them is always feasible). Switching
back while an axis is outside the normal envelope — |a| above the normal
acceleration, |v| above the normal velocity, or the speed at which the acceleration
can be ramped out with the normal jerk beyond it — starts a *hand-over* on that axis:
normal velocity and acceleration limits, emergency jerk, until the state is back
inside the envelope. Measured with the default limits (tests/motion/test_profile.py):
handing straight over to the normal jerk keeps |a| above the normal limit for
(a_e - a_n) / j_n = 0.7 s (35 ticks), and ramping a out that slowly overshoots the
target, up to 1.56x the velocity limit in the seeded random runs; with the emergency
jerk it takes 0.14 s (7 ticks) and stays within the limits. During a hand-over
``MotionSample.emergency`` stays True: the emergency limits still govern that tick,
so bounds checks should pick the limits by that flag, not by what was requested.

ruckig's velocity interface ignores velocity limits, so targets are clamped here.

Arrived. While both axes sit on their (clamped) targets at zero acceleration, cruising
or standing, ruckig is not asked: its plan from there is to stay, and the landing on the
target (``_ARRIVED_MPS``) would make whatever it returned exactly that state, so the
samples are the same (tests/motion/test_profile_arrived.py). Its update is the tick's
one call into a large C++ library, and after the loop's sleep it costs a real-time tick
~20 µs against ~2 µs warm.

Faults. A non-finite target counts as 0 (with ``MotionSample.error``). A RuckigError
(or any exception from the binding, or a non-finite result) is reported once in
``error`` and answered with :class:`JerkLimitedBrake` at the emergency limits from
the current state, ignoring targets until at rest; then planning resumes. Staying
stopped until an operator's reset is the safety layer's job (it latches on the
fault), so that there is one latch in the system and one reset to clear it.
"""

from __future__ import annotations

import math

from ruckig import (
    ControlInterface,
    InputParameter,
    OutputParameter,
    Result,
    Ruckig,
    RuckigError,
    Synchronization,
)

from escort_robot.config import AxisLimits, Limits, ProfileLimits
from escort_robot.types import ZERO_TWIST, MotionSample, Odometry, Twist

_LINEAR, _ANGULAR = 0, 1
_AXES = ("linear", "angular")
# Relative slack on envelope tests, so that a state ruckig left exactly on a limit
# counts as inside it.
_ENVELOPE_RTOL = 1e-9
# Closer than this to the target (speed, acceleration) counts as arrived; the jump is
# far below anything a finite difference at the control rate could see.
_ARRIVED_MPS = 1e-9
_BRAKE_END_SLACK_S = 1e-9  # a brake sampled this close to its end has ended
_ARRIVED_MPS2 = 1e-7
# What update() returns for a usable plan (looked up once: a pybind11 enum's attribute
# costs ~0.1 us, every tick).
_PLANNED = (Result.Working, Result.Finished)


class JerkLimitedBrake:
    """Closed-form time-optimal brake of one axis from (v0, a0) to rest.

    The profile is at most four constant-jerk phases (jerk ±j_max):
      0. only if |a0| > a_max: ramp |a| down to a_max (unavoidable first);
      1. ramp a towards the peak braking acceleration a_p (sign d, opposite to the
         speed reached if a were ramped out at once, v_stop = v0 + a0|a0| / (2 j));
      2. hold a_p (only when |a_p| reaches a_max);
      3. ramp a_p out to 0, arriving at v = 0.
    With Δv of a ramp from a_s to a_e at jerk J being (a_e² - a_s²) / (2 J), phase 1
    to 3 must give -v0:  d (2 a_p² - a0²) / (2 j) + a_p t2 = -v0, so with t2 = 0
    |a_p|² = j d (-v0) + a0² / 2, clamped to a_max, and t2 from the remainder.
    This is the same optimum ruckig computes; it needs no solver and cannot fail,
    so it is the fallback when ruckig does.
    """

    def __init__(self, v0: float, a0: float, limits: AxisLimits) -> None:
        if not (math.isfinite(v0) and math.isfinite(a0)):
            raise ValueError(f"brake start state must be finite (v0={v0}, a0={a0})")
        self._v0, self._a0 = float(v0), float(a0)
        self._phases = _brake_phases(self._v0, self._a0, limits.acceleration, limits.jerk)
        self.duration_s = sum(t for _, t in self._phases)

    def ended(self, t_s: float) -> bool:
        """Whether ``t_s`` after the start is the end: past it, or within float noise of it."""
        return t_s >= self.duration_s - _BRAKE_END_SLACK_S

    def sample(self, t_s: float) -> tuple[float, float]:
        """(velocity, acceleration) ``t_s`` after the brake started; (0, 0) after it.

        A tick landing within float noise of the end (ticks summed in floats) is the end:
        exactly zero, not 1e-16 of sum-of-phases dust sent to the driver as the last command.
        """
        if self.ended(t_s):
            return 0.0, 0.0
        v, a = self._v0, self._a0
        remaining = max(t_s, 0.0)
        for jerk, dur in self._phases:
            tau = min(remaining, dur)
            v += a * tau + 0.5 * jerk * tau * tau
            a += jerk * tau
            remaining -= tau
            if remaining <= 0.0:
                break
        return v, a


def _brake_phases(v0: float, a0: float, a_max: float, j: float) -> list[tuple[float, float]]:
    """(jerk, duration) phases that bring (v0, a0) to (0, 0) in minimum time."""
    phases: list[tuple[float, float]] = []
    if abs(a0) > a_max:
        s = math.copysign(1.0, a0)
        dur = (abs(a0) - a_max) / j
        v0 += a0 * dur - 0.5 * s * j * dur * dur
        a0 = s * a_max
        phases.append((-s * j, dur))
    v_stop = v0 + a0 * abs(a0) / (2.0 * j)
    if abs(v_stop) <= 1e-12:
        if a0 != 0.0:
            phases.append((-math.copysign(j, a0), abs(a0) / j))
        return phases
    d = -math.copysign(1.0, v_stop)
    peak = math.sqrt(max(j * d * (-v0) + 0.5 * a0 * a0, 0.0))
    hold = 0.0
    if peak > a_max:
        peak = a_max
        hold = max((d * (-v0) - (2.0 * peak * peak - a0 * a0) / (2.0 * j)) / peak, 0.0)
    phases.append((d * j, max(peak - d * a0, 0.0) / j))
    if hold > 0.0:
        phases.append((0.0, hold))
    phases.append((-d * j, peak / j))
    return phases


def _check_limits(limits: Limits) -> None:
    for axis in _AXES:
        normal: AxisLimits = getattr(limits.normal, axis)
        emerg: AxisLimits = getattr(limits.emergency, axis)
        for quantity in ("acceleration", "jerk"):
            n, e = getattr(normal, quantity), getattr(emerg, quantity)
            if not e >= n:
                raise ValueError(
                    f"limits.emergency.{axis}.{quantity} = {e} must be at least the normal "
                    f"{quantity} ({n}): the emergency profile must be able to take over"
                )


def _as_float(x: object) -> float:
    try:
        return float(x)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return math.nan


def _arrived(v: list[float], a: list[float], goal: list[float]) -> bool:
    """Both axes at their target speed with zero acceleration."""
    return v[0] == goal[0] and v[1] == goal[1] and a[0] == 0.0 and a[1] == 0.0


def _clamp(x: float, bound: float) -> float:
    return max(-bound, min(bound, x))


class SpeedProfiler:
    """Jerk-limited twist commands from target twists (see the module docstring).

    ``resync_threshold_mps``: odometry that disagrees with the commanded linear speed
    by more than this resets the profile's current speed. The angular axis uses
    ``resync_threshold_radps``; by default the same fraction of its normal velocity
    limit as the linear threshold is of the linear one.
    """

    def __init__(
        self,
        limits: Limits,
        period_s: float,
        resync_threshold_mps: float,
        *,
        resync_threshold_radps: float | None = None,
    ) -> None:
        if not (math.isfinite(period_s) and period_s > 0.0):
            raise ValueError(f"period_s must be a positive number of seconds, got {period_s}")
        if not (math.isfinite(resync_threshold_mps) and resync_threshold_mps > 0.0):
            raise ValueError(f"resync_threshold_mps must be positive, got {resync_threshold_mps}")
        _check_limits(limits)
        if resync_threshold_radps is None:
            scale = limits.normal.angular.velocity / limits.normal.linear.velocity
            resync_threshold_radps = resync_threshold_mps * scale
        if not (math.isfinite(resync_threshold_radps) and resync_threshold_radps > 0.0):
            raise ValueError(
                f"resync_threshold_radps must be positive, got {resync_threshold_radps}"
            )
        self.limits = limits
        self.period_s = float(period_s)
        self._resync = (float(resync_threshold_mps), float(resync_threshold_radps))

        self._otg = Ruckig(2, self.period_s)
        self._inp = InputParameter(2)
        self._out = OutputParameter(2)
        self._inp.control_interface = ControlInterface.Velocity
        self._inp.synchronization = Synchronization.No
        self._inp.target_acceleration = [0.0, 0.0]
        # Position is irrelevant to the velocity interface; update() never changes it.
        self._inp.current_position = [0.0, 0.0]
        # The per-axis limits a tick plans with: these two tuples unless a hand-over runs,
        # so the limits are handed to ruckig again only when they change.
        self._normal_axes = (limits.normal.linear, limits.normal.angular)
        self._normal_caps = (limits.normal.linear.velocity, limits.normal.angular.velocity)
        self._emergency_axes = (limits.emergency.linear, limits.emergency.angular)
        self._planned_axes: tuple[AxisLimits, AxisLimits] | None = None
        self.reset()

    # ------------------------------------------------------------------ state

    def reset(self, current: Twist = ZERO_TWIST) -> None:
        """Forget the plan and any fault; the robot moves at ``current``, a = 0."""
        if not current.is_finite():
            raise ValueError(f"reset() needs a finite twist, got {current}")
        self._v = [float(current.linear_mps), float(current.angular_radps)]
        self._a = [0.0, 0.0]
        self._emergency_axis = [False, False]
        self._fault: str | None = None
        self._fault_brakes: tuple[JerkLimitedBrake, JerkLimitedBrake] | None = None
        self._fault_elapsed_s = 0.0

    @property
    def current(self) -> Twist:
        """The last commanded twist."""
        return Twist(self._v[_LINEAR], self._v[_ANGULAR])

    @property
    def fault(self) -> str | None:
        """Why the profiler is braking on its own (a ruckig failure); None otherwise."""
        return self._fault

    @staticmethod
    def braking_time_s(v0: float, a0: float, axis_limits: AxisLimits) -> float:
        """Minimum time to bring one axis from (v0, a0) to rest under ``axis_limits``."""
        return JerkLimitedBrake(v0, a0, axis_limits).duration_s

    def stopping_time_s(self, emergency: bool) -> float:
        """Time to brake both axes from the current state to rest (the slower axis)."""
        prof = self.limits.emergency if emergency else self.limits.normal
        return max(
            self.braking_time_s(self._v[i], self._a[i], getattr(prof, axis))
            for i, axis in enumerate(_AXES)
        )

    # ------------------------------------------------------------------- tick

    def step(
        self, target: Twist, emergency: bool = False, measured: Odometry | None = None
    ) -> MotionSample:
        """Advance one control period towards ``target``; never raises on bad input."""
        if self._fault_brakes is not None:
            return self._fault_step()
        errors: list[str] = []

        flags = self._emergency_axis
        if emergency or flags[0] or flags[1]:
            axis_limits = self._axis_limits(bool(emergency))
        else:  # the usual tick: normal limits, no hand-over (_axis_limits' first case)
            axis_limits = self._normal_axes
        resynced = False
        if measured is not None:
            resynced = self._maybe_resync(measured, axis_limits, errors)

        lin, ang = target.linear_mps, target.angular_radps
        # A Twist's numbers are floats: _as_float only for anything else a caller passes.
        if type(lin) is not float:
            lin = _as_float(lin)
        if type(ang) is not float:
            ang = _as_float(ang)
        goal = [lin, ang]
        if not (math.isfinite(lin) and math.isfinite(ang)):
            for i, axis in enumerate(_AXES):
                if not math.isfinite(goal[i]):
                    errors.append(f"non-finite target {axis} speed ({goal[i]}): treated as 0")
                    goal[i] = 0.0
        if axis_limits is self._normal_axes:
            cap_lin, cap_ang = self._normal_caps  # their velocities, read once
        else:
            cap_lin, cap_ang = axis_limits[0].velocity, axis_limits[1].velocity
        goal[0] = max(-cap_lin, min(cap_lin, goal[0]))  # _clamp, written out: every tick
        goal[1] = max(-cap_ang, min(cap_ang, goal[1]))

        if _arrived(self._v, self._a, goal):
            # Cruising or standing at the target: ruckig's plan from here is to stay, and
            # the landing below would turn whatever it returned into exactly this state,
            # so it is not asked. Its update is C++ the cache has lost by the next tick:
            # ~2 us warm, ~20 us a real-time tick (docs/benchmarks.md, "The tick, lighter").
            new_v, new_a = [goal[0], goal[1]], [0.0, 0.0]
        else:
            planned = self._plan(goal, axis_limits)
            if isinstance(planned, str):
                return self._start_fault(planned, errors)
            new_v, new_a = planned
            for i in range(2):
                # Re-planning from ruckig's own sample leaves numerical dust (1e-20 ...
                # denormals) that would take many ticks to decay: land on the target.
                if abs(new_v[i] - goal[i]) <= _ARRIVED_MPS and abs(new_a[i]) <= _ARRIVED_MPS2:
                    new_v[i], new_a[i] = goal[i], 0.0
        self._v, self._a = new_v, new_a
        # By position, in the field order: every tick (keywords cost a real-time tick
        # several µs, docs/benchmarks.md "The tick, lighter still").
        return MotionSample(
            Twist(new_v[_LINEAR], new_v[_ANGULAR]),  # twist: self.current, inlined
            new_a[_LINEAR],  # linear_accel_mps2
            new_a[_ANGULAR],  # angular_accel_radps2
            flags[0] or flags[1],  # emergency
            resynced,
            "; ".join(errors) if errors else None,  # error
        )

    # --------------------------------------------------------------- helpers

    def _plan(
        self, goal: list[float], axis_limits: tuple[AxisLimits, AxisLimits]
    ) -> tuple[list[float], list[float]] | str:
        """ruckig's next (velocity, acceleration) towards ``goal``, or why it failed."""
        inp = self._inp
        inp.current_velocity = self._v  # copied into ruckig's own arrays
        inp.current_acceleration = self._a
        inp.target_velocity = goal
        if axis_limits is not self._planned_axes:
            inp.max_velocity = [lim.velocity for lim in axis_limits]
            inp.max_acceleration = [lim.acceleration for lim in axis_limits]
            inp.max_jerk = [lim.jerk for lim in axis_limits]
            self._planned_axes = axis_limits
        try:
            result = self._otg.update(inp, self._out)
            new_v = self._out.new_velocity  # a fresh list on each read (pybind11)
            new_a = self._out.new_acceleration
            if result not in _PLANNED:
                raise RuckigError(f"ruckig returned {result}")
            fin = math.isfinite  # written out: a generator costs ~4x, every tick
            if not (fin(new_v[0]) and fin(new_v[1]) and fin(new_a[0]) and fin(new_a[1])):
                raise RuckigError(f"ruckig returned a non-finite state v={new_v} a={new_a}")
        except Exception as exc:
            # RuckigError, or anything else from the binding: a failed plan cannot be
            # trusted, so brake on the closed form (which cannot fail).
            return f"ruckig failed ({type(exc).__name__}: {str(exc).strip()})"
        return new_v, new_a

    def _axis_limits(self, emergency: bool) -> tuple[AxisLimits, AxisLimits]:
        """Per-axis limits for this tick, starting or ending hand-overs (module doc)."""
        flags = self._emergency_axis
        if emergency:
            flags[0] = flags[1] = True
            return self._emergency_axes
        if not (flags[0] or flags[1]):  # normal, no hand-over running
            return self._normal_axes
        normal: ProfileLimits = self.limits.normal
        emerg: ProfileLimits = self.limits.emergency
        out: list[AxisLimits] = []
        for i, axis in enumerate(_AXES):
            n: AxisLimits = getattr(normal, axis)
            e: AxisLimits = getattr(emerg, axis)
            if emergency:
                self._emergency_axis[i] = True
                out.append(e)
            elif self._emergency_axis[i] and not self._inside_normal(i, n):
                out.append(
                    AxisLimits(velocity=n.velocity, acceleration=n.acceleration, jerk=e.jerk)
                )
            else:
                self._emergency_axis[i] = False
                out.append(n)
        return out[0], out[1]

    def _inside_normal(self, i: int, n: AxisLimits) -> bool:
        """Whether axis i's state is one the normal limits can take over without
        exceeding them: |a| <= a_n, |v| <= v_n, and ramping a out at the normal jerk
        (v_stop = v + a|a| / (2 j_n)) stays within v_n."""
        v, a = self._v[i], self._a[i]
        v_stop = v + a * abs(a) / (2.0 * n.jerk)
        slack = 1.0 + _ENVELOPE_RTOL
        return (
            abs(a) <= n.acceleration * slack
            and abs(v) <= n.velocity * slack
            and abs(v_stop) <= n.velocity * slack
        )

    def _maybe_resync(
        self, measured: Odometry, axis_limits: tuple[AxisLimits, AxisLimits], errors: list[str]
    ) -> bool:
        meas = (measured.linear_mps, measured.angular_radps)
        planned, thresholds = self._v, self._resync
        fin = math.isfinite
        if (
            fin(meas[0])
            and fin(meas[1])
            and abs(meas[0] - planned[0]) <= thresholds[0]
            and abs(meas[1] - planned[1]) <= thresholds[1]
        ):
            return False  # the usual tick: the base follows the plan (no loop, no lists)
        resynced = False
        for i, axis in enumerate(_AXES):
            if not math.isfinite(meas[i]):
                errors.append(f"non-finite odometry {axis} speed ({meas[i]}): ignored")
                continue
            if abs(meas[i] - self._v[i]) > self._resync[i]:
                # Keep the commanded acceleration (the base was following it, only its
                # speed drifted), clamped so that ruckig starts from a lawful state:
                # |a| within the limit, and ramping a out must not overshoot |v| max.
                lim = axis_limits[i]
                v = _clamp(float(meas[i]), lim.velocity)
                a = _clamp(self._a[i], lim.acceleration)
                if a != 0.0:
                    a_room = math.sqrt(2.0 * lim.jerk * (lim.velocity - v * math.copysign(1.0, a)))
                    a = math.copysign(min(abs(a), a_room), a)
                self._v[i], self._a[i] = v, a
                resynced = True
        return resynced

    def _start_fault(self, reason: str, errors: list[str]) -> MotionSample:
        message = reason + "; braking to rest at the emergency limits"
        self._fault = message
        emerg = self.limits.emergency
        self._fault_brakes = (
            JerkLimitedBrake(self._v[_LINEAR], self._a[_LINEAR], emerg.linear),
            JerkLimitedBrake(self._v[_ANGULAR], self._a[_ANGULAR], emerg.angular),
        )
        self._fault_elapsed_s = 0.0
        self._emergency_axis = [True, True]
        sample = self._fault_step()
        # Reported once, on the tick it happened: it is an event for the behaviours
        # (which fault) and the safety layer (which latches), not a state to repeat.
        return MotionSample(
            sample.twist,
            sample.linear_accel_mps2,
            sample.angular_accel_radps2,
            emergency=True,
            resynced=False,
            error="; ".join([*errors, message]),
        )

    def _fault_step(self) -> MotionSample:
        """One tick of the closed-form brake; targets are ignored until it ends."""
        assert self._fault_brakes is not None
        self._fault_elapsed_s += self.period_s
        state = [b.sample(self._fault_elapsed_s) for b in self._fault_brakes]
        self._v = [state[0][0], state[1][0]]
        self._a = [state[0][1], state[1][1]]
        if all(self._fault_elapsed_s >= b.duration_s for b in self._fault_brakes):
            self._fault_brakes, self._fault = None, None
        return MotionSample(
            twist=self.current,
            linear_accel_mps2=self._a[_LINEAR],
            angular_accel_radps2=self._a[_ANGULAR],
            emergency=True,
        )
