"""The escort state machine, ticked at 50 Hz on synthetic estimates.

Every row of the transition table is exercised (one parametrised case per row); the
rest checks what a user would notice: when prompts are spoken, when the escort is
given up, that nothing moves outside the moving modes, that a fault latches.
"""

from __future__ import annotations

import itertools
import math
import random
import re
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import pytest

import escort_robot.behaviours.state_machine as sm_module
from escort_robot.behaviours import TRANSITIONS, EscortStateMachine, UndeclaredTransitionError
from escort_robot.behaviours.transitions import DECLARED, Trigger
from escort_robot.config import EscortConfig, LeadOffConfig, PromptConfig, StopDetectionConfig
from escort_robot.config_load import load_config
from escort_robot.types import (
    MOVING_MODES,
    Action,
    BehaviourInput,
    Decision,
    Estimate,
    Mode,
    OperatorCommand,
)

RATE_HZ = 50
DT_S = 1.0 / RATE_HZ
START, CANCEL, RESET = OperatorCommand.START, OperatorCommand.CANCEL, OperatorCommand.RESET

_PROBS = {
    Action.FOLLOWING: (0.9, 0.05, 0.05),
    Action.LAGGING: (0.1, 0.85, 0.05),
    Action.STOPPING: (0.05, 0.05, 0.9),
}

# A subject spec: what the tracker reports at time t (None: nothing yet).
Spec = Callable[[float], Estimate | None]


def make_est(
    t: float,
    *,
    gap_m: float = 1.5,
    action: Action = Action.FOLLOWING,
    seen: bool = True,
    age_s: float = 0.0,
    probs: tuple[float, float, float] | None = None,
) -> Estimate:
    return Estimate(
        stamp_s=t,
        seen=seen,
        gap_m=gap_m,
        bearing_rad=0.0,
        gap_rate_mps=0.0,
        x_m=-gap_m,
        y_m=0.0,
        action_probs=probs if probs is not None else _PROBS[action],
        action=action,
        measurement_age_s=age_s,
        confidence=0.9 if seen else 0.3,
    )


def following(gap_m: float = 1.5) -> Spec:
    return lambda t: make_est(t, gap_m=gap_m, action=Action.FOLLOWING)


def lagging(gap_m: float = 2.8) -> Spec:
    return lambda t: make_est(t, gap_m=gap_m, action=Action.LAGGING)


def stopped(gap_m: float = 1.5) -> Spec:
    return lambda t: make_est(t, gap_m=gap_m, action=Action.STOPPING)


def unseen(last_measured_s: float, seen_for_s: float = 0.0) -> Spec:
    """Last measured at ``last_measured_s``; still reported seen for ``seen_for_s`` after."""
    return lambda t: make_est(
        t, action=Action.STOPPING, seen=t - last_measured_s <= seen_for_s, age_s=t - last_measured_s
    )


def within_one_tick(t_s: float, deadline_s: float) -> bool:
    """The first 50 Hz tick at or after the deadline (1 ns slack for float sums)."""
    return deadline_s - 1e-9 <= t_s < deadline_s + DT_S - 1e-9


def nothing(t: float) -> Estimate | None:
    return None


class Rig:
    """A state machine and a 50 Hz tick counter (stamps are k / 50, no float drift)."""

    def __init__(self, cfg: EscortConfig | None = None) -> None:
        self.cfg = cfg if cfg is not None else EscortConfig()
        self.sm = EscortStateMachine(self.cfg)
        self.k = 0
        self.decisions: list[Decision] = []

    @property
    def t(self) -> float:
        return self.k / RATE_HZ

    def tick(self, spec: Spec = nothing, *, captured: bool = True, **kw: Any) -> Decision:
        self.k += 1
        estimate = spec(self.t)
        if estimate is not None and estimate.seen and estimate.action is Action.STOPPING:
            # Someone standing: the gap grows at the robot's speed (the tracker's gap rate).
            robot_mps = self.decisions[-1].target_linear_mps if self.decisions else 0.0
            estimate = replace(estimate, gap_rate_mps=estimate.gap_rate_mps + robot_mps)
        dec = self.sm.step(
            BehaviourInput(stamp_s=self.t, estimate=estimate, reference_captured=captured, **kw)
        )
        assert dec.mode is self.sm.mode
        self.decisions.append(dec)
        return dec

    def run(self, spec: Spec, duration_s: float, **kw: Any) -> list[Decision]:
        return [self.tick(spec, **kw) for _ in range(round(duration_s * RATE_HZ))]

    def until(self, spec: Spec, max_s: float = 60.0, **kw: Any) -> Decision:
        """Tick until a transition happens; that tick's decision."""
        for _ in range(round(max_s * RATE_HZ)):
            dec = self.tick(spec, **kw)
            if dec.transition is not None:
                return dec
        raise AssertionError(f"no transition within {max_s} s (mode {self.sm.mode})")


def drive_to(mode: Mode, cfg: EscortConfig | None = None) -> Rig:
    """A rig whose machine has just reached ``mode`` by the ordinary route."""
    rig = Rig(cfg)
    if mode is Mode.IDLE:
        return rig
    if mode is Mode.FAULT:
        rig.until(following(), fault="driver: no acknowledgement")
        return rig
    rig.until(nothing, operator=START, captured=False)
    if mode is Mode.TERMINATED:
        rig.until(nothing)
    elif mode is not Mode.ACQUIRING:
        rig.until(following())
        if mode is Mode.SLOWING:
            rig.until(lagging())
        elif mode is Mode.HALTED:
            rig.until(stopped())
        elif mode is Mode.ARRIVED:
            rig.until(following(), at_goal=True)
    assert rig.sm.mode is mode
    return rig


