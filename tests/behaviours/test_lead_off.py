"""The rules of a human guide (issue 29, item 3), ticked at 50 Hz on synthetic estimates.

Each test is a failure seen with reactive escortees and the oracle: a robot and a person
waiting for each other until the escort is given up, a "not seen" halt that outlasted
the escortee's return, an escortee standing close behind but out of the camera's view.
On the code before these rules each of them fails.
"""

from __future__ import annotations

from collections.abc import Callable

import pytest

from escort_robot.behaviours import EscortStateMachine
from escort_robot.config import EscortConfig
from escort_robot.config_load import load_config
from escort_robot.types import Action, BehaviourInput, Decision, Estimate, Mode, OperatorCommand
from escort_robot.world.labels import action_for

RATE_HZ = 50
DT_S = 1.0 / RATE_HZ
VENUES = [None, "airport", "hospital", "mall"]

_PROBS = {
    Action.FOLLOWING: (0.9, 0.05, 0.05),
    Action.LAGGING: (0.1, 0.85, 0.05),
    Action.STOPPING: (0.05, 0.05, 0.9),
}

# (t_s, the robot's commanded speed) -> what the tracker reports.
Spec = Callable[[float, float], Estimate | None]


def est(
    gap_m: float,
    action: Action,
    *,
    gap_rate_mps: float = 0.0,
    last_measured_s: float | None = None,
    still: bool = False,
) -> Spec:
    """What the tracker reports: seen now, or (``last_measured_s``) unseen since then.
    ``still``: the escortee stands, so the gap grows at the robot's speed (plus
    ``gap_rate_mps``), as the tracker's gap rate says of someone left standing."""

    def spec(t: float, robot_mps: float) -> Estimate:
        age_s = 0.0 if last_measured_s is None else t - last_measured_s
        return Estimate(
            stamp_s=t,
            seen=last_measured_s is None,
            gap_m=gap_m,
            bearing_rad=0.0,
            gap_rate_mps=gap_rate_mps + (robot_mps if still else 0.0),
            x_m=-gap_m,
            y_m=0.0,
            action_probs=_PROBS[action],
            action=action,
            measurement_age_s=age_s,
            confidence=0.9 if last_measured_s is None else 0.3,
        )

    return spec


def standing(gap_m: float, **kw: float) -> Spec:
    return est(gap_m, Action.STOPPING, still=True, **kw)


def following(gap_m: float) -> Spec:
    return est(gap_m, Action.FOLLOWING)


class Rig:
    def __init__(self, cfg: EscortConfig) -> None:
        self.cfg = cfg
        self.sm = EscortStateMachine(cfg)
        self.k = 0
        self.decisions: list[Decision] = []
        self.base_mps = 0.0  # what the base was commanded last (at rest unless a test says)

    @property
    def t(self) -> float:
        return self.k / RATE_HZ

    def tick(self, spec: Spec, operator: OperatorCommand | None = None) -> Decision:
        self.k += 1
        robot_mps = self.decisions[-1].target_linear_mps if self.decisions else 0.0
        inp = BehaviourInput(
            stamp_s=self.t,
            estimate=spec(self.t, robot_mps),
            reference_captured=True,
            operator=operator,
            linear_mps=self.base_mps,
        )
        dec = self.sm.step(inp)
        self.decisions.append(dec)
        return dec

    def run(self, spec: Spec, duration_s: float) -> list[Decision]:
        return [self.tick(spec) for _ in range(round(duration_s * RATE_HZ))]

    def until(self, spec: Spec, max_s: float = 60.0) -> Decision:
        for _ in range(round(max_s * RATE_HZ)):
            dec = self.tick(spec)
            if dec.transition is not None:
                return dec
        raise AssertionError(f"no transition within {max_s} s (mode {self.sm.mode})")


def escorting(venue: str | None = None, gap_m: float = 1.2) -> Rig:
    """Under way: acquired, past the start grace, escortee following ``gap_m`` behind."""
    rig = Rig(load_config(venue).escort)
    rig.tick(lambda t, v: None, operator=OperatorCommand.START)
    assert rig.until(following(gap_m)).mode is Mode.ESCORTING
    rig.run(following(gap_m), rig.cfg.stop_detection.start_grace_s + 0.5)
    assert rig.sm.mode is Mode.ESCORTING
    return rig


def halted_for_a_stop(venue: str | None = None, gap_m: float = 1.2) -> Rig:
    rig = escorting(venue, gap_m)
    assert rig.until(standing(gap_m)).mode is Mode.HALTED
    return rig


