"""Each invariant on a constructed timeline that breaks it, and on one that keeps it."""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace
from typing import Any, cast

import numpy as np
import pytest

from escort_robot.sim.invariants import (
    Bounds,
    EscortTimeline,
    arrives,
    arrives_with_escortee,
    min_gap,
    motion_limits,
    no_giving_up,
    no_waiting_on_waiting,
    resumes_when_moving,
)
from escort_robot.sim.scenario import Scenario
from escort_robot.types import BoxPx, Mode

DT_S = 0.02
BOUNDS = Bounds(
    lag_gap_m=3.5,
    follow_gap_m=2.0,
    prompt_interval_s=6.0,
    normal_limits=(0.5, 1.0, 1.5, 4.0),
    emergency_limits=(1.2, 5.0, 3.0, 10.0),
)


def timeline(duration_s: float, **kw: object) -> EscortTimeline:
    """An escort that goes well: escorting at 1 m/s, escortee in view 1.4 m behind,
    walking and willing, arrived at the end. ``kw`` replaces fields."""
    n = round(duration_s / DT_S)
    t = np.arange(n) * DT_S
    base = EscortTimeline(
        t_s=t,
        modes=(Mode.ESCORTING,) * (n - 1) + (Mode.ARRIVED,),
        gap_m=np.full(n, 1.4),
        escortee_speed_mps=np.full(n, 1.0),
        visible=np.ones(n, bool),
        willing=np.ones(n, bool),
        linear_mps=np.full(n, 1.0),
        angular_radps=np.zeros(n),
        emergency=np.zeros(n, bool),
        outcome="arrived",
        keeps_following=True,
    )
    return replace(base, **kw)  # type: ignore[arg-type]


def halted_between(n: int, start_s: float, end_s: float, then: Mode) -> tuple[Mode, ...]:
    t = np.arange(n) * DT_S
    return tuple(
        Mode.HALTED if start_s <= ti < end_s else (then if ti >= end_s else Mode.ESCORTING)
        for ti in t
    )


def test_a_good_escort_keeps_every_invariant() -> None:
    tl = timeline(20.0)
    for check in (
        no_giving_up,
        min_gap,
        resumes_when_moving,
        no_waiting_on_waiting,
        motion_limits,
        arrives,
        arrives_with_escortee,
    ):
        assert check(tl, BOUNDS).ok, check.__name__


def test_no_giving_up_on_a_willing_escortee_in_view() -> None:
    n = 1000
    modes = (Mode.HALTED,) * (n - 1) + (Mode.TERMINATED,)
    gave_up = timeline(20.0, modes=modes, outcome="terminated", escortee_speed_mps=np.zeros(n))
    v = no_giving_up(gave_up, BOUNDS)
    assert not v.ok and v.at_s == pytest.approx((n - 1) * DT_S)
    assert "terminated" in v.detail and "1.40 m" in v.detail
    # Not willing (never resumes), or out of view, or far behind: giving up is right.
    assert no_giving_up(replace(gave_up, willing=np.zeros(n, bool)), BOUNDS).ok
    assert no_giving_up(replace(gave_up, visible=np.zeros(n, bool)), BOUNDS).ok
    assert no_giving_up(replace(gave_up, gap_m=np.full(n, 6.0)), BOUNDS).ok
    assert not no_giving_up(replace(gave_up, outcome="timeout"), BOUNDS).ok


def test_min_gap() -> None:
    gap = np.full(1000, 1.4)
    gap[500] = 0.42
    v = min_gap(timeline(20.0, gap_m=gap), BOUNDS)
    assert not v.ok and v.at_s == pytest.approx(10.0) and "0.42 m" in v.detail
    gap[500] = 0.55
    assert min_gap(timeline(20.0, gap_m=gap), BOUNDS).ok