# ------------------------------------------------------------- every transition


def _lost_cfg() -> EscortConfig:
    # No blind lead-off: the halt's first transition is the loss's timeout.
    return EscortConfig(
        lost_timeout_s=5.0,
        prompt=PromptConfig(interval_s=2.0, max_prompts=5),
        lead_off=LeadOffConfig(blind_gap_m=0.0),
    )


def _unseen_now(rig: Rig) -> Decision:
    return rig.until(unseen(rig.t))


def _reacquire(rig: Rig) -> Decision:
    """Resume, lose the escortee, then see them standing right behind the robot."""
    rig.until(following())
    assert _unseen_now(rig).mode is Mode.HALTED
    return rig.until(stopped(1.5))


# Standing beyond every venue's lag gap (3.0-4.0 m): the robot does not lead off (that is
# for an escortee it would still lead), so a halt stays a halt.
FAR_M = 4.2


def _lead_off(rig: Rig) -> Decision:
    """Halted for an escortee standing 1.5 m behind: the prompt, then the robot leads off."""
    return rig.until(stopped(1.5))


def _lead_off_blind(rig: Rig) -> Decision:
    """Following 1.0 m behind, then out of view (below the frame): halt, then lead off."""
    assert rig.until(following(1.0)).mode is Mode.ESCORTING
    rig.run(following(1.0), 0.5)
    last_s = rig.t
    assert rig.until(unseen(last_s)).mode is Mode.HALTED
    return rig.until(unseen(last_s))


def _reacquire_far(rig: Rig) -> Decision:
    """Resume, lose the escortee, then see them standing 2.8 m behind the robot."""
    rig.until(following())
    assert _unseen_now(rig).mode is Mode.HALTED
    return rig.until(stopped(2.8))


def _not_following(rig: Rig) -> Decision:
    """From slowing: a stop halts, the robot leads off, the escortee stays standing."""
    assert rig.until(stopped(1.5)).mode is Mode.HALTED
    assert _lead_off(rig).mode is Mode.SLOWING
    return rig.until(stopped(1.5))


# (from, to, trigger) -> (config or None, action from that mode, text the reason contains)
Case = tuple[EscortConfig | None, Callable[[Rig], Decision], str]
_FAULT_CASE: Case = (None, lambda r: r.until(following(), fault="driver: no ack"), "driver: no ack")
M, T = Mode, Trigger
CASES: dict[tuple[Mode, Mode, Trigger], Case] = {
    (M.IDLE, M.ACQUIRING, T.START): (
        None,
        lambda r: r.until(nothing, operator=START, captured=False),
        "operator start",
    ),
    (M.ACQUIRING, M.ESCORTING, T.ACQUIRED): (None, lambda r: r.until(following()), "acquired"),
    (M.ACQUIRING, M.SLOWING, T.ACQUIRED_LAGGING): (
        None,
        lambda r: r.until(lagging(2.8)),
        "acquired, lagging: gap 2.8 m",
    ),
    (M.ACQUIRING, M.TERMINATED, T.ACQUIRE_TIMEOUT): (
        None,
        lambda r: r.until(nothing),
        "no escortee found",
    ),
    (M.ACQUIRING, M.IDLE, T.CANCEL): (None, lambda r: r.until(nothing, operator=CANCEL), "cancel"),
    (M.ESCORTING, M.SLOWING, T.LAGGING): (None, lambda r: r.until(lagging(2.8)), "gap 2.8 m"),
    (M.ESCORTING, M.HALTED, T.STOPPED): (None, lambda r: r.until(stopped()), "escortee stopped"),
    (M.ESCORTING, M.HALTED, T.UNSEEN): (None, _unseen_now, "subject not seen"),
    (M.ESCORTING, M.ARRIVED, T.AT_GOAL): (
        None,
        lambda r: r.until(following(), at_goal=True),
        "arrived",
    ),
    (M.ESCORTING, M.IDLE, T.CANCEL): (
        None,
        lambda r: r.until(following(), operator=CANCEL),
        "cancelled",
    ),
    (M.SLOWING, M.ESCORTING, T.FOLLOWING): (
        None,
        lambda r: r.until(following(1.5)),
        "following: gap 1.5 m",
    ),
    (M.SLOWING, M.HALTED, T.STOPPED): (None, lambda r: r.until(stopped(2.8)), "escortee stopped"),
    (M.SLOWING, M.HALTED, T.LEFT_BEHIND): (
        None,
        lambda r: r.until(lagging(4.2)),
        "escortee left behind: gap 4.2 m",
    ),
    (M.SLOWING, M.HALTED, T.UNSEEN): (None, _unseen_now, "subject not seen"),
    (M.SLOWING, M.ARRIVED, T.AT_GOAL): (
        None,
        lambda r: r.until(lagging(), at_goal=True),
        "arrived",
    ),
    (M.SLOWING, M.IDLE, T.CANCEL): (None, lambda r: r.until(lagging(), operator=CANCEL), "cancel"),
    (M.HALTED, M.ESCORTING, T.RESUMED): (
        None,
        lambda r: r.until(following()),
        "following again",
    ),
    (M.HALTED, M.SLOWING, T.RESUMED_LAGGING): (
        None,
        lambda r: r.until(lagging(2.8)),
        "following again, lagging: gap 2.8 m",
    ),
    (M.HALTED, M.ESCORTING, T.REACQUIRED): (None, _reacquire, "seen again: gap 1.5 m"),
    (M.HALTED, M.SLOWING, T.REACQUIRED_LAGGING): (
        None,
        _reacquire_far,
        "seen again: gap 2.8 m, leading off at 0.35 m/s",
    ),
    (M.HALTED, M.SLOWING, T.LEAD_OFF): (None, _lead_off, "leading off: escortee near (1.5 m)"),
    (M.HALTED, M.SLOWING, T.LEAD_OFF_BLIND): (
        None,
        _lead_off_blind,
        "leading off: escortee last seen close (1.0 m), out of view",
    ),
    (M.SLOWING, M.HALTED, T.NOT_FOLLOWING): (
        None,
        _not_following,
        "escortee did not follow: standing at 1.5 m",
    ),
    (M.HALTED, M.TERMINATED, T.MAX_PROMPTS): (
        None,
        lambda r: r.until(stopped(FAR_M)),
        "no response after 3 prompts",
    ),
    (M.HALTED, M.TERMINATED, T.LOST_TIMEOUT): (
        _lost_cfg(),
        _unseen_now,
        "subject lost for 5.0 s",
    ),
    (M.HALTED, M.ARRIVED, T.AT_GOAL): (None, lambda r: r.until(stopped(), at_goal=True), "arrived"),
    (M.HALTED, M.IDLE, T.CANCEL): (None, lambda r: r.until(stopped(), operator=CANCEL), "cancel"),
    (M.TERMINATED, M.IDLE, T.RESET): (None, lambda r: r.until(nothing, operator=RESET), "reset"),
    (M.ARRIVED, M.IDLE, T.RESET): (None, lambda r: r.until(following(), operator=RESET), "reset"),
    (M.ARRIVED, M.IDLE, T.CANCEL): (
        None,
        lambda r: r.until(following(), operator=CANCEL),
        "cancelled",
    ),
    (M.ARRIVED, M.ACQUIRING, T.START): (
        None,
        lambda r: r.until(following(), operator=START),
        "operator start",
    ),
    (M.FAULT, M.IDLE, T.RESET): (None, lambda r: r.until(following(), operator=RESET), "reset"),
    **{(mode, M.FAULT, T.FAULT): _FAULT_CASE for mode in Mode if mode is not M.FAULT},
}


