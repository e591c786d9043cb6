"""The whole stack against the mocked base, on a fake clock, asserting what a user notices."""

from __future__ import annotations

import math

import numpy as np
import pytest

from escort_robot.motion import SpeedProfiler
from escort_robot.runtime.scripted_run import ScriptedRun, run_scripted
from escort_robot.types import Action, Mode, OperatorCommand
from escort_robot.world.scripted import Phase, ScriptNoise

TOLERANCE = 1.01  # commanded acceleration / jerk may exceed a limit by at most 1 %


def _assert_within_limits(run: ScriptedRun) -> None:
    """Finite differences of the commanded twists at the control rate, per profile."""
    lim = run.cfg.effective_limits()
    dt = run.cfg.control_period_s
    for axis, getter in (("linear", "linear"), ("angular", "angular")):
        v = run.array(getter)
        a = np.diff(v) / dt
        j = np.diff(a) / dt
        emergency = np.array([r.command.emergency for r in run.ticks])
        # A resync from odometry (base deviated beyond the threshold) jumps the
        # commanded speed on purpose; those ticks are excluded and must be rare.
        resynced = np.array([r.motion.resynced for r in run.ticks])
        assert resynced.mean() < 0.01
        # Emergency limits apply to ticks commanded on the emergency profile.
        vel_lim = max(getattr(lim.normal, axis).velocity, getattr(lim.emergency, axis).velocity)
        acc_n, acc_e = (
            getattr(lim.normal, axis).acceleration,
            getattr(lim.emergency, axis).acceleration,
        )
        jerk_n, jerk_e = getattr(lim.normal, axis).jerk, getattr(lim.emergency, axis).jerk
        acc_lim = np.where(emergency[1:] | emergency[:-1], acc_e, acc_n)
        jerk_lim = np.where(emergency[2:] | emergency[1:-1] | emergency[:-2], jerk_e, jerk_n)
        assert np.all(np.abs(v) <= vel_lim * TOLERANCE), f"{axis} speed over the limit"
        ok_a = ~resynced[1:]
        ok_j = ~(resynced[2:] | resynced[1:-1])
        worst_a = np.max(np.abs(a[ok_a]) / acc_lim[ok_a])
        worst_j = np.max(np.abs(j[ok_j]) / jerk_lim[ok_j])
        assert worst_a <= TOLERANCE, f"{axis} acceleration at {worst_a:.3f} x limit"
        assert worst_j <= TOLERANCE, f"{axis} jerk at {worst_j:.3f} x limit"


def _assert_visits_in_order(run: ScriptedRun, expected: list[Mode]) -> None:
    seq = iter(run.mode_sequence())
    assert all(any(m is want for m in seq) for want in expected), run.mode_sequence()


def _halted_when_still(run: ScriptedRun) -> None:
    """No motion while halted: once the brake reaches zero, nothing moves until resume."""
    braked = False
    prev_mode = None
    for r in run.ticks:
        mode = r.decision.mode
        if mode is not prev_mode:
            braked = False
        if mode in (Mode.HALTED, Mode.TERMINATED, Mode.FAULT, Mode.IDLE):
            if abs(r.command.twist.linear_mps) < 1e-9:
                braked = True
            elif braked:
                pytest.fail(f"moved again at {r.stamp_s:.2f} s while {mode.value}")
        prev_mode = mode


