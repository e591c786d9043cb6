"""SpeedProfiler leaves ruckig out while the profile has arrived, and nothing changes.

Cruising or standing at the target, ruckig's update would return the very state the
profile is in (motion/profile.py, ``_arrived``), so the profiler does not ask it. These
tests run the same commands with and without that shortcut and compare every sample
exactly (repr: -0.0 and 0.0 differ), across targets held long enough to arrive,
reversals, emergency stops and their hand-over back, odometry resyncs and a NaN target.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from escort_robot.config import VenueConfig
from escort_robot.motion import profile as profile_mod
from escort_robot.motion.profile import MotionSample, SpeedProfiler
from escort_robot.types import Odometry, Twist

DT_S = 0.01
LIMITS = VenueConfig().limits


def _commands(seed: int, n: int = 3000) -> list[tuple[Twist, bool, Odometry | None]]:
    """Targets held 0.2-3 s (long enough to arrive), some of them emergency stops; every
    50th tick an odometry report, some of them far from the plan (a pushed base)."""
    rng = np.random.default_rng(seed)
    out: list[tuple[Twist, bool, Odometry | None]] = []
    while len(out) < n:
        hold = int(rng.integers(20, 300))
        emergency = bool(rng.random() < 0.15)
        if emergency:
            target = Twist(0.0, 0.0)
        else:
            choice = rng.random()
            linear = 0.0 if choice < 0.3 else float(rng.uniform(-0.3, 1.4))
            angular = 0.0 if rng.random() < 0.6 else float(rng.uniform(-0.8, 0.8))
            target = Twist(linear, angular)
        for _ in range(hold):
            k = len(out)
            odom = None
            if k % 50 == 0:
                pushed = float(rng.uniform(-0.5, 0.5)) if rng.random() < 0.2 else 0.0
                odom = Odometry(k * DT_S, 0.0, 0.0, 0.0, pushed, 0.0)
            out.append((target, emergency, odom))
    out[n // 2] = (Twist(math.nan, 0.0), False, None)  # a broken target on the way
    return out[:n]


def _run(commands: list[tuple[Twist, bool, Odometry | None]]) -> tuple[list[MotionSample], int]:
    """The samples, and how many ticks asked ruckig."""
    profiler = SpeedProfiler(LIMITS, DT_S, 0.2)
    plan = profiler._plan
    planned = 0

    def counting_plan(*args, **kwargs):  # type: ignore[no-untyped-def]
        nonlocal planned
        planned += 1
        return plan(*args, **kwargs)

    profiler._plan = counting_plan  # type: ignore[method-assign]
    samples = [profiler.step(t, emergency=e, measured=o) for t, e, o in commands]
    return samples, planned


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_leaving_ruckig_out_at_the_target_changes_no_sample(
    seed: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    commands = _commands(seed)
    shortcut, planned_with = _run(commands)
    monkeypatch.setattr(profile_mod, "_arrived", lambda v, a, goal: False)
    every_tick, planned_without = _run(commands)

    assert [repr(s) for s in shortcut] == [repr(s) for s in every_tick]
    # The shortcut is taken (the held targets are reached), and ruckig still plans
    # every tick that moves towards a new target.
    assert planned_without == len(commands)  # without it, every tick asks ruckig
    assert planned_with > 0
    assert planned_without - planned_with >= 200  # ticks spent at a held target
    reached = sum(s.twist.linear_mps == 0.0 and s.linear_accel_mps2 == 0.0 for s in shortcut)
    assert reached > 0


def test_arrived_needs_both_axes_at_rest_on_their_targets() -> None:
    assert profile_mod._arrived([1.0, 0.0], [0.0, 0.0], [1.0, 0.0])
    assert not profile_mod._arrived([1.0, 0.0], [0.0, 0.0], [1.0, 0.1])  # angular to go
    assert not profile_mod._arrived([1.0, 0.0], [1e-12, 0.0], [1.0, 0.0])  # still ramping
    assert not profile_mod._arrived([0.9, 0.0], [0.0, 0.0], [1.0, 0.0])