def test_every_rule_in_the_table_has_a_case() -> None:
    assert set(CASES) == DECLARED


@pytest.mark.parametrize(
    "rule",
    TRANSITIONS,
    ids=[f"{r.from_mode.value}-{r.trigger.value}-{r.to_mode.value}" for r in TRANSITIONS],
)
def test_every_state_transition(rule: Any) -> None:
    cfg, act, reason_part = CASES[(rule.from_mode, rule.to_mode, rule.trigger)]
    rig = drive_to(rule.from_mode, cfg)
    dec = act(rig)
    assert dec.transition is not None
    assert (dec.transition.from_mode, dec.transition.to_mode) == (rule.from_mode, rule.to_mode)
    assert dec.mode is rule.to_mode
    assert reason_part in dec.transition.reason
    assert rig.sm.transitions[-1] == dec.transition
    assert dec.transition.stamp_s == rig.t
    if rule.to_mode not in MOVING_MODES:
        assert dec.target_linear_mps == 0.0


def test_a_transition_missing_from_the_table_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    declared = DECLARED - {(Mode.IDLE, Mode.ACQUIRING, Trigger.START)}
    monkeypatch.setattr(sm_module, "DECLARED", declared)
    rig = Rig()
    with pytest.raises(UndeclaredTransitionError, match="idle -> acquiring"):
        rig.tick(operator=START)


# ---------------------------------------------------------------- prompt timing


@pytest.mark.parametrize("venue", [None, "airport", "hospital", "mall"])
def test_prompts_at_interval_then_termination_at_exactly_the_deadline(venue: str | None) -> None:
    cfg = load_config(venue).escort
    interval_s, n = cfg.prompt.interval_s, cfg.prompt.max_prompts
    rig = drive_to(Mode.HALTED, cfg)
    t0 = rig.t
    halted = rig.decisions[-1:]
    while rig.sm.mode is Mode.HALTED:
        halted.append(rig.tick(stopped(FAR_M)))
    end = halted.pop()
    prompts = [(d.stamp_s, d.prompt) for d in halted if d.prompt is not None]
    assert [p for _, p in prompts] == [cfg.prompt.text] * n
    for k, (t_s, _) in enumerate(prompts):
        assert within_one_tick(t_s, t0 + k * interval_s)
    assert rig.sm.prompts_issued == n
    assert all(d.target_linear_mps == 0.0 and not d.emergency for d in halted)
    assert halted[-1].reason == f"halted: escortee stopped, prompt {n}/{n}"
    deadline_s = t0 + n * interval_s
    assert end.mode is Mode.TERMINATED
    assert within_one_tick(end.stamp_s, deadline_s)
    assert end.prompt == cfg.terminate.announce_text
    assert end.emergency and end.disable_driver and end.target_linear_mps == 0.0


