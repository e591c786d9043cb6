"""A recorded closed-loop run: ControlStack + mocked base + scripted escortee."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from escort_robot.clock import FakeClock
from escort_robot.config import Config
from escort_robot.config_load import load_config
from escort_robot.hardware import MockBase, MockBaseConfig, RecordingPrompter
from escort_robot.motion import PurePursuit
from escort_robot.recording import Recorder
from escort_robot.records import TickRecord
from escort_robot.runtime.control_stack import ControlStack
from escort_robot.runtime.loop import ControlLoop
from escort_robot.types import Fault, OperatorCommand
from escort_robot.world.scripted import Phase, ScriptedSubject, ScriptNoise


@dataclass
class RecordedRun:
    path: Path
    cfg: Config
    ticks: list[TickRecord]  # as the stack produced them, in memory


def record_run(
    path: Path,
    phases: Sequence[Phase],
    duration_s: float,
    *,
    route: Sequence[tuple[float, float]] = ((0.0, 0.0), (400.0, 0.0)),
    base: dict[str, Any] | None = None,
    noise: ScriptNoise | None = None,
    reported_fault_at_s: float | None = None,
) -> RecordedRun:
    cfg = load_config()
    clock = FakeClock()
    mock = MockBase(MockBaseConfig(**(base or {})), clock)
    mock.connect()
    subject = ScriptedSubject(phases, cfg.robot.camera, noise=noise or ScriptNoise(), seed=3)
    stack = ControlStack(cfg, mock, clock, PurePursuit(list(route)), RecordingPrompter())
    recorder = Recorder(path, cfg.recording)
    recorder.record_config(cfg, clock.now_s())
    recorder.attach(stack)
    ticks: list[TickRecord] = []
    stack.listeners.append(ticks.append)
    frame_period_s = 1.0 / cfg.robot.camera.fps
    next_frame_s = [0.0]

    def before_tick(t_s: float) -> None:
        odom = mock.odometry()
        subject.step(t_s, odom)
        while t_s >= next_frame_s[0] - 1e-9:
            stack.submit(subject.observe(t_s, odom))
            next_frame_s[0] += frame_period_s
        if reported_fault_at_s is not None and abs(t_s - reported_fault_at_s) < 1e-9:
            stack.report_fault("camera", "frames stalled")
            recorder.record_reported_fault(Fault(t_s, "camera", "frames stalled"))

    loop = ControlLoop(stack, clock, cfg.control.rate_hz, before_tick=before_tick)
    recorder.record_event("start", "escort started", clock.now_s())
    stack.operator(OperatorCommand.START)
    stack.set_reference_captured(True)
    loop.run(duration_s=duration_s)
    recorder.close()
    return RecordedRun(path, cfg, ticks)


# follow, stop (halt and prompt), follow again, arrive at the end of a 4 m route.
HALT_AND_ARRIVE = (Phase("follow", 2.0), Phase("stop", 2.0), Phase("follow", math.inf))


@pytest.fixture(scope="session")
def record_run_fn() -> Callable[..., RecordedRun]:
    """:func:`record_run`, for tests that record a run of their own."""
    return record_run


@pytest.fixture(scope="session")
def halt_and_arrive(tmp_path_factory: pytest.TempPathFactory) -> RecordedRun:
    path = tmp_path_factory.mktemp("recording") / "halt_and_arrive.mcap"
    return record_run(path, HALT_AND_ARRIVE, 10.0, route=((0.0, 0.0), (4.0, 0.0)))