# ------------------------------------------------------------ a. lead off first


@pytest.mark.parametrize("venue", VENUES)
def test_a_halted_robot_leads_off_and_an_escortee_who_waits_for_it_is_escorted(
    venue: str | None,
) -> None:
    """The deadlock: the escortee waits for the robot, the robot waits for the escortee.
    After the halt's prompt and a moment to react, the robot leads off; the escortee
    steps up behind it and the escort goes on at cruise speed."""
    rig = halted_for_a_stop(venue)
    cfg = rig.cfg
    t_halt = rig.t
    assert rig.decisions[-1].prompt == cfg.prompt.text
    waited = rig.run(standing(1.2), cfg.lead_off.delay_s - DT_S)
    assert all(d.mode is Mode.HALTED and d.target_linear_mps == 0.0 for d in waited)
    lead = rig.tick(standing(1.2))
    assert lead.transition is not None and lead.mode is Mode.SLOWING
    assert lead.stamp_s == pytest.approx(t_halt + cfg.lead_off.delay_s, abs=1e-9)
    assert lead.target_linear_mps == cfg.lead_off.speed_mps > 0.0
    assert lead.reason.startswith("leading off:")
    # They stand a moment longer (reaction), then follow; no halt meanwhile.
    creeping = rig.run(standing(1.2), 1.0)
    assert all(d.mode is Mode.SLOWING and d.target_linear_mps > 0.0 for d in creeping)
    back = rig.until(following(1.1))
    assert back.mode is Mode.ESCORTING and back.target_linear_mps == cfg.cruise_speed_mps
    assert back.stamp_s - lead.stamp_s <= cfg.lead_off.watch_s + cfg.slowdown.exit_hold_s
    assert all(d.mode is not Mode.TERMINATED for d in rig.decisions)


def test_an_escortee_walking_away_is_not_led_off_from() -> None:
    rig = halted_for_a_stop()
    walking_off = standing(1.2, gap_rate_mps=rig.cfg.lead_off.max_gap_rate_mps + 0.3)
    decs = rig.run(walking_off, rig.cfg.prompt.interval_s - DT_S)
    assert all(d.mode is Mode.HALTED and d.target_linear_mps == 0.0 for d in decs)


@pytest.mark.parametrize("venue", VENUES)
def test_leading_off_never_postpones_giving_up_on_someone_who_never_follows(
    venue: str | None,
) -> None:
    """An escortee standing close behind who never moves: one lead-off per prompt, each
    halted again after the watch, the prompts at the halt's times and the termination
    at its deadline (t0 + max_prompts x interval), as without leading off."""
    rig = halted_for_a_stop(venue)
    cfg = rig.cfg
    t0 = rig.t
    prompts = [(t0, rig.decisions[-1].prompt)]
    while rig.sm.mode is not Mode.TERMINATED:
        dec = rig.tick(standing(1.2))
        if dec.prompt is not None and dec.mode is Mode.HALTED:
            prompts.append((dec.stamp_s, dec.prompt))
        assert rig.t < t0 + 120.0
    end = rig.decisions[-1]
    n, interval_s = cfg.prompt.max_prompts, cfg.prompt.interval_s
    assert [p for _, p in prompts] == [cfg.prompt.text] * n
    for k, (t_s, _) in enumerate(prompts):
        assert t0 + k * interval_s - 1e-9 <= t_s < t0 + k * interval_s + DT_S
    assert t0 + n * interval_s - 1e-9 <= end.stamp_s < t0 + n * interval_s + DT_S
    taken = [d.transition for d in rig.decisions if d.transition and d.stamp_s > t0]
    lead_offs = [tr for tr in taken if tr.to_mode is Mode.SLOWING]
    halts = [tr for tr in taken if tr.to_mode is Mode.HALTED]
    assert len(lead_offs) == n and len(halts) == n
    assert all("did not follow" in tr.reason for tr in halts)
    for lead, halt in zip(lead_offs, halts, strict=True):
        assert halt.stamp_s - lead.stamp_s == pytest.approx(cfg.lead_off.watch_s, abs=DT_S)


def test_a_stop_or_a_loss_while_leading_off_does_not_halt_before_the_watch_ends() -> None:
    rig = halted_for_a_stop()
    cfg = rig.cfg
    lead = rig.until(standing(1.2))
    assert lead.mode is Mode.SLOWING
    lost = standing(1.2, last_measured_s=rig.t)
    watched = rig.run(lost, cfg.lead_off.watch_s - 2 * DT_S)
    assert all(d.mode is Mode.SLOWING for d in watched)
    assert all(d.target_linear_mps == cfg.lead_off.speed_mps for d in watched)
    halt = rig.until(lost)
    assert halt.mode is Mode.HALTED and halt.transition is not None
    assert halt.transition.reason == "escortee did not follow: not seen"
    assert halt.prompt is None  # the halt's next prompt comes at its time, not now