def test_lost_subject_halts_at_once_and_is_prompted_with_the_lost_text_after_the_delay() -> None:
    rig = drive_to(Mode.ESCORTING)
    last_s = rig.t
    dec = rig.until(unseen(last_s))
    assert dec.mode is Mode.HALTED and dec.target_linear_mps == 0.0
    assert dec.prompt is None  # a brief miss of the detector should not speak
    t0, cfg = rig.t, rig.cfg.prompt
    waiting = rig.run(unseen(last_s), cfg.lost_delay_s - DT_S)
    assert all(d.mode is Mode.HALTED and d.prompt is None for d in waiting)
    assert waiting[-1].reason.startswith("halted: subject not seen, prompt 0/")
    spoken = []
    for _ in range(2):
        dec = rig.tick(unseen(last_s))
        if dec.prompt:
            spoken.append((rig.t, dec.prompt))
    assert len(spoken) == 1 and spoken[0][1] == cfg.lost_text
    assert within_one_tick(spoken[0][0], t0 + cfg.lost_delay_s)
    # The next prompt one interval after the first, as for any halt.
    later = [d for d in rig.run(unseen(last_s), cfg.interval_s) if d.prompt]
    assert [d.prompt for d in later] == [cfg.lost_text]


def test_a_miss_shorter_than_the_prompt_delay_halts_without_a_prompt() -> None:
    rig = drive_to(Mode.ESCORTING)
    last_s = rig.t
    assert rig.until(unseen(last_s)).mode is Mode.HALTED
    rig.run(unseen(last_s), 0.3)
    back = rig.until(stopped(1.5))  # seen again right behind the robot
    assert back.mode is Mode.ESCORTING and back.transition is not None
    assert all(d.prompt is None for d in rig.decisions)
    assert rig.sm.total_prompts_issued == 0


def test_one_prompt_config_terminates_one_interval_after_the_halt() -> None:
    cfg = EscortConfig(prompt=PromptConfig(max_prompts=1, interval_s=2.0))
    rig = drive_to(Mode.HALTED, cfg)
    t0 = rig.t
    dec = rig.until(stopped(FAR_M))
    assert dec.mode is Mode.TERMINATED
    assert within_one_tick(dec.stamp_s, t0 + 2.0)
    assert sum(d.prompt == cfg.prompt.text for d in rig.decisions) == 1


@pytest.mark.parametrize("start_s", [0.0, 0.1, 1234.567, 86400.3])
def test_termination_tick_is_exact_when_the_loop_sums_its_period(start_s: float) -> None:
    """A control loop that does ``t += 0.02`` drifts by ulps; the deadline must not slip."""
    cfg = EscortConfig(prompt=PromptConfig(interval_s=0.7, max_prompts=3))
    sm = EscortStateMachine(cfg)
    t, halted_at, ticks = start_s, None, 0
    inputs = [BehaviourInput(t, None, operator=START), BehaviourInput(t, None)]
    for inp in inputs:
        sm.step(inp)
    while sm.mode is not Mode.TERMINATED:
        t += DT_S
        ticks += 1
        spec = following() if ticks < 10 else stopped()
        dec = sm.step(BehaviourInput(t, spec(t), reference_captured=True))
        if dec.mode is Mode.HALTED and halted_at is None:
            halted_at = ticks
        assert ticks < 1000
    assert halted_at is not None
    assert ticks - halted_at == round(3 * 0.7 / DT_S)  # 105 ticks, not 106


# ----------------------------------------------------------------- lost timeout


def test_lost_timeout_counts_from_the_last_measurement_not_from_the_halt() -> None:
    # Prompts would only give up after 30 s, so the lost timeout (20 s) decides (no blind
    # lead-off: the halt's first transition is the end).
    cfg = EscortConfig(
        lost_timeout_s=20.0,
        prompt=PromptConfig(interval_s=6.0, max_prompts=5),
        lead_off=LeadOffConfig(blind_gap_m=0.0),
    )
    rig = drive_to(Mode.ESCORTING, cfg)
    last_s = rig.t
    # The tracker keeps calling it "seen" for 0.3 s (max perception age), then not.
    halt = rig.until(unseen(last_s, seen_for_s=0.3))
    assert halt.mode is Mode.HALTED
    assert halt.stamp_s == pytest.approx(last_s + 0.3 + cfg.unseen_grace_s, abs=DT_S + 1e-9)
    end = rig.until(unseen(last_s, seen_for_s=0.3))
    assert end.mode is Mode.TERMINATED
    assert "subject lost" in end.reason
    assert within_one_tick(end.stamp_s, last_s + 20.0)


def test_seeing_the_subject_again_restarts_the_lost_clock() -> None:
    cfg = EscortConfig(lost_timeout_s=20.0, prompt=PromptConfig(interval_s=10.0, max_prompts=5))
    rig = drive_to(Mode.ESCORTING, cfg)
    rig.until(unseen(rig.t))
    rig.run(unseen(rig.t - DT_S), 15.0)
    # Seen again standing still past the halt gap (left behind): no resume.
    rig.run(stopped(rig.cfg.halt_gap_m + 0.5), 1.0)
    assert rig.sm.mode is Mode.HALTED
    last_s = rig.t
    end = rig.until(unseen(last_s))
    assert end.transition is not None and "lost" in end.transition.reason
    assert within_one_tick(end.stamp_s, last_s + 20.0)


# ---------------------------------------------------------- slowing, hysteresis