def test_follow_lag_stop_resume() -> None:
    phases = [
        Phase("follow", 6.0),
        Phase("lag", 5.0, speed_factor=0.5),
        Phase("follow", 5.0),
        Phase("stop", 8.0),
        Phase("follow", math.inf),
    ]
    run = run_scripted(phases, duration_s=34.0)
    _assert_visits_in_order(
        run, [Mode.ESCORTING, Mode.SLOWING, Mode.ESCORTING, Mode.HALTED, Mode.ESCORTING]
    )
    _assert_within_limits(run)
    _halted_when_still(run)

    # Lag onset → speed reduced.
    lag_t = run.subject.phase_start_s("lag")
    slowed_t = run.first_time(lambda r: r.decision.mode is Mode.SLOWING, after_s=lag_t)
    assert slowed_t - lag_t < 4.0

    # Stop onset → robot below 0.05 m/s within hold + braking + one tick, counted from
    # the moment the smoothed estimate says "stopping" (the classifier's own delay is
    # bounded separately below).
    stop_t = run.subject.phase_start_s("stop")
    cfg = run.cfg
    detected_t = run.first_time(
        lambda r: (
            r.estimate is not None
            and r.estimate.action_probs[Action.STOPPING] >= cfg.escort.stop_detection.probability
        ),
        after_s=stop_t,
    )
    # The action filter's own delay (docs/tracking.md measures it on scripted streams).
    assert detected_t - stop_t <= 0.3, "stop detection delay"
    halted_t = run.first_time(lambda r: r.decision.mode is Mode.HALTED, after_s=stop_t)
    speed_at_halt = next(r.command.twist.linear_mps for r in run.ticks if r.stamp_s >= halted_t)
    brake_s = SpeedProfiler.braking_time_s(speed_at_halt, 0.0, cfg.effective_limits().normal.linear)
    still_t = run.first_time(lambda r: abs(r.command.twist.linear_mps) < 0.05, after_s=halted_t)
    budget = cfg.escort.stop_detection.hold_s + brake_s + cfg.control_period_s
    assert still_t - detected_t <= budget + 1e-6, (still_t - detected_t, budget)
    # ... and the base itself follows.
    base_still = run.first_time(
        lambda r: r.odometry is not None and abs(r.odometry.linear_mps) < 0.05, after_s=halted_t
    )
    assert base_still - still_t < 0.1

    # Prompted on halting, and resumed after the escortee walks again.
    assert run.prompter.records and run.prompter.records[0][1] == cfg.escort.prompt.text
    # Moving again within 2 s (slowing while the escortee closes the gap the stop opened,
    # then escorting once they have followed close for slowdown.exit_hold_s).
    resume_t = run.subject.phase_start_s("follow", 2)
    moving_t = run.first_time(
        lambda r: r.decision.mode in (Mode.SLOWING, Mode.ESCORTING), after_s=resume_t
    )
    assert moving_t - resume_t < 2.0
    back_t = run.first_time(lambda r: r.decision.mode is Mode.ESCORTING, after_s=resume_t)
    assert back_t - moving_t >= cfg.escort.slowdown.exit_hold_s - 1e-6


def test_lost_then_reacquired() -> None:
    phases = [Phase("follow", 5.0), Phase("hide", 3.0), Phase("follow", math.inf)]
    run = run_scripted(phases, duration_s=16.0)
    hide_t = run.subject.phase_start_s("hide")
    halted_t = run.first_time(lambda r: r.decision.mode is Mode.HALTED, after_s=hide_t)
    cfg = run.cfg
    assert halted_t - hide_t <= cfg.escort.unseen_grace_s + cfg.control.max_perception_age_s + 0.1
    assert run.prompter.records[0][1] == cfg.escort.prompt.lost_text
    back_t = run.first_time(lambda r: r.decision.mode is Mode.ESCORTING, after_s=hide_t + 3.0)
    assert back_t - (hide_t + 3.0) < 2.0
    _assert_within_limits(run)
    _halted_when_still(run)


def test_lost_for_good_prompts_then_terminates_at_the_configured_time() -> None:
    # Prompt schedule longer than the lost timeout: the lost timeout decides.
    overrides = {
        "escort": {"prompt": {"interval_s": 8.0, "max_prompts": 3}, "lost_timeout_s": 20.0}
    }
    phases = [Phase("follow", 5.0), Phase("hide", math.inf)]
    run = run_scripted(phases, duration_s=30.0, overrides=overrides)
    last_seen = max(
        r.stamp_s for r in run.ticks if r.accepted and r.stamp_s < run.subject.phase_start_s("hide")
    )
    term_t = run.first_time(lambda r: r.decision.mode is Mode.TERMINATED)
    # The observation accepted last was captured up to one frame before that tick.
    assert abs(term_t - (last_seen + 20.0)) <= 1.0 / 30 + run.cfg.control_period_s + 1e-6
    assert len(run.prompter.records) == 1 + 3  # lost prompts ... + the announcement
    assert run.prompter.records[-1][1] == run.cfg.escort.terminate.announce_text
    assert not run.base.enabled
    _assert_within_limits(run)
    _halted_when_still(run)