# ------------------------------------------------------ b. re-acquired: go at once


@pytest.mark.parametrize(("gap_m", "mode"), [(1.5, Mode.ESCORTING), (2.6, Mode.SLOWING)])
def test_a_not_seen_halt_ends_on_the_first_tick_the_escortee_is_seen_again(
    gap_m: float, mode: Mode
) -> None:
    """The hospital corridor: the escortee steps back into view, standing 1.5 or 2.6 m
    behind (its follow gap is 1.8 m) and waits for the robot: it moves at once."""
    rig = escorting("hospital", gap_m=1.6)
    last_s = rig.t
    assert rig.until(standing(1.6, last_measured_s=last_s)).mode is Mode.HALTED
    cfg = rig.cfg  # unseen, short of the blind lead-off (lost prompt, then its delay)
    rig.run(
        standing(1.6, last_measured_s=last_s), cfg.prompt.lost_delay_s + cfg.lead_off.delay_s - 0.5
    )
    assert rig.sm.mode is Mode.HALTED
    back = rig.tick(standing(gap_m))
    assert back.mode is mode and back.target_linear_mps > 0.0
    if mode is Mode.SLOWING:
        assert back.target_linear_mps == rig.cfg.lead_off.speed_mps  # leading off
    # Standing far away, past the halt gap, is still waited for.
    rig = escorting("hospital", gap_m=1.6)
    last_s = rig.t
    rig.until(standing(1.6, last_measured_s=last_s))
    far = rig.run(standing(rig.cfg.halt_gap_m + 0.5), 2.0)
    assert all(d.mode is Mode.HALTED for d in far)


# ------------------------------------------- d. close behind, out of the camera's view


@pytest.mark.parametrize("venue", VENUES)
def test_an_escortee_waiting_close_behind_out_of_view_is_never_halted_for_a_prompt_interval(
    venue: str | None,
) -> None:
    """A brisk walker 0.9 m behind passes below the camera's view; the robot halts ("not
    seen") and they wait behind it, unseen. The robot leads off well within one prompt
    interval, they come into view following, and the escort goes on."""
    rig = escorting(venue, gap_m=0.9)
    cfg = rig.cfg
    last_s = rig.t
    out_of_view = standing(0.9, last_measured_s=last_s)
    halt = rig.until(out_of_view)
    assert halt.mode is Mode.HALTED
    lead = rig.until(out_of_view)
    assert lead.mode is Mode.SLOWING and lead.target_linear_mps == cfg.lead_off.speed_mps
    assert lead.transition is not None and "out of view" in lead.transition.reason
    assert lead.stamp_s - halt.stamp_s < cfg.prompt.interval_s
    assert rig.until(following(1.3)).mode is Mode.ESCORTING
    assert all(d.mode is not Mode.TERMINATED for d in rig.decisions)


def test_an_escortee_lost_far_away_is_not_led_off_blind() -> None:
    rig = escorting(gap_m=1.8)
    far_m = rig.cfg.lead_off.blind_gap_m + 0.3
    rig.run(following(far_m), 0.2)  # last measured beyond the blind gap
    last_s = rig.t
    gone = standing(far_m, last_measured_s=last_s)
    assert rig.until(gone).mode is Mode.HALTED
    decs = rig.run(gone, rig.cfg.prompt.interval_s)
    assert all(d.mode is Mode.HALTED and d.target_linear_mps == 0.0 for d in decs)


# ---------------------------------------------- e. led off so that following shows


@pytest.mark.parametrize("venue", VENUES)
def test_the_lead_off_is_fast_enough_for_a_follower_to_be_seen_walking(venue: str | None) -> None:
    """Fuzz 0067 (hospital): the robot crept off at 0.15 m/s, the escortee followed at
    that pace, which the paper's rule (and the action head) reads as standing: "did not
    follow", halted, and terminated with them 2 m behind. A follower of the lead-off walks
    at a speed that is not standing."""
    cfg = load_config(venue).escort
    assert cfg.lead_off.speed_mps < cfg.cruise_speed_mps
    # Even a follower still a quarter short of its pace reads as walking.
    assert action_for(1.5, 0.75 * cfg.lead_off.speed_mps) is not Action.STOPPING
    rig = halted_for_a_stop(venue)
    lead = rig.until(standing(1.2))
    assert lead.mode is Mode.SLOWING and lead.target_linear_mps == cfg.lead_off.speed_mps