def test_slowing_has_hysteresis_around_the_follow_gap() -> None:
    rig = drive_to(Mode.ESCORTING)
    cfg = rig.cfg
    exit_gap_m = cfg.follow_gap_m - cfg.slowdown.exit_margin_m
    rig.run(following(cfg.follow_gap_m - 0.05), 1.0)
    assert rig.sm.mode is Mode.ESCORTING
    dec = rig.tick(following(cfg.follow_gap_m + 0.05))
    assert dec.mode is Mode.SLOWING
    # Back under the follow gap but inside the margin: still slowing (at cruise speed).
    for dec in rig.run(following(exit_gap_m + 0.05), 2.0):
        assert dec.mode is Mode.SLOWING
        assert dec.target_linear_mps == pytest.approx(cfg.cruise_speed_mps)
    # Close, but the tracker still says lagging: still slowing.
    rig.run(lagging(1.0), 1.0)
    assert rig.sm.mode is Mode.SLOWING
    # Following close enough: escorting once that has held exit_hold_s, not before.
    hold_s = cfg.slowdown.exit_hold_s
    assert hold_s > 0.0
    start_s = rig.t + DT_S
    decs = rig.run(following(exit_gap_m - 0.05), hold_s - 2 * DT_S)
    assert all(d.mode is Mode.SLOWING for d in decs)
    dec = rig.until(following(exit_gap_m - 0.05))
    assert dec.mode is Mode.ESCORTING
    assert within_one_tick(dec.stamp_s, start_s + hold_s)


def test_a_gap_read_around_the_follow_gap_does_not_make_the_mode_chatter() -> None:
    """The gap reads 2.1 m, then 1.6 m, back and forth every half second (a range biased
    long by the boxes of one escortee): the robot slows once and stays slowing (at cruise
    speed under the follow gap) instead of flipping at every swing."""
    rig = drive_to(Mode.ESCORTING)
    cfg = rig.cfg
    modes = [rig.sm.mode]
    for _ in range(10):
        modes += [d.mode for d in rig.run(following(cfg.follow_gap_m + 0.1), 0.5)]
        modes += [d.mode for d in rig.run(following(cfg.follow_gap_m - 0.4), 0.5)]
    flips = sum(1 for a, b in itertools.pairwise(modes) if a is not b)
    assert flips == 1 and modes[-1] is Mode.SLOWING
    assert rig.tick(following(cfg.follow_gap_m - 0.4)).target_linear_mps == pytest.approx(
        cfg.cruise_speed_mps
    )


def test_lagging_action_alone_starts_slowing_and_speed_follows_the_law() -> None:
    rig = drive_to(Mode.ESCORTING)
    assert rig.tick(lagging(1.5)).mode is Mode.SLOWING
    for gap_m in (2.2, 2.8, 3.4, 5.0):
        dec = rig.tick(lagging(gap_m))
        match = re.fullmatch(rf"lagging: gap {gap_m:.1f} m → (\d\.\d\d) m/s", dec.reason)
        assert match is not None, dec.reason
        assert float(match.group(1)) == pytest.approx(dec.target_linear_mps, abs=0.005)
    assert dec.target_linear_mps == rig.cfg.min_creep_speed_mps


# ------------------------------------------------------- stop, unseen, resume


def test_stop_must_hold_before_halting() -> None:
    rig = drive_to(Mode.ESCORTING)
    rig.run(following(), rig.cfg.stop_detection.start_grace_s)  # under way
    hold_s = rig.cfg.stop_detection.hold_s
    for _ in range(3):
        decs = rig.run(stopped(), hold_s - 2 * DT_S)
        assert all(d.mode is Mode.ESCORTING for d in decs)
        assert "may be stopping" in decs[-1].reason
        rig.run(following(), 0.1)
    start_s = rig.t + DT_S  # the first tick that reports the stop
    dec = rig.until(stopped())
    assert dec.mode is Mode.HALTED
    assert within_one_tick(dec.stamp_s, start_s + hold_s)
    assert dec.prompt == rig.cfg.prompt.text


@pytest.mark.parametrize("venue", [None, "airport", "hospital", "mall"])
def test_a_stop_not_yet_held_slows_the_robot_to_a_creep(venue: str | None) -> None:
    """Like a guide, the robot slows as soon as the person behind seems to stop: while the
    stop's hold runs it asks for the creep speed (so the halt has less speed to brake
    away); a stop that does not hold gives the cruise speed back, without a halt."""
    cfg = EscortConfig() if venue is None else load_config(venue=venue).escort
    rig = drive_to(Mode.ESCORTING, cfg)
    rig.run(following(), cfg.stop_detection.start_grace_s)  # under way
    assert rig.decisions[-1].target_linear_mps == cfg.cruise_speed_mps
    blip = rig.run(stopped(), cfg.stop_detection.hold_s - 2 * DT_S)
    assert all(d.mode is Mode.ESCORTING for d in blip)
    assert all(d.target_linear_mps == cfg.min_creep_speed_mps for d in blip)
    assert cfg.min_creep_speed_mps < cfg.cruise_speed_mps
    assert "creeping" in blip[0].reason and "may be stopping" in blip[0].reason
    after = rig.run(following(), 0.1)
    assert after[-1].mode is Mode.ESCORTING
    assert after[-1].target_linear_mps == cfg.cruise_speed_mps
    assert rig.until(stopped()).mode is Mode.HALTED


def test_a_stop_seen_during_the_start_grace_does_not_slow_the_robot() -> None:
    """Someone standing as the robot sets off takes their reaction time to walk: during
    the start grace the robot sets off at cruise speed, not at a creep."""
    rig = drive_to(Mode.ESCORTING)
    grace = rig.run(stopped(), rig.cfg.stop_detection.start_grace_s - 2 * DT_S)
    assert all(d.target_linear_mps == rig.cfg.cruise_speed_mps for d in grace)


def test_stop_is_counted_from_the_start_of_the_escort() -> None:
    """An escortee standing still at START gets the start grace after the robot sets off,
    and the stop's hold only counts from its end."""
    rig = drive_to(Mode.ACQUIRING)
    rig.run(stopped(), 3.0, captured=False)
    dec = rig.until(stopped())
    assert dec.mode is Mode.ESCORTING
    start_s = rig.t
    halt = rig.until(stopped())
    assert halt.mode is Mode.HALTED
    sd = rig.cfg.stop_detection
    assert sd.start_grace_s > sd.hold_s
    assert halt.stamp_s == pytest.approx(start_s + sd.start_grace_s + sd.hold_s, abs=1e-9)