def test_min_gap_is_the_venues() -> None:
    """The bound is the venue's escort.min_gap_m, not a constant of the checker."""
    from escort_robot.config_load import load_config

    cfg = load_config("hospital")
    assert Bounds.from_config(cfg).min_gap_m == cfg.escort.min_gap_m
    roomy = cfg.model_copy(update={"escort": cfg.escort.model_copy(update={"min_gap_m": 0.6})})
    gap = np.full(1000, 1.4)
    gap[500] = 0.55
    assert min_gap(timeline(20.0, gap_m=gap), Bounds.from_config(cfg)).ok
    assert not min_gap(timeline(20.0, gap_m=gap), Bounds.from_config(roomy)).ok


def test_resumes_within_two_seconds_of_the_escortee_walking() -> None:
    n = 1000
    # Halted from 5 s while the escortee walks in view; escorting again at 7.5 s: late.
    late = timeline(20.0, modes=halted_between(n, 5.0, 7.5, Mode.ESCORTING))
    v = resumes_when_moving(late, BOUNDS)
    assert not v.ok and v.at_s == pytest.approx(5.0)
    assert "halted 2.5 s" in v.detail
    assert resumes_when_moving(
        timeline(20.0, modes=halted_between(n, 5.0, 6.8, Mode.ESCORTING)), BOUNDS
    ).ok
    # Standing (not walking) the whole halt: not this invariant's business.
    standing = replace(late, escortee_speed_mps=np.zeros(n))
    assert resumes_when_moving(standing, BOUNDS).ok


def test_not_halted_longer_than_a_prompt_interval_with_the_escortee_close() -> None:
    n = 2000
    modes = halted_between(n, 5.0, 12.0, Mode.ESCORTING)
    waiting = timeline(40.0, modes=modes, escortee_speed_mps=np.zeros(n))
    v = no_waiting_on_waiting(waiting, BOUNDS)
    assert not v.ok and v.at_s == pytest.approx(5.0) and "7.0 s" in v.detail
    short = timeline(40.0, modes=halted_between(n, 5.0, 10.9, Mode.ESCORTING))
    assert no_waiting_on_waiting(replace(short, escortee_speed_mps=np.zeros(n)), BOUNDS).ok
    # Waiting because the escortee stopped and has not answered yet: right to wait.
    unwilling = replace(waiting, willing=np.zeros(n, bool))
    assert no_waiting_on_waiting(unwilling, BOUNDS).ok
    # Or they are 3 m back (beyond the follow gap): the lag rules handle that.
    assert no_waiting_on_waiting(replace(waiting, gap_m=np.full(n, 3.0)), BOUNDS).ok


def jerk_profile(v0: float, pieces: list[tuple[float, float, float]], n: int) -> np.ndarray:
    """Speeds at the ticks of a profile integrated finely from ``v0``: ``pieces`` are
    (start_s, end_s, jerk), jerk 0 elsewhere."""
    step = 1e-4
    fine = np.arange(round(n * DT_S / step)) * step
    jerk = np.zeros_like(fine)
    for t0, t1, j in pieces:
        jerk[(fine >= t0) & (fine < t1)] = j
    accel = np.cumsum(jerk) * step
    return (v0 + np.cumsum(accel) * step)[:: round(DT_S / step)][:n]


def test_motion_limits() -> None:
    n = 1000
    t = np.arange(n) * DT_S
    # A jerk-limited start to 0.75 m/s: jerk 1 m/s^3 for 0.5 s (a = 0.5 m/s^2), 1 s at
    # 0.5 m/s^2, jerk -1 for 0.5 s.
    start = jerk_profile(0.0, [(0.0, 0.5, 1.0), (1.5, 2.0, -1.0)], n)
    assert motion_limits(timeline(20.0, linear_mps=start), BOUNDS).ok
    hard = np.minimum(t * 0.8, 1.0)  # 0.8 m/s^2 from a standstill: too hard, and a jerk
    verdict = motion_limits(timeline(20.0, linear_mps=hard), BOUNDS)
    assert not verdict.ok and "linear" in verdict.detail
    # Braking at 1 m/s^2 (jerk 5 m/s^3) from 1 m/s: over the normal profile, within the
    # emergency one (terminate).
    brake = jerk_profile(1.0, [(5.0, 5.2, -5.0), (6.0, 6.2, 5.0)], n)
    tl = timeline(20.0, linear_mps=brake)
    assert not motion_limits(tl, BOUNDS).ok
    assert motion_limits(replace(tl, emergency=np.ones(n, bool)), BOUNDS).ok
    spin = np.zeros(n)
    spin[600:] = 0.5  # a step in the yaw rate
    assert not motion_limits(timeline(20.0, angular_radps=spin), BOUNDS).ok


