"""Where a frame is fused: in the hand-off when the poses cover it, else by the next tick.

A frame fused in ``ControlStack.submit`` (on the perception thread, on the robot) leaves
the control tick only the estimate to read; whichever path fuses it, the robot must
behave exactly the same, and each tick must record the one observation it saw.
"""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from escort_robot.clock import FakeClock
from escort_robot.config_load import load_config
from escort_robot.hardware import MockBase, MockBaseConfig, RecordingPrompter
from escort_robot.runtime import control_stack as cs
from escort_robot.runtime.control_stack import ControlStack
from escort_robot.runtime.pose_history import PoseHistory
from escort_robot.runtime.scripted_run import run_scripted
from escort_robot.runtime.stack_factory import build_control_stack
from escort_robot.types import Mode, Observation, OperatorCommand
from escort_robot.world.scripted import Phase, ScriptedSubject

FOLLOW_LAG_STOP = (
    Phase("follow", 3.0),
    Phase("lag", 2.0),
    Phase("stop", 2.5),
    Phase("follow", math.inf),
)


def _stack(start_s: float = 0.0) -> tuple[ControlStack, FakeClock, ScriptedSubject, MockBase]:
    cfg = load_config()
    clock = FakeClock(start_s)
    base = MockBase(MockBaseConfig(), clock)
    base.connect()
    stack = build_control_stack(
        cfg, base, clock, route=((0.0, 0.0), (400.0, 0.0)), prompter=RecordingPrompter()
    )
    subject = ScriptedSubject([Phase("follow", math.inf)], cfg.robot.camera, start_s=start_s)
    stack.operator(OperatorCommand.START)
    stack.set_reference_captured(True)
    return stack, clock, subject, base


def _tick_a_while(stack: ControlStack, clock: FakeClock, ticks: int) -> None:
    for _ in range(ticks):
        stack.tick()
        clock.advance(stack.cfg.control_period_s)


def test_a_frame_the_poses_cover_is_fused_in_the_hand_off() -> None:
    stack, clock, subject, base = _stack()
    _tick_a_while(stack, clock, 5)
    captured = clock.now_s() - 0.05  # a real camera's frame: 50 ms old when handed in
    obs = subject.observe(captured, base.true_odometry())

    assert not stack.tracker.position_filter.initialised
    stack.submit(obs)
    assert stack.tracker.position_filter.initialised  # fused before any tick ran

    record = stack.tick()
    assert record.observation is obs and record.accepted is True
    assert record.estimate is not None and record.estimate.seen
    assert stack.counters.observations == 1
    assert stack.counters.observations_fused_by_tick == 0


def test_a_frame_newer_than_the_odometry_waits_for_the_tick() -> None:
    stack, clock, subject, base = _stack()
    _tick_a_while(stack, clock, 5)
    obs = subject.observe(clock.now_s(), base.true_odometry())  # captured this instant

    stack.submit(obs)
    assert not stack.tracker.position_filter.initialised  # no pose for it yet

    record = stack.tick()
    assert record.observation is obs and record.accepted is True
    assert stack.counters.observations_fused_by_tick == 1


def test_each_tick_records_one_frame_even_when_two_arrive_between_ticks() -> None:
    stack, clock, subject, base = _stack()
    _tick_a_while(stack, clock, 10)
    now = clock.now_s()
    first = subject.observe(now - 0.08, base.true_odometry())
    second = subject.observe(now - 0.05, base.true_odometry())
    stack.submit(first)
    stack.submit(second)  # the first is not ticked yet: this one waits for a tick

    assert stack.tick().observation is first
    clock.advance(stack.cfg.control_period_s)
    assert stack.tick().observation is second
    clock.advance(stack.cfg.control_period_s)
    assert stack.tick().observation is None
    assert stack.counters.observations == 2


def test_start_forgets_a_frame_fused_before_it() -> None:
    stack, clock, subject, base = _stack()
    _tick_a_while(stack, clock, 10)
    stack.submit(subject.observe(clock.now_s() - 0.05, base.true_odometry()))
    stack.tick()
    clock.advance(stack.cfg.control_period_s)
    stack.submit(subject.observe(clock.now_s() - 0.05, base.true_odometry()))
    stack.operator(OperatorCommand.START)  # a new escort, after the frame was fused
    record = stack.tick()
    assert record.operator is OperatorCommand.START
    assert not stack.tracker.position_filter.initialised
    clock.advance(stack.cfg.control_period_s)
    after = stack.tick()  # no frame since: the new escort has not seen anyone yet
    assert after.estimate is not None and not after.estimate.seen


@pytest.mark.parametrize("latency_s", [0.0, 0.033])
def test_the_robot_behaves_the_same_whichever_path_fuses_the_frames(
    latency_s: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    fused_in_hand_off = run_scripted(FOLLOW_LAG_STOP, duration_s=12.0, latency_s=latency_s)

    def nothing_covered(self: PoseHistory, stamp_s: float, margin_s: float = 0.1) -> bool:
        return False

    monkeypatch.setattr(cs.PoseHistory, "covers", nothing_covered)
    fused_by_tick = run_scripted(FOLLOW_LAG_STOP, duration_s=12.0, latency_s=latency_s)

    by_tick = fused_by_tick.stack.counters
    assert by_tick.observations_fused_by_tick == by_tick.observations > 300
    if latency_s > 0.0:  # frames handed in 33 ms late: the hand-off fuses all but the first
        assert fused_in_hand_off.stack.counters.observations_fused_by_tick <= 2
    assert len(fused_in_hand_off.ticks) == len(fused_by_tick.ticks)
    for a, b in zip(fused_in_hand_off.ticks, fused_by_tick.ticks, strict=True):
        assert a.observation == b.observation and a.accepted == b.accepted
        assert a.estimate == b.estimate
        assert a.command == b.command
    modes = fused_in_hand_off.mode_sequence()
    assert Mode.HALTED in modes and modes[-1] in (Mode.ESCORTING, Mode.SLOWING)


def test_an_observation_from_before_any_odometry_is_fused_by_the_first_tick() -> None:
    stack, _, subject, base = _stack(start_s=10.0)
    obs: Observation = replace(subject.observe(9.95, base.true_odometry()), frame_index=1)
    stack.submit(obs)  # no pose history at all yet
    record = stack.tick()
    assert record.observation is obs and record.accepted is True
    assert stack.counters.observations_fused_by_tick == 1
