"""Control-tick cost and loop jitter on the real clock, against the mocked base."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from escort_robot.clock import MonotonicClock
from escort_robot.runtime.rt import set_realtime_priority
from escort_robot.runtime.scripted_run import run_scripted
from escort_robot.world.scripted import Phase

# Issue 31: a tick with headroom inside a 10 ms period shared with perception's threads.
GOAL_TICK_P99_US = 500.0
GOAL_JITTER_P99_MS = 2.0
# Capture to observation on the robot: the network's 20-30 ms a frame on 2 cores, and
# the hand-off (docs/benchmarks.md, bench runtime). The frames reach the stack this late.
PERCEPTION_LATENCY_S = 0.030


def bench_control(
    duration_s: float = 10.0, rate_hz: float = 100.0, priority: int = 0
) -> dict[str, Any]:
    """Run follow → lag → stop → follow in real time at ``rate_hz`` and time every tick.

    ``priority`` > 0 runs the loop under SCHED_FIFO, as the robot's runtime does.
    """
    scheduler = set_realtime_priority(priority)
    phases = [Phase("follow", 4.0), Phase("lag", 3.0), Phase("stop", 3.0)]
    phases.append(Phase("follow", math.inf))
    run = run_scripted(
        phases,
        duration_s=duration_s,
        overrides={"control": {"rate_hz": rate_hz}},
        clock=MonotonicClock(),
        measure=True,
        latency_s=PERCEPTION_LATENCY_S,
        collect_in_slack=True,  # as the robot's runtime loop does
    )
    summary = run.loop.stats.summary()
    handoff_us = np.array(run.submit_s) * 1e6
    counters = run.stack.counters
    return {
        "benchmark": "control",
        "rate_hz": rate_hz,
        "duration_s": duration_s,
        "scheduler": scheduler,
        "tick_cost": "wall time of ControlStack.tick (estimate, behaviours, ruckig, safety, "
        "mock driver), excluding the scripted world; frames are fused in the hand-off",
        **summary,
        "perception_latency_s": PERCEPTION_LATENCY_S,
        "handoff": "wall time of ControlStack.submit: fusing a frame into the tracker, on "
        "the perception thread on the robot",
        "handoffs": len(handoff_us),
        "handoff_p50_us": float(np.percentile(handoff_us, 50)) if len(handoff_us) else None,
        "handoff_p99_us": float(np.percentile(handoff_us, 99)) if len(handoff_us) else None,
        "observations_fused": counters.observations,
        "observations_fused_by_tick": counters.observations_fused_by_tick,
        "modes_visited": [m.value for m in run.mode_sequence()],
        "goals": {
            "tick_p99_us": GOAL_TICK_P99_US,
            "jitter_p99_ms": GOAL_JITTER_P99_MS,
            "tick_p99_met": summary["tick_p99_us"] <= GOAL_TICK_P99_US,
            "jitter_p99_met": summary["jitter_p99_ms"] < GOAL_JITTER_P99_MS,
        },
    }
