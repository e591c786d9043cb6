"""Each field of a tick's records holds what its name says.

The tick builds its records by position (keywords cost a real-time tick several µs:
docs/benchmarks.md, "The tick, lighter still"), so a field added or moved in
escort_robot/types.py would shift the values silently: these checks tie every field
to where its value comes from, over an escort that follows, lags, stops and follows.
"""

from __future__ import annotations

import math

import pytest

from escort_robot.behaviours import EscortStateMachine
from escort_robot.runtime.scripted_run import ScriptedRun, run_scripted
from escort_robot.types import Action, BehaviourInput, Decision, Mode
from escort_robot.world.scripted import Phase

PHASES = (Phase("follow", 4.0), Phase("lag", 3.0), Phase("stop", 3.0), Phase("follow", math.inf))


@pytest.fixture(scope="module")
def escort() -> tuple[ScriptedRun, list[BehaviourInput]]:
    inputs: list[BehaviourInput] = []
    step = EscortStateMachine.step

    def recording_step(self: EscortStateMachine, inp: BehaviourInput) -> Decision:
        inputs.append(inp)
        return step(self, inp)

    mp = pytest.MonkeyPatch()
    mp.setattr(EscortStateMachine, "step", recording_step)
    try:
        run = run_scripted(PHASES, duration_s=16.0, latency_s=0.03)
    finally:
        mp.undo()
    return run, inputs


def test_the_escort_visits_every_moving_and_halted_mode(
    escort: tuple[ScriptedRun, list[BehaviourInput]],
) -> None:
    run, inputs = escort
    assert len(inputs) == len(run.ticks)
    assert {Mode.ESCORTING, Mode.SLOWING, Mode.HALTED} <= set(run.modes())


def test_the_behaviours_see_this_tick_and_the_speed_commanded_last_tick(
    escort: tuple[ScriptedRun, list[BehaviourInput]],
) -> None:
    run, inputs = escort
    previous_mps = 0.0
    for record, inp in zip(run.ticks, inputs, strict=True):
        assert inp.stamp_s == record.stamp_s
        assert inp.estimate is record.estimate
        assert inp.reference_captured is True
        assert inp.fault is None
        assert inp.operator is record.operator
        assert inp.linear_mps == previous_mps
        assert isinstance(inp.at_goal, bool)
        previous_mps = record.command.twist.linear_mps


def test_estimates_decisions_motion_and_commands_hold_their_own_numbers(
    escort: tuple[ScriptedRun, list[BehaviourInput]],
) -> None:
    run, _ = escort
    cfg = run.cfg
    accelerating = tracked = slowing = 0
    for r in run.ticks:
        est, dec, motion, cmd = r.estimate, r.decision, r.motion, r.command
        assert est is not None
        assert est.stamp_s == dec.stamp_s == cmd.stamp_s == r.stamp_s
        if est.gap_m > 0.0:  # a track (before the first frame: all zeros)
            tracked += 1
            assert est.gap_m == pytest.approx(math.hypot(est.x_m, est.y_m), abs=1e-9)
            assert est.bearing_rad == pytest.approx(math.atan2(est.y_m, -est.x_m), abs=1e-9)
            assert est.x_m < 0.0  # behind the robot
        assert isinstance(est.action, Action)
        assert sum(est.action_probs) == pytest.approx(1.0)
        assert 0.0 <= est.confidence <= 1.0
        assert 0.0 <= est.gap_sigma_m <= cfg.tracking.max_position_sigma_m
        assert type(est.rejected_measurements) is int
        assert est.measurement_age_s <= cfg.control.max_perception_age_s or not est.seen

        assert r.target is not None
        assert r.target.linear_mps == dec.target_linear_mps
        if dec.reason.startswith("creeping at"):  # a stop seen, not yet held
            assert dec.mode in (Mode.ESCORTING, Mode.SLOWING)
            assert dec.target_linear_mps == cfg.escort.min_creep_speed_mps
        elif dec.mode is Mode.ESCORTING:
            assert dec.reason.startswith("cruising")
            assert dec.target_linear_mps == cfg.escort.cruise_speed_mps
        elif dec.mode is Mode.SLOWING:
            assert dec.reason.startswith(("lagging: gap", "leading off"))
            assert 0.0 < dec.target_linear_mps <= cfg.escort.cruise_speed_mps
        if dec.mode is Mode.SLOWING:
            slowing += 1
        assert dec.emergency is False and dec.disable_driver is False
        assert dec.prompt is None or dec.mode is Mode.HALTED
        assert dec.transition is None or dec.transition.to_mode is dec.mode

        assert motion.emergency is False and motion.resynced is False
        assert motion.error is None
        assert cmd.twist == motion.twist  # nothing clamped on this escort
        assert cmd.mode is dec.mode
        assert cmd.emergency is False
        assert cmd.linear_accel_mps2 == motion.linear_accel_mps2
        assert cmd.angular_accel_radps2 == motion.angular_accel_radps2
        assert r.faults == () and r.reference_captured is True
        accelerating += motion.linear_accel_mps2 != 0.0
    # The speed changes (lag, stop, resume): the accelerations are not all zero, so
    # the linear and angular ones cannot pass for each other.
    assert accelerating > 50
    assert tracked > len(run.ticks) - 10
    assert slowing > 50