@pytest.mark.parametrize("venue", VENUES)
def test_an_escortee_waiting_beyond_the_follow_gap_is_led_off_too(venue: str | None) -> None:
    """Fuzz 0183 (hospital, preferred gap 2.3 m, follow gap 1.8 m): halted with the
    escortee standing 2.2 m behind, the robot waited for them and they for it until it
    gave up. Anyone it would still lead (within lag_gap_m) is led off."""
    cfg = load_config(venue).escort
    gap_m = 0.5 * (cfg.follow_gap_m + cfg.lag_gap_m)
    rig = halted_for_a_stop(venue)  # then they step back, and stand
    lead = rig.until(standing(gap_m))
    assert lead.mode is Mode.SLOWING and lead.transition is not None
    assert "leading off" in lead.transition.reason
    rig.run(standing(gap_m), 1.0)
    walking = rig.run(est(gap_m, Action.LAGGING), 10.0)  # they follow at their gap
    assert all(d.mode is Mode.SLOWING and d.target_linear_mps > 0.0 for d in walking)


def test_an_escortee_keeping_up_is_not_halted_while_the_action_head_still_says_stopping() -> None:
    """The escortee follows the lead-off at its pace (the gap does not grow) but the action
    head, remembering them standing, still says "stopping" when the watch ends: they are
    following, and the robot walks on."""
    rig = halted_for_a_stop("hospital")
    cfg = rig.cfg
    lead = rig.until(standing(1.5))
    assert lead.mode is Mode.SLOWING
    keeping_up = est(1.5, Action.STOPPING)  # gap rate 0 while the robot walks
    decs = rig.run(keeping_up, cfg.lead_off.watch_s + 0.2)
    assert all(d.mode is Mode.SLOWING and d.target_linear_mps > 0.0 for d in decs)
    # Left standing instead, the same watch ends in a halt.
    rig = halted_for_a_stop("hospital")
    rig.until(standing(1.5))
    halt = rig.until(standing(1.5))
    assert halt.mode is Mode.HALTED and halt.transition is not None
    assert "did not follow" in halt.transition.reason


def test_an_escortee_hidden_behind_someone_is_led_off_blind() -> None:
    """Fuzz 0014 (hospital): the escortee, 1.9 m behind, stood hidden behind a standing
    person for the whole halt; the robot waited three prompts and gave up. Last measured
    within lead_off.blind_gap_m, they are led off blind, and come into view following."""
    rig = escorting("hospital", gap_m=1.6)
    cfg = rig.cfg
    rig.run(following(2.2), 0.5)
    last_s = rig.t
    hidden = standing(2.2, last_measured_s=last_s)
    assert rig.until(hidden).mode is Mode.HALTED
    lead = rig.until(hidden)
    assert lead.mode is Mode.SLOWING and lead.transition is not None
    assert "out of view" in lead.transition.reason
    assert lead.stamp_s - last_s < cfg.prompt.interval_s
    assert rig.until(following(1.3)).mode is Mode.ESCORTING


def test_an_escortee_lost_walking_up_to_the_robot_is_expected_close_behind() -> None:
    """Fuzz 0128 (mall): the escortee, rejoining briskly, was last seen 3.5 m behind and
    closing at 1.6 m/s, then was hidden close behind the robot. Last seen beyond
    lead_off.blind_gap_m, the robot waited for them and they for it. Where they were
    heading is where the robot expects them: it leads off blind."""
    rig = escorting("mall", gap_m=1.2)
    cfg = rig.cfg
    far_m = cfg.lead_off.blind_gap_m + 0.5
    rig.run(est(far_m, Action.LAGGING, gap_rate_mps=-1.6), 0.3)
    last_s = rig.t
    hidden = est(far_m, Action.LAGGING, gap_rate_mps=-1.6, last_measured_s=last_s)
    assert rig.until(hidden).mode is Mode.HALTED
    lead = rig.until(hidden)
    assert lead.mode is Mode.SLOWING and lead.transition is not None
    assert "out of view" in lead.transition.reason
    # Last seen as far, but walking away or standing: not looked for by leading off.
    rig = escorting("mall", gap_m=1.2)
    rig.run(est(far_m, Action.LAGGING, gap_rate_mps=0.4), 0.3)
    last_s = rig.t
    gone = est(far_m, Action.LAGGING, gap_rate_mps=0.4, last_measured_s=last_s)
    assert rig.until(gone).mode is Mode.HALTED
    decs = rig.run(gone, cfg.prompt.interval_s)
    assert all(d.mode is Mode.HALTED for d in decs)