@pytest.mark.parametrize("venue", [None, "airport", "hospital", "mall"])
def test_a_stop_seen_during_the_start_grace_does_not_count_towards_the_hold(
    venue: str | None,
) -> None:
    """Fuzz 0014 (hospital, reaction 1.25 s): the robot sets off, the escortee standing
    behind it takes their reaction time (and the action head a moment more) to be seen
    walking. Seen walking within hold_s after the grace, they are never halted for; the
    old rule counted the stop from the set-off and halted on the grace's last tick."""
    cfg = load_config(venue).escort
    sd = cfg.stop_detection
    rig = drive_to(Mode.ACQUIRING, cfg)
    assert rig.until(stopped()).mode is Mode.ESCORTING
    set_off_s = rig.t
    standing = rig.run(stopped(), sd.start_grace_s + sd.hold_s - 3 * DT_S)
    walking = rig.run(following(), 5.0)
    assert all(d.mode is Mode.ESCORTING for d in standing + walking)
    assert rig.t - set_off_s > sd.start_grace_s + sd.hold_s


def test_setting_off_again_after_a_reacquisition_gets_the_start_grace() -> None:
    """Seen again standing behind the halted robot: the robot sets off, and a stop is
    only counted once the escortee had start_grace_s to walk (the action window still
    remembers them standing); an escortee who does not walk is halted for after it."""
    rig = drive_to(Mode.HALTED)
    dec = _reacquire(rig)
    assert dec.transition is not None and "seen again" in dec.transition.reason
    set_off_s = dec.stamp_s
    halt = rig.until(stopped(1.5))
    assert halt.mode is Mode.HALTED and "stopped" in halt.reason
    sd = rig.cfg.stop_detection
    assert halt.stamp_s == pytest.approx(set_off_s + sd.start_grace_s + sd.hold_s, abs=DT_S + 1e-9)


def test_an_escortee_left_behind_is_waited_for_until_they_close_in() -> None:
    """The action head says 'lagging' but the gap passes halt_gap_m: the robot halts and
    prompts (hold_s later), and walking far behind it does not set it off again: only
    once the escortee is nearer than lag_gap_m does it resume."""
    rig = drive_to(Mode.SLOWING)
    cfg = rig.cfg
    rig.run(lagging(), cfg.stop_detection.start_grace_s)  # under way
    assert rig.sm.mode is Mode.SLOWING
    t_far = rig.t
    halt = rig.until(lagging(cfg.halt_gap_m + 0.2))
    assert halt.transition is not None and "left behind" in halt.transition.reason
    assert halt.mode is Mode.HALTED and halt.prompt
    assert halt.stamp_s == pytest.approx(t_far + cfg.stop_detection.hold_s, abs=DT_S + 1e-9)
    waiting = rig.run(lagging(cfg.halt_gap_m - 0.1), 5.0)  # walking, still past lag_gap_m
    assert all(d.mode is Mode.HALTED and d.target_linear_mps == 0.0 for d in waiting)
    assert "waiting for the escortee to close in" in waiting[-1].reason
    resumed = rig.until(lagging(cfg.lag_gap_m - 0.3))
    assert resumed.mode is Mode.SLOWING
    assert resumed.stamp_s - waiting[-1].stamp_s <= cfg.stop_detection.resume_hold_s + 2 * DT_S
    # A lagging escortee within the lag gap is slowed for, never halted for.
    assert all(d.mode is Mode.SLOWING for d in rig.run(lagging(cfg.lag_gap_m - 0.1), 10.0))


def test_without_start_grace_a_standing_escortee_halts_after_hold() -> None:
    cfg = EscortConfig(stop_detection=StopDetectionConfig(start_grace_s=0.0))
    rig = drive_to(Mode.ACQUIRING, cfg)
    rig.run(stopped(), 3.0, captured=False)
    assert rig.until(stopped()).mode is Mode.ESCORTING
    start_s = rig.t
    halt = rig.until(stopped())
    assert halt.mode is Mode.HALTED
    assert halt.stamp_s == pytest.approx(start_s + cfg.stop_detection.hold_s, abs=1e-9)


def test_unseen_within_grace_keeps_cruising() -> None:
    rig = drive_to(Mode.ESCORTING)
    grace_s = rig.cfg.unseen_grace_s
    decs = rig.run(unseen(rig.t), grace_s - 2 * DT_S)
    assert all(d.mode is Mode.ESCORTING for d in decs)
    assert decs[-1].target_linear_mps == rig.cfg.cruise_speed_mps
    assert "subject not seen" in decs[-1].reason
    rig.run(following(), 0.2)
    last_s = rig.t
    dec = rig.until(unseen(last_s))
    assert dec.mode is Mode.HALTED
    assert within_one_tick(dec.stamp_s, last_s + DT_S + grace_s)


def test_resume_must_hold() -> None:
    rig = drive_to(Mode.HALTED)
    hold_s = rig.cfg.stop_detection.resume_hold_s
    decs = rig.run(following(), hold_s - 2 * DT_S)
    assert all(d.mode is Mode.HALTED and d.target_linear_mps == 0.0 for d in decs)
    assert "moving again" in decs[-1].reason
    rig.run(stopped(), 0.2)
    start_s = rig.t + DT_S  # the first tick that reports walking
    dec = rig.until(following())
    assert dec.mode is Mode.ESCORTING
    assert within_one_tick(dec.stamp_s, start_s + hold_s)
    assert dec.target_linear_mps == rig.cfg.cruise_speed_mps


