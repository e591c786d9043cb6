"""ControlLoop(collect_in_slack=True): garbage is collected between ticks, never inside."""

from __future__ import annotations

import gc
import math
import weakref

import pytest

from escort_robot.clock import FakeClock
from escort_robot.config_load import load_config
from escort_robot.hardware import MockBase, MockBaseConfig, RecordingPrompter
from escort_robot.records import TickRecord
from escort_robot.runtime.loop import ControlLoop
from escort_robot.runtime.stack_factory import build_control_stack


class _Cycle:
    def __init__(self) -> None:
        self.me = self  # only the cyclic collector frees this


def _loop(**options: object) -> ControlLoop:
    cfg = load_config()
    clock = FakeClock()
    base = MockBase(MockBaseConfig(), clock)
    base.connect()
    stack = build_control_stack(
        cfg, base, clock, route=((0.0, 0.0), (40.0, 0.0)), prompter=RecordingPrompter()
    )
    return ControlLoop(stack, clock, cfg.control.rate_hz, **options)  # type: ignore[arg-type]


def test_no_collection_runs_inside_a_tick_and_garbage_is_still_freed() -> None:
    assert gc.isenabled()
    loop = _loop(collect_in_slack=True)
    in_tick: list[bool] = []
    collections_in_tick = [0]
    ticking = [False]

    def during(record: TickRecord) -> None:
        in_tick.append(gc.isenabled())

    def on_gc(phase: str, info: dict[str, int]) -> None:
        if phase == "start" and ticking[0]:
            collections_in_tick[0] += 1

    original_tick = loop.stack.tick

    def tick() -> TickRecord:
        ticking[0] = True
        try:
            for _ in range(200):  # cyclic garbage: enough to pass gen 0's threshold
                _Cycle()
            return original_tick()
        finally:
            ticking[0] = False

    loop.stack.tick = tick  # type: ignore[method-assign]
    loop.stack.listeners.append(during)
    probe = _Cycle()
    freed = weakref.ref(probe)
    del probe
    gc.callbacks.append(on_gc)
    try:
        loop.run(max_ticks=60)
    finally:
        gc.callbacks.remove(on_gc)
    assert in_tick and not any(in_tick)  # automatic collection off while ticking
    assert collections_in_tick[0] == 0
    assert gc.isenabled()  # and back on after the loop
    # The garbage made before the run is kept until the end (frozen), then collectable.
    gc.collect()
    assert freed() is None
    assert gc.get_freeze_count() == 0


def test_collection_comes_back_on_when_a_tick_raises() -> None:
    loop = _loop(collect_in_slack=True)

    def broken() -> TickRecord:
        raise RuntimeError("a bug in a tick")

    loop.stack.tick = broken  # type: ignore[method-assign]
    with pytest.raises(RuntimeError, match="a bug in a tick"):
        loop.run(max_ticks=3)
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_a_loop_without_it_leaves_the_collector_alone() -> None:
    loop = _loop()
    seen: list[bool] = []
    loop.stack.listeners.append(lambda r: seen.append(gc.isenabled()))
    loop.run(max_ticks=5)
    assert seen == [True] * 5


def test_after_tick_sees_every_record_outside_the_measured_cost() -> None:
    loop = _loop(measure=True)
    after: list[float] = []
    loop.after_tick = lambda record: after.append(record.stamp_s)
    loop.run(max_ticks=7)
    assert len(after) == 7 == len(loop.stats.tick_compute_s)
    assert after == sorted(after) and math.isclose(after[1] - after[0], loop.period_s)
