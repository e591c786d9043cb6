"""SpeedProfiler: jerk-limited, clamped, fault-tolerant twist commands.

The bounds are checked the way a rider feels them: finite differences of the
commanded speeds at the control period, acceleration
a[k] = (v[k] - v[k-1]) / dt and jerk j[k] = (a[k] - a[k-1]) / dt.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import ruckig

from escort_robot.config import AxisLimits, Limits, ProfileLimits, VenueConfig
from escort_robot.config_load import load_config
from escort_robot.motion import profile as profile_mod
from escort_robot.motion.profile import JerkLimitedBrake, MotionSample, SpeedProfiler
from escort_robot.types import Odometry, Twist

DT_S = 0.02
TOL = 1.01  # the 1 % the closed-loop requirement allows
GENERIC = VenueConfig().limits
HOSPITAL = load_config("hospital").effective_limits()
AXES = ("linear", "angular")


def _speeds(samples: list[MotionSample]) -> np.ndarray:
    """[n + 1, 2]: rest before the first step, then one row per tick."""
    rows = [(0.0, 0.0)]
    rows += [(s.twist.linear_mps, s.twist.angular_radps) for s in samples]
    return np.array(rows)


def _worst_ratios(samples: list[MotionSample], limits: Limits) -> dict[str, float]:
    """Largest |fd accel| / limit, |fd jerk| / limit and |v| / limit over a run.

    The limits of tick k are the emergency ones when ``samples[k].emergency`` (that
    includes the hand-over back to normal); a jerk difference spans two ticks and
    is held to the larger of their two jerk limits.
    """
    v = _speeds(samples)  # [n + 1, 2]
    accel = np.diff(v, axis=0) / DT_S  # [n, 2]: tick k's interval
    jerk = np.diff(accel, axis=0) / DT_S  # [n - 1, 2]: ticks k-1, k
    emergency = np.array([s.emergency for s in samples])
    worst = {"accel": 0.0, "jerk": 0.0, "velocity": 0.0}
    for i, axis in enumerate(AXES):
        n: AxisLimits = getattr(limits.normal, axis)
        e: AxisLimits = getattr(limits.emergency, axis)
        a_lim = np.where(emergency, e.acceleration, n.acceleration)
        j_tick = np.where(emergency, e.jerk, n.jerk)
        j_lim = np.maximum(j_tick[1:], j_tick[:-1])
        v_lim = np.where(emergency, e.velocity, n.velocity)
        worst["accel"] = max(worst["accel"], float(np.max(np.abs(accel[:, i]) / a_lim)))
        worst["jerk"] = max(worst["jerk"], float(np.max(np.abs(jerk[:, i]) / j_lim)))
        worst["velocity"] = max(worst["velocity"], float(np.max(np.abs(v[1:, i]) / v_lim)))
    return worst


@pytest.mark.parametrize("limits", [GENERIC, HOSPITAL], ids=["generic", "hospital"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_seeded_random_targets_stay_within_limits(limits: Limits, seed: int) -> None:
    rng = np.random.default_rng(seed)
    prof = SpeedProfiler(limits, DT_S, resync_threshold_mps=0.15)
    emergency = False
    target = Twist(0.0, 0.0)
    samples: list[MotionSample] = []
    requested: list[bool] = []
    nan_ticks: list[int] = []
    for k in range(3000):
        if rng.random() < 0.02:  # a profile switch about every second, mid-motion
            emergency = not emergency
        r = rng.random()
        if r < 0.3:  # 30 % of ticks bring a new target, often beyond the limits
            target = Twist(float(rng.uniform(-2.0, 2.0)), float(rng.uniform(-2.0, 2.0)))
        elif r < 0.31:
            target = Twist(math.nan if rng.random() < 0.5 else math.inf, 0.3)
        if not target.is_finite():
            nan_ticks.append(k)
        samples.append(prof.step(target, emergency=emergency))
        requested.append(emergency)

    worst = _worst_ratios(samples, limits)
    assert worst["accel"] <= TOL, worst
    assert worst["jerk"] <= TOL, worst
    assert worst["velocity"] <= 1.0 + 1e-9, worst
    assert all(s.twist.is_finite() for s in samples)
    assert nan_ticks and all("non-finite target" in (samples[k].error or "") for k in nan_ticks)
    # The run did exercise the hand-over: emergency limits still governing a tick
    # after normal was requested.
    assert any(s.emergency and not req for s, req in zip(samples, requested, strict=True))


def test_new_target_every_tick_keeps_jerk_bound() -> None:
    prof = SpeedProfiler(GENERIC, DT_S, resync_threshold_mps=0.15)
    samples = [
        prof.step(Twist(1.2 * math.sin(0.9 * k * DT_S * 2 * math.pi), (-1.0) ** (k // 7)))
        for k in range(1000)
    ]
    worst = _worst_ratios(samples, GENERIC)
    assert worst["accel"] <= TOL and worst["jerk"] <= TOL and worst["velocity"] <= 1.0 + 1e-9


def test_switch_to_emergency_mid_acceleration_brakes_within_emergency_limits() -> None:
    prof = SpeedProfiler(GENERIC, DT_S, resync_threshold_mps=0.15)
    samples = [prof.step(Twist(1.0, 0.8)) for _ in range(40)]  # still accelerating
    assert samples[-1].linear_accel_mps2 > 0.3
    samples += [prof.step(Twist(0.0, 0.0), emergency=True) for _ in range(200)]
    worst = _worst_ratios(samples, GENERIC)
    assert worst["accel"] <= TOL and worst["jerk"] <= TOL
    assert samples[-1].twist == Twist(0.0, 0.0)


def test_back_to_normal_while_accel_exceeds_normal_hands_over_at_emergency_jerk() -> None:
    lin_n, lin_e = GENERIC.normal.linear, GENERIC.emergency.linear
    prof = SpeedProfiler(GENERIC, DT_S, resync_threshold_mps=0.15)
    # Brake hard on the emergency profile until |a| sits at the emergency limit.
    samples = [prof.step(Twist(1.0, 0.0)) for _ in range(60)]
    while True:
        samples.append(prof.step(Twist(0.0, 0.0), emergency=True))
        if samples[-1].linear_accel_mps2 <= -lin_e.acceleration + 1e-9:
            break
    assert len(samples) < 160
    # Back to normal at 0.5 m/s with |a| = 1.2 > 0.5: emergency jerk until inside.
    n_before = len(samples)
    samples += [prof.step(Twist(0.3, 0.0)) for _ in range(300)]
    handover = [s for s in samples[n_before:] if s.emergency]
    expected_ticks = math.ceil((lin_e.acceleration - lin_n.acceleration) / lin_e.jerk / DT_S)
    assert expected_ticks <= len(handover) <= expected_ticks + 2
    after = samples[n_before + len(handover) :]
    assert all(abs(s.linear_accel_mps2) <= lin_n.acceleration * (1 + 1e-9) for s in after)
    v = _speeds(samples)[:, 0]
    jerk = np.diff(v, 2) / DT_S**2
    assert np.max(np.abs(jerk)) <= lin_e.jerk * TOL
    # Once handed over, the normal jerk governs again.
    tail = jerk[n_before + len(handover) + 1 :]
    assert np.max(np.abs(tail)) <= lin_n.jerk * TOL
    assert samples[-1].twist.linear_mps == pytest.approx(0.3)


def test_targets_are_clamped_before_ruckig() -> None:
    prof = SpeedProfiler(GENERIC, DT_S, resync_threshold_mps=0.15)
    for _ in range(500):
        s = prof.step(Twist(5.0, -5.0))
    assert s.twist.linear_mps == pytest.approx(GENERIC.normal.linear.velocity)
    assert s.twist.angular_radps == pytest.approx(-GENERIC.normal.angular.velocity)


def test_nan_target_is_treated_as_zero_with_an_error() -> None:
    prof = SpeedProfiler(GENERIC, DT_S, resync_threshold_mps=0.15)
    for _ in range(200):
        prof.step(Twist(1.0, 0.0))
    s = prof.step(Twist(math.nan, 0.0))
    assert s.error is not None and "linear" in s.error
    assert s.twist.is_finite() and s.twist.linear_mps < 1.0
    for _ in range(400):
        s = prof.step(Twist(math.nan, 0.0))
    assert s.twist.linear_mps == pytest.approx(0.0, abs=1e-9)


class _FlakyRuckig:
    """The real ruckig until ``fail`` is set, then RuckigError on every update."""

    fail = False

    def __init__(self, dofs: int, delta_time: float) -> None:
        self._real = ruckig.Ruckig(dofs, delta_time)

    def update(self, inp: ruckig.InputParameter, out: ruckig.OutputParameter) -> ruckig.Result:
        if _FlakyRuckig.fail:
            raise ruckig.RuckigError("simulated calculation failure")
        return self._real.update(inp, out)


def test_ruckig_error_gives_an_emergency_brake(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(profile_mod, "Ruckig", _FlakyRuckig)
    monkeypatch.setattr(_FlakyRuckig, "fail", False)
    prof = SpeedProfiler(GENERIC, DT_S, resync_threshold_mps=0.15)
    samples = [prof.step(Twist(1.0, 0.5)) for _ in range(45)]  # mid-ramp, a > 0
    brake_s = prof.stopping_time_s(emergency=True)
    _FlakyRuckig.fail = True
    first = prof.step(Twist(1.0, 0.5))  # never raises
    assert first.emergency and first.error and "simulated calculation failure" in first.error
    assert prof.fault is not None
    # The targets (still 1.0 m/s) are ignored while it brakes, even once ruckig works.
    _FlakyRuckig.fail = False
    brake = [first] + [prof.step(Twist(1.0, 0.5)) for _ in range(150)]
    samples += brake
    stopped = next(k for k, s in enumerate(brake) if s.twist == Twist(0.0, 0.0))
    assert brake_s - DT_S <= (stopped + 1) * DT_S <= brake_s + DT_S
    assert all(s.emergency and s.error is None for s in brake[1 : stopped + 1])
    assert prof.fault is None
    worst = _worst_ratios(samples, GENERIC)
    assert worst["accel"] <= TOL and worst["jerk"] <= TOL
    # At rest, planning resumes (staying stopped is the safety layer's latch).
    assert brake[-1].twist.linear_mps > 0.0 and not brake[-1].emergency


def test_persistent_ruckig_failure_holds_zero(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(profile_mod, "Ruckig", _FlakyRuckig)
    monkeypatch.setattr(_FlakyRuckig, "fail", True)
    prof = SpeedProfiler(GENERIC, DT_S, resync_threshold_mps=0.15)
    samples = [prof.step(Twist(1.0, 0.5)) for _ in range(20)]
    assert all(s.twist == Twist(0.0, 0.0) and s.error for s in samples)


def _odom(v_mps: float, w_radps: float = 0.0) -> Odometry:
    return Odometry(0.0, 0.0, 0.0, 0.0, v_mps, w_radps)


def test_resync_only_beyond_the_threshold() -> None:
    a = SpeedProfiler(GENERIC, DT_S, resync_threshold_mps=0.15)
    b = SpeedProfiler(GENERIC, DT_S, resync_threshold_mps=0.15)
    for _ in range(300):
        a.step(Twist(1.0, 0.0))
        b.step(Twist(1.0, 0.0))
    # Odometry 0.1 m/s off: noise, ignored; the command is exactly the open-loop one.
    for _ in range(50):
        sa = a.step(Twist(1.0, 0.0), measured=_odom(0.9, 0.05))
        sb = b.step(Twist(1.0, 0.0))
        assert not sa.resynced and sa.twist == sb.twist
    # A blocked base (0.6 m/s off): the profile restarts from what the base does.
    s = a.step(Twist(1.0, 0.0), measured=_odom(0.4))
    assert s.resynced
    assert s.twist.linear_mps == pytest.approx(0.4, abs=GENERIC.normal.linear.acceleration * DT_S)
    # and carries on jerk-limited from there
    follow = [a.step(Twist(1.0, 0.0), measured=_odom(0.4 + 0.01 * k)) for k in range(1, 20)]
    assert not any(f.resynced for f in follow)
    v = np.array([s.twist.linear_mps] + [f.twist.linear_mps for f in follow])
    assert np.max(np.abs(np.diff(v, 2) / DT_S**2)) <= GENERIC.normal.linear.jerk * TOL


def test_angular_resync_threshold_scales_with_the_velocity_limit() -> None:
    prof = SpeedProfiler(GENERIC, DT_S, resync_threshold_mps=0.15)
    scale = GENERIC.normal.angular.velocity / GENERIC.normal.linear.velocity
    assert not prof.step(Twist(0.0, 0.0), measured=_odom(0.0, 0.14 * scale)).resynced
    assert prof.step(Twist(0.0, 0.0), measured=_odom(0.0, 0.16 * scale)).resynced


@pytest.mark.parametrize("emergency", [False, True])
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_braking_time_matches_the_simulated_brake(emergency: bool, seed: int) -> None:
    rng = np.random.default_rng(seed)
    prof = SpeedProfiler(GENERIC, DT_S, resync_threshold_mps=0.15)
    for _ in range(int(rng.integers(20, 200))):  # leave it somewhere mid-profile
        prof.step(Twist(float(rng.uniform(-1.2, 1.2)), float(rng.uniform(-1.0, 1.0))))
    predicted_s = prof.stopping_time_s(emergency)
    ticks = 0
    while prof.current != Twist(0.0, 0.0):
        prof.step(Twist(0.0, 0.0), emergency=emergency)
        ticks += 1
        assert ticks < 1000
    assert predicted_s - DT_S <= ticks * DT_S <= predicted_s + DT_S


def test_closed_form_brake_agrees_with_ruckig_duration() -> None:
    rng = np.random.default_rng(7)
    otg = ruckig.Ruckig(1)
    inp, out = ruckig.InputParameter(1), ruckig.Trajectory(1)
    inp.control_interface = ruckig.ControlInterface.Velocity
    for _ in range(300):
        lim = AxisLimits(
            velocity=2.0,
            acceleration=float(rng.uniform(0.2, 2.0)),
            jerk=float(rng.uniform(0.5, 10)),
        )
        v0 = float(rng.uniform(-2.0, 2.0))
        a0 = float(rng.uniform(-1.5, 1.5)) * lim.acceleration  # sometimes beyond the limit
        inp.current_position, inp.current_velocity, inp.current_acceleration = [0.0], [v0], [a0]
        inp.target_velocity, inp.target_acceleration = [0.0], [0.0]
        inp.max_velocity, inp.max_acceleration, inp.max_jerk = [2.0], [lim.acceleration], [lim.jerk]
        otg.calculate(inp, out)
        brake = JerkLimitedBrake(v0, a0, lim)
        assert brake.duration_s == pytest.approx(out.duration, abs=1e-9)
        assert SpeedProfiler.braking_time_s(v0, a0, lim) == pytest.approx(out.duration, abs=1e-9)
        for t in np.linspace(0.0, out.duration, 5):
            _, vel, acc = out.at_time(float(t))[:3]
            assert brake.sample(float(t)) == pytest.approx((vel[0], acc[0]), abs=1e-9)
        assert brake.sample(out.duration + 0.1) == (0.0, 0.0)
        # Ticks summed in floats land a few ulps short of the end: that is the end, and
        # the last command sent is exactly zero, not sum-of-phases dust.
        assert brake.sample(brake.duration_s * (1 - 4e-16)) == (0.0, 0.0)


def test_constructor_rejects_bad_settings() -> None:
    weak = Limits(
        normal=GENERIC.normal,
        emergency=ProfileLimits(
            linear=AxisLimits(velocity=1.2, acceleration=0.2, jerk=5.0),
            angular=GENERIC.emergency.angular,
        ),
    )
    with pytest.raises(ValueError, match=r"emergency\.linear\.acceleration"):
        SpeedProfiler(weak, DT_S, 0.15)
    with pytest.raises(ValueError, match="period_s"):
        SpeedProfiler(GENERIC, 0.0, 0.15)
    with pytest.raises(ValueError, match="resync_threshold_mps"):
        SpeedProfiler(GENERIC, DT_S, -1.0)
    with pytest.raises(ValueError, match="finite"):
        SpeedProfiler(GENERIC, DT_S, 0.15).reset(Twist(math.inf, 0.0))