def test_no_resume_while_the_stop_rule_still_holds() -> None:
    cfg = EscortConfig(stop_detection=StopDetectionConfig(probability=0.3, resume_probability=0.3))
    rig = drive_to(Mode.HALTED, cfg)
    ambiguous = lambda t: make_est(  # noqa: E731
        t, gap_m=FAR_M, action=Action.FOLLOWING, probs=(0.35, 0.0, 0.65)
    )
    assert all(d.mode is Mode.HALTED for d in rig.run(ambiguous, 3.0))


def test_non_finite_estimate_counts_as_not_seen() -> None:
    rig = drive_to(Mode.SLOWING)
    broken = lambda t: make_est(t, gap_m=math.nan, action=Action.LAGGING)  # noqa: E731
    decs = rig.run(broken, rig.cfg.unseen_grace_s - DT_S)
    assert all(d.mode is Mode.SLOWING for d in decs)
    assert all(d.target_linear_mps == rig.cfg.min_creep_speed_mps for d in decs)
    dec = rig.until(broken)
    assert dec.mode is Mode.HALTED and dec.transition is not None
    assert dec.transition.reason == "subject not seen"
    prompts = [d.prompt for d in rig.run(broken, rig.cfg.prompt.lost_delay_s + DT_S) if d.prompt]
    assert prompts == [rig.cfg.prompt.lost_text]


# -------------------------------------------------- terminal and latched modes


def test_fault_latches_until_reset_and_reset_never_restarts_motion() -> None:
    rig = drive_to(Mode.ESCORTING)
    dec = rig.tick(following(), fault="motion: ruckig error")
    assert (dec.mode, dec.reason, dec.emergency) == (Mode.FAULT, "motion: ruckig error", True)
    rig.run(following(), 0.1, fault="motion: ruckig error")
    for dec in rig.run(following(), 5.0):  # the fault cleared; we stay put
        assert (dec.mode, dec.target_linear_mps, dec.emergency) == (Mode.FAULT, 0.0, True)
        assert dec.reason == "motion: ruckig error"
    # RESET while the fault is still reported is refused.
    assert rig.tick(following(), operator=RESET, fault="driver: timeout").mode is Mode.FAULT
    dec = rig.tick(following(), operator=RESET)
    assert dec.mode is Mode.IDLE
    for dec in rig.run(following(), 2.0):
        assert dec.mode is Mode.IDLE and dec.target_linear_mps == 0.0


def test_empty_fault_text_still_faults() -> None:
    dec = drive_to(Mode.HALTED).tick(stopped(), fault="")
    assert dec.mode is Mode.FAULT and dec.reason


def test_terminated_stays_terminated_until_reset() -> None:
    rig = drive_to(Mode.ACQUIRING)
    start_s = rig.t
    dec = rig.until(nothing)
    assert within_one_tick(dec.stamp_s, start_s + rig.cfg.acquire_timeout_s)
    later = rig.run(following(), 1.0, operator=START) + rig.run(following(), 1.0, operator=CANCEL)
    assert all(d.mode is Mode.TERMINATED for d in later)
    assert all(d.emergency and d.disable_driver and d.target_linear_mps == 0.0 for d in later)
    assert all(d.prompt is None for d in later), "the announcement is made once"
    assert rig.tick(following(), operator=RESET).mode is Mode.IDLE


def test_cancel_is_a_controlled_stop() -> None:
    rig = drive_to(Mode.SLOWING)
    dec = rig.tick(lagging(), operator=CANCEL)
    assert (dec.mode, dec.target_linear_mps, dec.emergency) == (Mode.IDLE, 0.0, False)
    assert dec.reason == "idle: cancelled by operator"


def test_arrived_stands_still_and_start_begins_the_next_escort() -> None:
    rig = drive_to(Mode.ARRIVED)
    decs = rig.run(lagging(), 2.0, at_goal=True)
    assert all(d.mode is Mode.ARRIVED and d.target_linear_mps == 0.0 for d in decs)
    assert not any(d.emergency for d in decs)
    assert rig.tick(following(), operator=START, captured=False).mode is Mode.ACQUIRING


def test_reason_always_explains_the_speed() -> None:
    rig = drive_to(Mode.ESCORTING)
    assert rig.tick(following()).reason == "cruising"
    assert rig.tick(lagging(2.8)).reason == "lagging: gap 2.8 m → 0.60 m/s"
    rig.until(stopped(2.8))
    rig.run(stopped(), rig.cfg.prompt.interval_s)
    assert rig.decisions[-1].reason == "halted: escortee stopped, prompt 2/3"


# ------------------------------------------------------------------ bad input


def test_bad_config_and_bad_time_are_named() -> None:
    with pytest.raises(ValueError, match="lag_gap_m"):
        EscortStateMachine(EscortConfig(follow_gap_m=3.0, lag_gap_m=2.5))
    with pytest.raises(ValueError, match="min_creep_speed_mps"):
        EscortStateMachine(EscortConfig(cruise_speed_mps=0.5, min_creep_speed_mps=0.6))
    sm = EscortStateMachine(EscortConfig())
    sm.step(BehaviourInput(stamp_s=2.0, estimate=None))
    with pytest.raises(ValueError, match="backwards"):
        sm.step(BehaviourInput(stamp_s=1.0, estimate=None))
    with pytest.raises(ValueError, match="finite"):
        sm.step(BehaviourInput(stamp_s=math.nan, estimate=None))


