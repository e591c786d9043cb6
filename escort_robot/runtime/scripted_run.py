"""The whole controller against the mocked base and a scripted escortee, on a fake clock.

Used by the closed-loop tests and the control benchmark: a minute of escort runs in
well under a second and gives the same answer twice.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from escort_robot.clock import Clock, FakeClock
from escort_robot.config import Config
from escort_robot.config_load import load_config
from escort_robot.hardware import MockBase, MockBaseConfig, RecordingPrompter
from escort_robot.records import TickRecord
from escort_robot.runtime.control_stack import ControlStack
from escort_robot.runtime.loop import ControlLoop
from escort_robot.runtime.stack_factory import build_control_stack
from escort_robot.types import Mode, Observation, OperatorCommand
from escort_robot.world.scripted import Phase, ScriptedSubject, ScriptNoise

LONG_ROUTE: tuple[tuple[float, float], ...] = ((0.0, 0.0), (400.0, 0.0))


@dataclass
class ScriptedRun:
    cfg: Config
    stack: ControlStack
    base: MockBase
    subject: ScriptedSubject
    prompter: RecordingPrompter
    loop: ControlLoop
    ticks: list[TickRecord] = field(default_factory=list)
    gaps_m: list[float] = field(default_factory=list)  # true gap at each tick
    # With measure=True: wall time of each hand-off (stack.submit), which fuses the frame
    # when the poses cover it (ControlStack's docstring).
    submit_s: list[float] = field(default_factory=list)

    # Columns a test or a plot wants.
    def array(self, name: str) -> np.ndarray:
        getters: dict[str, Callable[[TickRecord], float]] = {
            "t": lambda r: r.stamp_s,
            "linear": lambda r: r.command.twist.linear_mps,
            "angular": lambda r: r.command.twist.angular_radps,
            "measured": lambda r: r.odometry.linear_mps if r.odometry else math.nan,
        }
        return np.array([getters[name](r) for r in self.ticks])

    def modes(self) -> list[Mode]:
        return [r.decision.mode for r in self.ticks]

    def mode_sequence(self) -> list[Mode]:
        """Modes in the order visited, consecutive repeats collapsed."""
        out: list[Mode] = []
        for m in self.modes():
            if not out or out[-1] is not m:
                out.append(m)
        return out

    def first_time(self, pred: Callable[[TickRecord], bool], after_s: float = -math.inf) -> float:
        for r in self.ticks:
            if r.stamp_s >= after_s and pred(r):
                return r.stamp_s
        return math.inf


def run_scripted(
    phases: Sequence[Phase],
    duration_s: float,
    venue: str | None = None,
    overrides: dict[str, Any] | None = None,
    base_options: dict[str, Any] | None = None,
    noise: ScriptNoise | None = None,
    seed: int = 0,
    clock: Clock | None = None,
    operator_at: Sequence[tuple[float, OperatorCommand]] = (),
    route: Sequence[tuple[float, float]] = LONG_ROUTE,
    measure: bool = False,
    listeners: Sequence[Callable[[TickRecord], None]] = (),
    latency_s: float = 0.0,
    collect_in_slack: bool = False,
) -> ScriptedRun:
    """Escort the scripted subject for ``duration_s`` of clock time.

    ``latency_s``: each frame's observation reaches the stack this long after its capture
    (a real camera and network take 20-45 ms; 0 hands it in at the capture instant).
    ``collect_in_slack``: garbage collection between ticks, as the robot's loop does."""
    if not (math.isfinite(latency_s) and latency_s >= 0.0):
        raise ValueError(f"latency_s must be finite and >= 0, got {latency_s}")
    cfg = load_config(venue, overrides=overrides)
    clock = clock or FakeClock()
    base = MockBase(MockBaseConfig(**(base_options or {})), clock)
    base.connect()
    t0 = clock.now_s()
    subject = ScriptedSubject(
        phases,
        cfg.robot.camera,
        noise=noise or ScriptNoise(),
        seed=seed,
        start_s=t0,
        range_offset_m=cfg.tracking.range_offset_m,
    )
    prompter = RecordingPrompter()
    stack = build_control_stack(cfg, base, clock, route=route, prompter=prompter)
    loop = ControlLoop(
        stack, clock, cfg.control.rate_hz, measure=measure, collect_in_slack=collect_in_slack
    )
    run = ScriptedRun(cfg, stack, base, subject, prompter, loop)
    frame_period_s = 1.0 / cfg.robot.camera.fps
    next_frame_s = [t0]
    pending_ops = sorted(operator_at, key=lambda p: p[0])
    in_flight: deque[Observation] = deque()  # captured, not yet handed in (latency_s)

    def before_tick(t_s: float) -> None:
        # The camera at its own rate; each observation handed in latency_s after capture.
        odom = base.true_odometry()  # ground truth drives the world, not the noisy report
        subject.step(t_s, odom)
        while t_s >= next_frame_s[0] - 1e-9:
            in_flight.append(subject.observe(t_s, odom))
            next_frame_s[0] += frame_period_s
        while in_flight and in_flight[0].stamp_s + latency_s <= t_s + 1e-9:
            obs = in_flight.popleft()
            started = time.perf_counter()
            stack.submit(obs)
            if measure:
                run.submit_s.append(time.perf_counter() - started)
        while pending_ops and pending_ops[0][0] <= t_s - t0 + 1e-9:
            stack.operator(pending_ops.pop(0)[1])

    loop.before_tick = before_tick
    stack.operator(OperatorCommand.START)
    stack.set_reference_captured(True)

    def after_tick(record: TickRecord) -> None:
        # The world's ground truth: outside the tick, which a benchmark times.
        run.ticks.append(record)
        run.gaps_m.append(subject.gap_m(base.true_odometry()))

    loop.after_tick = after_tick
    stack.listeners.extend(listeners)
    loop.run(duration_s=duration_s)
    return run