def test_arrives_when_the_escortee_keeps_following() -> None:
    n = 1000
    timed_out = timeline(20.0, modes=(Mode.ESCORTING,) * n, outcome="timeout")
    v = arrives(timed_out, BOUNDS)
    assert not v.ok and "timeout" in v.detail
    assert arrives(replace(timed_out, keeps_following=False), BOUNDS).ok
    assert arrives(timeline(20.0), BOUNDS).ok


def test_in_view_bridges_a_flicker_of_under_half_a_second() -> None:
    """A timeline from a run: the escortee at the edge of the view, seen on one frame in
    ten (every 0.33 s), counts as in view; gone for a second, as out of view."""
    scenario = Scenario()  # the oracle's min_visible_fraction 0.35
    ticks = [
        SimpleNamespace(
            stamp_s=i * DT_S,
            decision=SimpleNamespace(mode=Mode.HALTED),
            command=SimpleNamespace(twist=SimpleNamespace(linear_mps=0.0, angular_radps=0.0)),
            motion=SimpleNamespace(emergency=False),
        )
        for i in range(300)  # 6 s
    ]

    def frame(k: int) -> SimpleNamespace:
        t = k / 30
        shown = (k % 10 == 0 and t < 3.0) or t >= 4.0  # flicker, a 1 s gap, then in view
        box = BoxPx(0, 0, 10, 20) if shown else None
        escortee = SimpleNamespace(box=box, visible_fraction=0.5 if shown else 0.0)
        return SimpleNamespace(stamp_s=t, labels=SimpleNamespace(escortee=escortee))

    run = SimpleNamespace(
        ticks=ticks,
        frames=[frame(k) for k in range(180)],
        scenario=scenario,
        true_gap_m=[1.0] * 300,
        escortee_speed_mps=[0.0] * 300,
        escortee_willing=[True] * 300,
        outcome="timeout",
    )
    tl = EscortTimeline.from_run(cast(Any, run))
    t = tl.t_s
    assert tl.visible[(t > 0.4) & (t < 2.9)].all()  # seen every 0.33 s: in view
    assert not tl.visible[(t > 3.4) & (t < 3.95)].any()  # unseen for over 0.5 s
    assert tl.visible[t >= 4.0].all()


def test_an_arrival_that_left_the_escortee_behind_breaks_arrives_with_escortee() -> None:
    """Fuzzed escort 36 of seed 1 with the network, before the 32-view gallery: the
    escortee stopped for good, the robot followed a passer-by's track to the goal and
    reported "arrived". No other invariant saw a stranded escortee."""
    n = 1000
    stranded = np.linspace(1.4, 30.0, n)  # they stood; the robot walked on
    tl = timeline(20.0, gap_m=stranded, keeps_following=False)
    verdict = arrives_with_escortee(tl, BOUNDS)
    assert not verdict.ok and verdict.at_s == pytest.approx(tl.t_s[-1])
    assert "30.0 m behind" in verdict.detail
    assert arrives(tl, BOUNDS).ok  # the other arrival invariant cannot see it
    lagging = timeline(20.0, gap_m=np.full(n, BOUNDS.halt_gap_m + 0.5))
    assert arrives_with_escortee(lagging, BOUNDS).ok  # lagging, not yet halted for
    given_up = timeline(20.0, gap_m=stranded, outcome="terminated", keeps_following=False)
    assert arrives_with_escortee(given_up, BOUNDS).ok  # not an arrival