# ------------------------------------------------------ random input sequences


def _random_run(seed: int, cfg: EscortConfig, n_ticks: int) -> list[Decision]:
    """Regimes that persist for a while, operator commands and faults now and then."""
    rng = random.Random(seed)
    rig = Rig(cfg)
    regimes: list[Callable[[], Spec]] = [
        lambda: following(rng.uniform(0.5, 2.0)),
        lambda: lagging(rng.uniform(1.5, 6.0)),
        lambda: stopped(rng.uniform(0.5, 4.0)),
        lambda: unseen(rig.t),
        lambda: lambda t: make_est(t, gap_m=rng.choice([math.nan, math.inf]), seen=True),
        lambda: nothing,
    ]
    spec = regimes[0]()
    fault_ticks = 0
    for _ in range(n_ticks):
        if rng.random() < 0.01:
            spec = rng.choice(regimes)()
        if rng.random() < 0.0005:
            fault_ticks = rng.randint(1, 50)
        fault_ticks = max(fault_ticks - 1, 0)
        operator = rng.choice(list(OperatorCommand)) if rng.random() < 0.004 else None
        if operator is None and rng.random() < 0.02:  # staff get the escort going again
            operator = {Mode.IDLE: START, Mode.TERMINATED: RESET, Mode.FAULT: RESET}.get(
                rig.sm.mode
            )
        rig.tick(
            spec,
            captured=rng.random() < 0.95,
            at_goal=rng.random() < 0.0005,
            fault="random fault" if fault_ticks else None,
            operator=operator,
        )
    return rig.decisions


def test_no_motion_outside_the_moving_modes_on_random_inputs() -> None:
    fast = EscortConfig(
        acquire_timeout_s=3.0,
        lost_timeout_s=4.0,
        prompt=PromptConfig(interval_s=1.0, max_prompts=2),
    )
    visited: set[Mode] = set()
    taken: set[tuple[Mode, Mode]] = set()
    for seed, cfg in [(s, fast) for s in range(8)] + [(100, EscortConfig())]:
        for dec in _random_run(seed, cfg, 5000):
            visited.add(dec.mode)
            v = dec.target_linear_mps
            assert math.isfinite(v) and 0.0 <= v <= cfg.cruise_speed_mps
            if dec.mode not in MOVING_MODES:
                assert v == 0.0, dec
            assert dec.emergency == (dec.mode in (Mode.TERMINATED, Mode.FAULT))
            assert dec.disable_driver == (dec.mode is Mode.TERMINATED)
            if dec.prompt is not None:
                assert dec.mode in (Mode.HALTED, Mode.TERMINATED)
            assert dec.reason
            if dec.transition is not None:
                taken.add((dec.transition.from_mode, dec.transition.to_mode))
    assert visited == set(Mode), "the random inputs did not reach every mode"
    declared_pairs = {(r.from_mode, r.to_mode) for r in TRANSITIONS}
    assert taken <= declared_pairs
    assert taken == declared_pairs, f"never taken: {sorted(declared_pairs - taken)}"


@pytest.mark.parametrize("venue", [None, "airport", "hospital", "mall"])
def test_a_stop_read_while_the_gap_says_they_keep_pace_does_not_halt(venue: str | None) -> None:
    """Fuzzed escort 24 of seed 1 with the network: a look-alike took the track for a
    moment, and the action head, its window still holding their boxes, read the escortee
    walking behind it as stopped. The gap stayed steady behind a robot at nearly 1 m/s.
    The robot creeps on instead of halting and prompting someone who follows it; once the
    gap grows at the robot's speed (they have stopped) it halts on the next tick."""
    cfg = EscortConfig() if venue is None else load_config(venue=venue).escort
    sm = EscortStateMachine(cfg)
    gap_m = 0.8 * cfg.follow_gap_m  # following at their gap: the robot cruises
    k, v = 0, 0.0  # tick, the robot's speed (it brakes or speeds up at 0.5 m/s^2)

    def tick(probs: Action, gap_rate_mps: float | None) -> Decision:
        nonlocal k, v
        k += 1
        t = k / RATE_HZ
        est = replace(
            make_est(t, gap_m=gap_m, action=probs),
            gap_rate_mps=v if gap_rate_mps is None else gap_rate_mps,
        )
        dec = sm.step(
            BehaviourInput(stamp_s=t, estimate=est, reference_captured=True, linear_mps=v)
        )
        step = 0.5 / RATE_HZ
        v += max(-step, min(step, dec.target_linear_mps - v))
        return dec

    sm.step(BehaviourInput(stamp_s=0.0, estimate=None, operator=OperatorCommand.START))
    for _ in range(round((cfg.stop_detection.start_grace_s + 3.0) * RATE_HZ)):
        tick(Action.FOLLOWING, 0.0)  # under way, at speed
    assert sm.mode is Mode.ESCORTING and v > 2.0 * cfg.min_creep_speed_mps
    misread = [tick(Action.STOPPING, 0.0) for _ in range(round(3.0 * RATE_HZ))]
    assert all(d.mode in (Mode.ESCORTING, Mode.SLOWING) for d in misread)
    assert all(d.target_linear_mps == cfg.min_creep_speed_mps for d in misread)
    assert "keeping pace" in misread[-1].reason
    assert v >= 0.5 * cfg.min_creep_speed_mps  # still moving, creeping
    stops = tick(Action.STOPPING, None)  # now the gap grows at the robot's speed
    assert stops.mode is Mode.HALTED and "escortee stopped" in stops.reason