def test_stop_and_never_resume_terminates_after_the_last_prompt() -> None:
    phases = [Phase("follow", 5.0), Phase("stop", math.inf)]
    run = run_scripted(phases, duration_s=35.0)
    cfg = run.cfg
    halted_t = run.first_time(lambda r: r.decision.mode is Mode.HALTED)
    term_t = run.first_time(lambda r: r.decision.mode is Mode.TERMINATED)
    expected = halted_t + cfg.escort.prompt.max_prompts * cfg.escort.prompt.interval_s
    assert expected - 1e-6 <= term_t <= expected + cfg.control_period_s + 1e-6
    prompts = [t for t, text in run.prompter.records if text == cfg.escort.prompt.text]
    assert np.allclose(np.diff(prompts), cfg.escort.prompt.interval_s, atol=cfg.control_period_s)
    assert len(prompts) == cfg.escort.prompt.max_prompts
    _halted_when_still(run)


def test_impostor_jump_is_rejected() -> None:
    phases = [Phase("follow", 6.0), Phase("impostor", 0.3), Phase("follow", math.inf)]
    run = run_scripted(phases, duration_s=10.0)
    imp_t = run.subject.phase_start_s("impostor")
    during = [r for r in run.ticks if imp_t <= r.stamp_s < imp_t + 0.3 and r.observation]
    assert during and all(r.accepted is False for r in during if r.observation.subject)
    # The estimate stayed on the real escortee (≈ 1.5 m behind, not 3 m to the side).
    for r in run.ticks:
        if imp_t <= r.stamp_s < imp_t + 0.4 and r.estimate is not None:
            assert abs(r.estimate.y_m) < 0.5
    assert Mode.HALTED not in run.modes()
    assert Mode.ESCORTING in run.modes()


def test_base_going_silent_faults_and_stops_for_good() -> None:
    run = run_scripted(
        [Phase("follow", math.inf)], duration_s=12.0, base_options={"silent_after_s": 6.0}
    )
    cfg = run.cfg
    fault_t = run.first_time(lambda r: r.decision.mode is Mode.FAULT)
    assert 6.0 < fault_t <= 6.0 + cfg.control.driver_ack_timeout_s + 2 * cfg.control_period_s
    assert all(r.decision.mode is Mode.FAULT for r in run.ticks if r.stamp_s >= fault_t)
    # The base's own watchdog stopped it: it never heard another command.
    late = [r.odometry for r in run.ticks if r.stamp_s > 6.0 + cfg.robot.command_watchdog_s + 2.5]
    assert late and all(o is not None and abs(o.linear_mps) < 0.01 for o in late)


def test_no_restart_after_fault_without_reset_and_reset_does_not_move() -> None:
    run = run_scripted(
        [Phase("follow", math.inf)],
        duration_s=14.0,
        base_options={"refuse_after_s": 4.0, "refuse_until_s": 5.0},
        operator_at=[(10.0, OperatorCommand.RESET)],
    )
    fault_t = run.first_time(lambda r: r.decision.mode is Mode.FAULT)
    assert fault_t < 5.0
    between = [r for r in run.ticks if fault_t + 2.0 <= r.stamp_s < 10.0]
    assert all(r.decision.mode is Mode.FAULT and r.command.twist.linear_mps == 0 for r in between)
    after = [r for r in run.ticks if r.stamp_s > 10.0 + 0.1]
    assert after and all(r.decision.mode is Mode.IDLE for r in after)
    assert all(r.command.twist.linear_mps == 0.0 for r in after)


def test_same_seed_same_run() -> None:
    phases = [
        Phase("follow", 4.0),
        Phase("lag", 3.0),
        Phase("stop", 3.0),
        Phase("follow", math.inf),
    ]
    noise = ScriptNoise(box_px=2.0, miss_probability=0.1, probs_noise=0.1)
    a = run_scripted(phases, duration_s=14.0, noise=noise, seed=3)
    b = run_scripted(phases, duration_s=14.0, noise=noise, seed=3)
    assert np.array_equal(a.array("linear"), b.array("linear"))
    assert a.mode_sequence() == b.mode_sequence()


def test_noisy_perception_still_within_limits() -> None:
    phases = [
        Phase("follow", 5.0),
        Phase("lag", 4.0),
        Phase("stop", 4.0),
        Phase("follow", math.inf),
    ]
    noise = ScriptNoise(box_px=3.0, miss_probability=0.2, probs_noise=0.2)
    run = run_scripted(phases, duration_s=20.0, noise=noise, seed=11)
    _assert_within_limits(run)
    _halted_when_still(run)
    assert Mode.HALTED in run.modes() and run.modes()[-1] in (Mode.ESCORTING, Mode.SLOWING)