def test_the_robot_leads_off_from_rest_not_while_still_braking() -> None:
    """tests/closed_loop's follow-lag-stop: halted from cruise for an escortee who
    stopped 3 m behind, the robot led off 1.5 s after the prompt while still braking
    (0.3 m/s), so it never came to rest. A guide sets off from standing."""
    rig = halted_for_a_stop(gap_m=1.2)
    cfg = rig.cfg
    rig.base_mps = 0.3  # still braking
    braking = rig.run(standing(3.0), cfg.lead_off.delay_s + 1.0)
    assert all(d.mode is Mode.HALTED and d.target_linear_mps == 0.0 for d in braking)
    rig.base_mps = 0.0  # at rest now
    lead = rig.tick(standing(3.0))
    assert lead.mode is Mode.SLOWING and lead.transition is not None
    assert "leading off" in lead.transition.reason


@pytest.mark.parametrize("venue", VENUES)
def test_a_blind_lead_off_never_postpones_the_lost_timeout(venue: str | None) -> None:
    """Lost for good, last seen close: the robot leads off blind after each lost prompt,
    and terminates on the first tick at last-seen + lost_timeout_s all the same, even
    when that falls within a lead-off's watch (tests/closed_loop's lost-for-good case)."""
    rig = escorting(venue, gap_m=1.2)
    cfg = rig.cfg
    last_s = rig.t
    gone = standing(1.2, last_measured_s=last_s)
    while rig.sm.mode is not Mode.TERMINATED:
        rig.tick(gone)
        assert rig.t < last_s + cfg.lost_timeout_s + cfg.prompt.interval_s * 5
    end = rig.decisions[-1]
    deadline_s = min(
        last_s + cfg.lost_timeout_s,
        # or the halt's prompts (halted unseen_grace_s after the loss)
        last_s + cfg.unseen_grace_s + cfg.prompt.max_prompts * cfg.prompt.interval_s,
    )
    assert deadline_s - 1e-9 <= end.stamp_s < deadline_s + 2 * DT_S
    assert any(
        "out of view" in (d.transition.reason if d.transition else "") for d in rig.decisions
    )


@pytest.mark.parametrize("venue", VENUES)
def test_a_lead_off_misjudged_a_success_still_never_postpones_giving_up(
    venue: str | None,
) -> None:
    """With the network, a standing escortee's gap can read steady for the tick the
    watch ends (``keeping up``), and stop detection halts a moment later
    (``stop_never_resume``): that halt is the same halt, its prompts and termination
    deadline where they were, not a new halt that starts the prompts again."""
    rig = halted_for_a_stop(venue)
    cfg = rig.cfg
    t0 = rig.t
    n, interval_s = cfg.prompt.max_prompts, cfg.prompt.interval_s
    watch_end_s = -1.0
    prompts = [t0]
    while rig.sm.mode is not Mode.TERMINATED:
        near_watch_end = abs(rig.t + DT_S - watch_end_s) <= 2 * DT_S
        dec = rig.tick(est(1.2, Action.STOPPING) if near_watch_end else standing(1.2))
        tr = dec.transition
        if tr is not None and tr.to_mode is Mode.SLOWING:
            watch_end_s = dec.stamp_s + cfg.lead_off.watch_s
        if dec.prompt is not None and dec.mode is Mode.HALTED:
            prompts.append(dec.stamp_s)
        assert rig.t < t0 + 120.0
    halts = [d.transition for d in rig.decisions if d.transition and d.stamp_s > t0]
    halts = [tr for tr in halts if tr.to_mode is Mode.HALTED]
    assert halts and all(tr.reason == "escortee stopped" for tr in halts)  # misjudged
    assert len(prompts) == n
    for k, t_s in enumerate(prompts):  # due on a tick the halt may only just begin on
        assert t0 + k * interval_s - 1e-9 <= t_s <= t0 + k * interval_s + 2 * DT_S + 1e-9
    # The end at the first halt's deadline, or as soon as stop detection halts after it.
    end = rig.decisions[-1]
    late_s = cfg.stop_detection.hold_s + 2 * DT_S + 1e-9
    assert t0 + n * interval_s - 1e-9 <= end.stamp_s <= t0 + n * interval_s + late_s
