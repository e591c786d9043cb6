"""The fixed-rate control loop on an injected clock.

With a :class:`~escort_robot.clock.FakeClock` a minute of escort runs in
milliseconds and gives the same answer twice; with the monotonic clock it is the
robot's real-time loop. Deadlines are absolute (``start + k * period``), so the
loop does not drift; a tick that overruns a whole period skips ahead and is counted.

Garbage collection in the slack. Python's cyclic collector runs whenever enough
objects have been allocated, which is as likely to be inside a tick as anywhere; a
young-generation pass costs a tick 0.1-0.3 ms on this project's 2-core machines. With
``collect_in_slack`` the loop turns automatic collection off for its run and collects
after each tick, in the time left before the next deadline, the generations the
collector's own thresholds say are due; the objects alive at the start are frozen
(``gc.freeze``) for the run, so a full pass does not walk the loaded model again.
Both are undone when the loop ends, however it ends.
"""

from __future__ import annotations

import gc
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from escort_robot.clock import Clock
from escort_robot.records import TickRecord
from escort_robot.runtime.control_stack import ControlStack


@dataclass
class LoopStats:
    """Per-tick compute cost (process CPU clock) and start-time jitter."""

    tick_compute_s: list[float] = field(default_factory=list)
    start_jitter_s: list[float] = field(default_factory=list)  # actual start - deadline
    overruns: int = 0

    def summary(self) -> dict[str, float]:
        def pct(values: list[float], q: float) -> float:
            return float(np.percentile(values, q)) if values else float("nan")

        return {
            "ticks": float(len(self.tick_compute_s)),
            "tick_p50_us": pct(self.tick_compute_s, 50) * 1e6,
            "tick_p99_us": pct(self.tick_compute_s, 99) * 1e6,
            "tick_max_us": max(self.tick_compute_s, default=float("nan")) * 1e6,
            "jitter_p50_ms": pct(self.start_jitter_s, 50) * 1e3,
            "jitter_p99_ms": pct(self.start_jitter_s, 99) * 1e3,
            "jitter_max_ms": max(self.start_jitter_s, default=float("nan")) * 1e3,
            "overruns": float(self.overruns),
        }


class ControlLoop:
    """Calls ``stack.tick()`` every ``1 / rate_hz`` seconds of ``clock`` time.

    ``before_tick(t_s)`` runs before each tick with the tick's deadline: simulators
    use it to advance the world and hand in the camera frames due by then.
    ``after_tick(record)`` runs after it, outside the measured tick cost: the world's
    own bookkeeping (a simulator's ground truth), not the controller's.
    ``collect_in_slack``: garbage collection between ticks (module docstring).
    """

    def __init__(
        self,
        stack: ControlStack,
        clock: Clock,
        rate_hz: float,
        before_tick: Callable[[float], None] | None = None,
        measure: bool = False,
        after_tick: Callable[[TickRecord], None] | None = None,
        collect_in_slack: bool = False,
    ) -> None:
        self.stack = stack
        self.clock = clock
        self.period_s = 1.0 / rate_hz
        self.before_tick = before_tick
        self.after_tick = after_tick
        self.measure = measure
        self.collect_in_slack = collect_in_slack
        self.stats = LoopStats()
        self.stop_event = threading.Event()
        self._tick_index = 0
        self._start_s: float | None = None

    def next_deadline_s(self) -> float:
        if self._start_s is None:
            self._start_s = self.clock.now_s()
        return self._start_s + self._tick_index * self.period_s

    def step(self) -> TickRecord:
        """Wait for the next deadline and run one tick."""
        deadline = self.next_deadline_s()
        self.clock.sleep_until(deadline)
        started = self.clock.now_s()
        if self.before_tick is not None:
            self.before_tick(deadline)
        cpu0 = time.perf_counter() if self.measure else 0.0
        record = self.stack.tick()
        if self.measure:
            self.stats.tick_compute_s.append(time.perf_counter() - cpu0)
            self.stats.start_jitter_s.append(started - deadline)
        if self.after_tick is not None:
            self.after_tick(record)
        if self.collect_in_slack:
            _collect_due()
        self._tick_index += 1
        # Overran a whole period: skip the missed deadlines rather than burst.
        now = self.clock.now_s()
        if now > self.next_deadline_s() + self.period_s:
            missed = int((now - self.next_deadline_s()) / self.period_s)
            self._tick_index += missed
            self.stats.overruns += missed
        return record

    def run(
        self,
        duration_s: float | None = None,
        max_ticks: int | None = None,
        until: Callable[[TickRecord], bool] | None = None,
    ) -> TickRecord | None:
        """Tick until ``duration_s`` of clock time, ``max_ticks``, ``until(record)`` or stop()."""
        automatic = gc.isenabled()
        if self.collect_in_slack:
            # Not a full collection first: with the model loaded one takes 50-300 ms, the
            # camera's thread waiting behind it. What is garbage now is kept until the end.
            gc.freeze()
            gc.disable()
        end = None if duration_s is None else self.next_deadline_s() + duration_s
        record: TickRecord | None = None
        ticks = 0
        try:
            while not self.stop_event.is_set():
                if max_ticks is not None and ticks >= max_ticks:
                    break
                if end is not None and self.next_deadline_s() > end + 1e-9:
                    break
                record = self.step()
                ticks += 1
                if until is not None and until(record):
                    break
        finally:
            if self.collect_in_slack:
                gc.unfreeze()  # back to the oldest generation, collectable as before
                if automatic:
                    gc.enable()
        return record

    def stop(self) -> None:
        self.stop_event.set()


def _collect_due() -> None:
    """The collection the collector would have run by now: the oldest generation whose
    count has reached its threshold (a pass over generation g counts once towards g + 1)."""
    counts, thresholds = gc.get_count(), gc.get_threshold()
    due = -1
    for generation in range(3):
        if thresholds[generation] > 0 and counts[generation] >= thresholds[generation]:
            due = generation
        else:
            break
    if due >= 0:
        gc.collect(due)
