"""The escort state machine: one pure step per control tick.

``EscortStateMachine.step(BehaviourInput) -> Decision``: an estimate, flags and the
tick's time in, a mode, a target speed (before jerk limiting), an optional prompt and
a reason out. No I/O and no clock: every duration is measured on
``BehaviourInput.stamp_s``, so a test can run a minute of escort in milliseconds.
The only side effect is one ``logging`` call per transition.

Every transition the code takes must be a row of
:data:`escort_robot.behaviours.transitions.TRANSITIONS` (the table in docs/behaviours.md); anything
else raises :class:`UndeclaredTransitionError`.

Timing semantics (all deadlines are met by the first tick with ``stamp_s >=`` the
deadline, compared with a 1 ns slack so sums of 20 ms ticks land exactly):

- "held for X s": the condition was true on every tick since a tick at ``t_c`` and
  ``stamp_s - t_c >= X``. The count restarts whenever a transition is taken (except
  escorting ⇄ slowing), so a stop is only counted once the escort is under way.
- stop: escortee seen and smoothed P(stopping) >= ``stop_detection.probability``; held
  ``stop_detection.hold_s`` counted from the end of the start grace at the earliest (a
  person standing behind a robot that sets off takes their reaction time to walk, and the
  action head a moment more to see it: a stop seen meanwhile is not counted). While the
  hold runs (after the grace) the target is ``min_creep_speed_mps`` in either moving
  mode, outside a lead-off's watch: a guide slows as soon as the person behind seems to
  stop, so the halt that confirms it has less speed to brake away; a stop that does not
  hold gives the mode's own target back. A held stop halts only while the escortee is
  not *keeping pace*: seen behind a moving robot (at least half the creep speed), the
  gap growing at under half the robot's speed. Someone who stops lets the gap grow at
  the robot's speed; while the gap says they walk after it, the robot creeps on (the
  action head, whose window still holds a look-alike's boxes after a moment's wrong
  match, can read a walker as stopped: fuzzed escort 24 of seed 1 with the network).
- left behind: escortee seen at a gap >= ``halt_gap_m``; held for ``stop_detection.hold_s``
  while slowing it halts like a stop (same start grace), whatever the action head says;
  that halt resumes only once they are moving and nearer than ``lag_gap_m``.
- moving (resume): escortee seen, P(following) + P(lagging) >=
  ``stop_detection.resume_probability`` and not stopped by the rule above.
- halt-and-prompt entered at ``t0``: prompt k (1-based) at ``t0 + d + (k-1) * interval_s``
  for k <= ``max_prompts``, where d is ``prompt.lost_delay_s`` for a halt because the
  subject was not seen (re-acquired sooner: no prompt) and 0 otherwise (d < interval_s
  is checked at load); termination at ``t0 + max_prompts * interval_s`` if still
  halted, or when unseen for ``lost_timeout_s`` since the last measurement
  (``stamp_s - estimate.measurement_age_s``), whichever comes first.
- leading off (``lead_off``, ``lead_off_blind``, ``reacquired_lagging``; the rules of a
  human guide): halted, the robot does not wait for the escortee to move first. After
  each prompt (one lead-off per prompt) and ``lead_off.delay_s`` for them to react, once
  at rest (``BehaviourInput.linear_mps``, the speed last commanded, under AT_REST_MPS:
  a guide sets off from standing, not in the middle of braking for someone who stopped),
  an escortee seen within ``lag_gap_m`` (anywhere the robot would still lead them)
  whose gap is not growing faster than ``lead_off.max_gap_rate_mps``, or one unseen but
  expected within ``lead_off.blind_gap_m`` (the gap last seen, nearer by as far as they
  were closing in then; below or beside the camera's view, or hidden behind someone:
  walking on brings them back into view), is led off: the robot
  walks at ``lead_off.speed_mps`` in "slowing" (fast enough for a follower to be seen
  walking: under ~0.2 m/s a person reads as standing) and watches for
  ``lead_off.watch_s``, during which neither a stop nor a loss halts it. They follow:
  the ordinary ``following`` rule takes it to escorting. At the end of the watch an
  escortee neither seen walking nor keeping up (seen, the gap growing at under half the
  lead-off speed: someone standing lets it grow at the robot's speed) halts it again
  (``not_following``) *within the same halt*: the prompt count, the prompt times and
  the termination deadline go on from the halt that led off, so leading off never
  postpones the end of an escort nobody follows. So does any halt within
  ``lead_off.watch_s`` after a watch that ended with them judged walking, before
  escorting again (a standing escortee's noisy gap can read as keeping up at the end
  of the watch, and stop detection halts a moment later: ``stop_never_resume`` with
  the network, which otherwise restarted the prompts and the deadline).
- A halt because the subject was not seen ends as soon as the tracker reports them
  again (its ``reacquire_frames`` is the confirmation): within ``follow_gap_m`` it sets
  off (``reacquired``), farther (but within ``halt_gap_m``) it leads off.
- An estimate with any non-finite number counts as "not seen".
- A reported fault wins over everything, in every mode; FAULT latches until an
  operator RESET arrives on a tick with no fault reported, and RESET leads to IDLE.
"""

from __future__ import annotations

import logging
import math
from typing import NamedTuple

from escort_robot.config import EscortConfig
from escort_robot.types import (
    Action,
    BehaviourInput,
    Decision,
    Estimate,
    Mode,
    OperatorCommand,
    Transition,
)

from .speed_law import SlowdownLaw
from .transitions import DECLARED, Trigger

logger = logging.getLogger(__name__)

# Slack on every deadline: k * 0.02 summed in floats may fall a few ulps short.
_EPS_S = 1e-9

_MOVING = (Mode.ESCORTING, Mode.SLOWING)
# Commanded this slowly, the halted robot is at rest (it may lead off).
AT_REST_MPS = 0.05


class UndeclaredTransitionError(RuntimeError):
    """The code tried a transition that TRANSITIONS does not list: a programming error."""


class _Subject(NamedTuple):
    """One tick's estimate, sanitised: any non-finite number means "not seen".

    A named tuple, not a frozen dataclass: built every tick and never leaves this
    module, it is as immutable and costs a third to build (a frozen dataclass sets each
    field through object.__setattr__)."""

    seen: bool
    gap_m: float  # NaN when the estimate is unusable
    p_moving: float  # P(following) + P(lagging); 0 when not seen
    gap_rate_mps: float  # d(gap)/dt, + while the escortee falls behind; NaN when not seen
    p_stopping: float  # 0 when not seen
    action: Action | None  # None when not seen
    last_measured_s: float | None  # stamp - measurement_age_s, None when unknown


_UNSEEN = _Subject(False, math.nan, 0.0, math.nan, 0.0, None, None)


def _usable(est: Estimate) -> bool:
    fin = math.isfinite  # written out (every tick): a generator under all() costs ~4x
    p = est.action_probs  # typed as three; any other length is checked in full
    probs_ok = fin(p[0]) and fin(p[1]) and fin(p[2]) if len(p) == 3 else all(map(fin, p))
    numbers_ok = (
        fin(est.gap_m)
        and fin(est.bearing_rad)
        and fin(est.gap_rate_mps)
        and fin(est.x_m)
        and fin(est.y_m)
        and fin(est.gap_sigma_m)
        and fin(est.confidence)
        and probs_ok
    )
    # measurement_age_s may be inf ("never measured"), but not NaN.
    return numbers_ok and not math.isnan(est.measurement_age_s)


def _read_subject(est: Estimate | None, stamp_s: float) -> _Subject:
    if est is None or not _usable(est):
        return _UNSEEN
    age_s = max(est.measurement_age_s, 0.0)
    fin = math.isfinite
    last_s = stamp_s - age_s if fin(age_s) else None
    if not (est.seen and fin(age_s)):
        return _Subject(False, est.gap_m, 0.0, math.nan, 0.0, None, last_s)
    # Indexed in Action's order (following, lagging, stopping) by number: every tick,
    # and each Action.X is a global and an attribute lookup.
    p = est.action_probs
    return _Subject(True, est.gap_m, p[0] + p[1], est.gap_rate_mps, p[2], est.action, last_s)


def _check_config(cfg: EscortConfig) -> None:
    problems = []
    if not cfg.follow_gap_m < cfg.lag_gap_m:
        problems.append(f"escort.lag_gap_m ({cfg.lag_gap_m}) must exceed follow_gap_m")
    if not cfg.lag_gap_m < cfg.halt_gap_m:
        problems.append(f"escort.halt_gap_m ({cfg.halt_gap_m}) must exceed lag_gap_m")
    if not cfg.min_creep_speed_mps < cfg.cruise_speed_mps:
        problems.append(
            f"escort.min_creep_speed_mps ({cfg.min_creep_speed_mps}) must be below "
            f"cruise_speed_mps ({cfg.cruise_speed_mps})"
        )
    if not cfg.lead_off.speed_mps < cfg.cruise_speed_mps:
        problems.append(
            f"escort.lead_off.speed_mps ({cfg.lead_off.speed_mps}) must be below "
            f"cruise_speed_mps ({cfg.cruise_speed_mps})"
        )
    if not cfg.slowdown.exit_margin_m < cfg.follow_gap_m:
        problems.append(
            f"escort.slowdown.exit_margin_m ({cfg.slowdown.exit_margin_m}) must be below "
            f"follow_gap_m ({cfg.follow_gap_m})"
        )
    if problems:
        raise ValueError("invalid escort configuration: " + "; ".join(problems))


class EscortStateMachine:
    """Idle → acquiring → escorting ⇄ slowing → halt-and-prompt → ... (see docs/behaviours.md)."""

    def __init__(self, cfg: EscortConfig) -> None:
        _check_config(cfg)
        self._cfg = cfg
        # What the moving modes read every tick, looked up once (the configuration is
        # frozen): each configuration section is an object of its own, and a real-time
        # tick pays ~1-2 µs for each object the cache has lost since the last tick.
        self._stop_probability = cfg.stop_detection.probability
        self._resume_probability = cfg.stop_detection.resume_probability
        self._halt_gap_m = cfg.halt_gap_m
        self._exit_gap_m = cfg.follow_gap_m - cfg.slowdown.exit_margin_m  # _following's
        self._follow_gap_m = cfg.follow_gap_m
        self._unseen_grace_s = cfg.unseen_grace_s
        self._exit_hold_s = cfg.slowdown.exit_hold_s
        self._cruise_speed_mps = cfg.cruise_speed_mps
        self._slowdown_speed = SlowdownLaw(cfg)
        self._mode = Mode.IDLE
        self._cause = ""  # why the current mode was entered (the transition's reason)
        self._transitions: list[Transition] = []
        self._last_stamp_s = -math.inf
        self._last_seen_s: float | None = None  # latest measurement time this escort
        self._last_seen_gap_m = math.nan  # the gap on the latest tick they were seen
        self._last_seen_gap_rate_mps = 0.0  # ... its rate then
        self._last_seen_tick_s = -math.inf  # ... and that tick's stamp
        self._acquire_t0_s = 0.0
        self._halt_t0_s = 0.0
        self._prompts_issued = 0
        self._last_prompt_s = -math.inf
        # The current halt (led off from and halted again within: one halt, module
        # docstring): its first prompt's delay, whether it began unseen, its lead-offs.
        self._halt_prompt_delay_s = 0.0
        self._halt_unseen = False
        self._lead_offs = 0
        # Leading off: creeping in SLOWING, watching until then (None: not leading off).
        self._lead_off_until_s: float | None = None
        # When a lead-off's watch last ended with the escortee judged walking (None: not
        # since the last halt or escorting): a halt soon after continues that halt.
        self._lead_off_walked_s: float | None = None
        self._total_prompts = 0
        # "held" timers: the stamp since which each condition has been true, or None.
        self._stop_since_s: float | None = None
        self._behind_since_s: float | None = None
        self._unseen_since_s: float | None = None
        self._moving_since_s: float | None = None
        # Close and following (leaves slowing). Every way into slowing needs the escortee
        # lagging, so this is None on entry: the hold counts from inside slowing.
        self._following_since_s: float | None = None
        self._halt_trigger: Trigger | None = None  # why the current halt began
        # Stop detection is suspended until then after setting off from acquiring.
        self._stop_grace_until_s = -math.inf
        # This tick's outputs besides the mode.
        self._tick_transition: Transition | None = None
        self._tick_prompt: str | None = None

    # ------------------------------------------------------------------ public view

    @property
    def mode(self) -> Mode:
        return self._mode

    @property
    def transitions(self) -> list[Transition]:
        """Every transition taken so far, oldest first (a copy)."""
        return list(self._transitions)

    @property
    def prompts_issued(self) -> int:
        """Prompts issued in the current (or most recent) halt-and-prompt episode."""
        return self._prompts_issued

    @property
    def total_prompts_issued(self) -> int:
        """Prompts issued since construction, over every halt."""
        return self._total_prompts

    # ------------------------------------------------------------------------ step

    def step(self, inp: BehaviourInput) -> Decision:
        """Advance to ``inp.stamp_s`` and decide this tick's mode and target speed."""
        t = inp.stamp_s
        if not math.isfinite(t):
            raise ValueError(f"BehaviourInput.stamp_s must be finite, got {t!r}")
        if t < self._last_stamp_s:
            raise ValueError(
                f"BehaviourInput.stamp_s went backwards: {t!r} after {self._last_stamp_s!r}"
            )
        self._last_stamp_s = t
        self._tick_transition = None
        self._tick_prompt = None

        subj = _read_subject(inp.estimate, t)
        self._observe(subj, t)

        mode = self._mode
        if inp.fault is not None:
            if mode is not Mode.FAULT:
                self._enter(
                    Mode.FAULT, Trigger.FAULT, inp.fault.strip() or "unspecified fault", t, subj
                )
        # The modes are exclusive: the usual ones first (each test a global lookup).
        elif mode is Mode.ESCORTING or mode is Mode.SLOWING:  # _MOVING
            self._step_moving(inp, subj)
        elif mode is Mode.HALTED:
            self._step_halted(inp, subj)
        elif mode is Mode.FAULT:
            if inp.operator is OperatorCommand.RESET:
                self._enter(Mode.IDLE, Trigger.RESET, "reset by operator", t, subj)
        elif mode is Mode.IDLE:
            if inp.operator is OperatorCommand.START:
                self._enter(Mode.ACQUIRING, Trigger.START, "operator start", t, subj)
        elif mode is Mode.ACQUIRING:
            self._step_acquiring(inp, subj)
        elif mode is Mode.TERMINATED:
            if inp.operator is OperatorCommand.RESET:
                self._enter(Mode.IDLE, Trigger.RESET, "reset by operator", t, subj)
        elif mode is Mode.ARRIVED:
            if inp.operator is OperatorCommand.START:
                self._enter(Mode.ACQUIRING, Trigger.START, "operator start", t, subj)
            elif inp.operator is OperatorCommand.RESET:
                self._enter(Mode.IDLE, Trigger.RESET, "reset by operator", t, subj)
            elif inp.operator is OperatorCommand.CANCEL:
                self._enter(Mode.IDLE, Trigger.CANCEL, "cancelled by operator", t, subj)
        return self._output(inp, subj)

    # --------------------------------------------------------------- mode handlers

    def _step_acquiring(self, inp: BehaviourInput, subj: _Subject) -> None:
        t = inp.stamp_s
        if inp.operator is OperatorCommand.CANCEL:
            self._enter(Mode.IDLE, Trigger.CANCEL, "cancelled by operator", t, subj)
        elif inp.reference_captured and subj.seen:
            if self._lagging(subj):
                reason = f"escortee acquired, lagging: gap {subj.gap_m:.1f} m"
                self._enter(Mode.SLOWING, Trigger.ACQUIRED_LAGGING, reason, t, subj)
            else:
                self._enter(Mode.ESCORTING, Trigger.ACQUIRED, "escortee acquired", t, subj)
        elif t >= self._acquire_t0_s + self._cfg.acquire_timeout_s - _EPS_S:
            self._enter(Mode.TERMINATED, Trigger.ACQUIRE_TIMEOUT, "no escortee found", t, subj)

    def _step_moving(self, inp: BehaviourInput, subj: _Subject) -> None:
        t = inp.stamp_s
        until_s = self._lead_off_until_s
        # The watch ends early at the halt's own end (its last prompt's interval, or the
        # loss's timeout): leading off never postpones giving up (module docstring).
        halt_over = until_s is not None and t >= self._halt_end_s(subj) - _EPS_S
        watching = until_s is not None and t < until_s - _EPS_S and not halt_over
        over = until_s is not None and not watching
        if over and not inp.at_goal and inp.operator is not OperatorCommand.CANCEL:
            if self._moving_since_s is None and not self._keeping_up(subj):
                state = f"standing at {subj.gap_m:.1f} m" if subj.seen else "not seen"
                reason = f"escortee did not follow: {state}"
                self._enter(Mode.HALTED, Trigger.NOT_FOLLOWING, reason, t, subj)
                self._maybe_give_up(subj, t)  # the same tick, when the halt is over
                return
            self._lead_off_until_s = None  # they walk: ordinary slowing from here
            self._lead_off_walked_s = t
        if inp.operator is OperatorCommand.CANCEL:
            self._enter(Mode.IDLE, Trigger.CANCEL, "cancelled by operator", t, subj)
        elif inp.at_goal:
            self._enter(Mode.ARRIVED, Trigger.AT_GOAL, "arrived at the goal", t, subj)
        elif not watching and self._held(self._unseen_since_s, self._unseen_grace_s, t):
            self._enter(Mode.HALTED, Trigger.UNSEEN, "subject not seen", t, subj)
        elif self._held_after_grace(self._stop_since_s, t) and not self._keeping_pace(
            subj, inp.linear_mps
        ):
            self._enter(Mode.HALTED, Trigger.STOPPED, "escortee stopped", t, subj)
        elif (
            self._mode is Mode.SLOWING  # a gap past halt_gap_m has already made it slow
            and self._held_after_grace(self._behind_since_s, t)
        ):
            reason = f"escortee left behind: gap {subj.gap_m:.1f} m"
            self._enter(Mode.HALTED, Trigger.LEFT_BEHIND, reason, t, subj)
        elif self._mode is Mode.ESCORTING and subj.seen and self._lagging(subj):
            reason = f"escortee lagging: gap {subj.gap_m:.1f} m"
            self._enter(Mode.SLOWING, Trigger.LAGGING, reason, t, subj)
        elif self._mode is Mode.SLOWING and self._held(
            self._following_since_s, self._exit_hold_s, t
        ):
            reason = f"escortee following: gap {subj.gap_m:.1f} m"
            self._enter(Mode.ESCORTING, Trigger.FOLLOWING, reason, t, subj)

    def _step_halted(self, inp: BehaviourInput, subj: _Subject) -> None:
        cfg, t = self._cfg, inp.stamp_s
        if inp.operator is OperatorCommand.CANCEL:
            self._enter(Mode.IDLE, Trigger.CANCEL, "cancelled by operator", t, subj)
            return
        if inp.at_goal:
            self._enter(Mode.ARRIVED, Trigger.AT_GOAL, "arrived at the goal", t, subj)
            return
        if not self._waiting_to_close_in(subj) and self._held(
            self._moving_since_s, cfg.stop_detection.resume_hold_s, t
        ):
            if self._lagging(subj):
                reason = f"escortee following again, lagging: gap {subj.gap_m:.1f} m"
                self._enter(Mode.SLOWING, Trigger.RESUMED_LAGGING, reason, t, subj)
            else:
                self._enter(Mode.ESCORTING, Trigger.RESUMED, "escortee following again", t, subj)
            return
        if self._halt_unseen and subj.seen and subj.gap_m < cfg.halt_gap_m:
            reason = f"escortee seen again: gap {subj.gap_m:.1f} m"
            if subj.gap_m <= cfg.follow_gap_m:
                self._enter(Mode.ESCORTING, Trigger.REACQUIRED, reason, t, subj)
            else:
                reason += f", leading off at {cfg.lead_off.speed_mps:.2f} m/s"
                self._enter(Mode.SLOWING, Trigger.REACQUIRED_LAGGING, reason, t, subj)
            return
        if self._maybe_give_up(subj, t):
            return
        # Prompt k is due at t0 + d + (k - 1) * interval; a coarse tick says it once.
        since_first_s = t - self._halt_t0_s - self._halt_prompt_delay_s
        if since_first_s >= -_EPS_S:
            due = 1 + math.floor(since_first_s / cfg.prompt.interval_s + _EPS_S)
            due = min(due, cfg.prompt.max_prompts)
            if due > self._prompts_issued:
                self._issue_prompt(subj, t, count=due - self._prompts_issued)
                return  # the prompt first, then a moment for them to answer it
        self._maybe_lead_off(subj, t, inp.linear_mps)

    def _halt_deadlines_s(self, subj: _Subject) -> tuple[float, float]:
        """(the last prompt's interval over, the loss's timeout) of the current halt."""
        cfg = self._cfg
        prompts_deadline_s = self._halt_t0_s + cfg.prompt.max_prompts * cfg.prompt.interval_s
        last_seen_s = self._last_seen_s if self._last_seen_s is not None else self._halt_t0_s
        lost_deadline_s = last_seen_s + cfg.lost_timeout_s if not subj.seen else math.inf
        return prompts_deadline_s, lost_deadline_s

    def _halt_end_s(self, subj: _Subject) -> float:
        return min(self._halt_deadlines_s(subj))

    def _maybe_give_up(self, subj: _Subject, t: float) -> bool:
        """Halted: terminate at the halt's end (module docstring); True when it did."""
        cfg = self._cfg
        prompts_deadline_s, lost_deadline_s = self._halt_deadlines_s(subj)
        if t < min(prompts_deadline_s, lost_deadline_s) - _EPS_S:
            return False
        if lost_deadline_s <= prompts_deadline_s:
            reason = f"subject lost for {cfg.lost_timeout_s:.1f} s"
            self._enter(Mode.TERMINATED, Trigger.LOST_TIMEOUT, reason, t, subj)
        else:
            reason = f"no response after {cfg.prompt.max_prompts} prompts"
            self._enter(Mode.TERMINATED, Trigger.MAX_PROMPTS, reason, t, subj)
        return True

    def _maybe_lead_off(self, subj: _Subject, t: float, linear_mps: float) -> None:
        """Lead off once per prompt, ``lead_off.delay_s`` after it, when the escortee is
        close and not walking away, or unseen but last measured close (module docstring)."""
        cfg, lead = self._cfg, self._cfg.lead_off
        if self._lead_offs >= self._prompts_issued:
            return
        if t < self._last_prompt_s + lead.delay_s - _EPS_S:
            return
        if abs(linear_mps) > AT_REST_MPS:
            return  # still braking: a guide sets off from standing, with them standing
        creep = f"walk {lead.speed_mps:.2f} m/s"
        if subj.seen:
            if subj.gap_m <= cfg.lag_gap_m and subj.gap_rate_mps <= lead.max_gap_rate_mps:
                reason = f"leading off: escortee near ({subj.gap_m:.1f} m), {creep}"
                self._enter(Mode.SLOWING, Trigger.LEAD_OFF, reason, t, subj)
        elif self._expected_gap_m(t) <= lead.blind_gap_m:
            reason = (
                f"leading off: escortee last seen close ({self._expected_gap_m(t):.1f} m), "
                f"out of view, {creep}"
            )
            self._enter(Mode.SLOWING, Trigger.LEAD_OFF_BLIND, reason, t, subj)

    # --------------------------------------------------------------------- helpers

    def _waiting_to_close_in(self, subj: _Subject) -> bool:
        """Halted as left behind, and still beyond the lag gap: walking is not enough to
        resume (the robot would set off, leave them behind again and halt: a loop)."""
        return self._halt_trigger is Trigger.LEFT_BEHIND and subj.gap_m >= self._cfg.lag_gap_m

    def _expected_gap_m(self, t: float) -> float:
        """Where an unseen escortee is expected: the gap last seen, nearer by as far as
        they were closing in then (someone lost walking up to the robot, fast, is close
        behind it by now, below the view); never farther (they may have stopped)."""
        closing_mps = max(-self._last_seen_gap_rate_mps, 0.0)
        since_s = max(t - self._last_seen_tick_s, 0.0)
        return max(self._last_seen_gap_m - closing_mps * since_s, 0.0)

    def _keeping_up(self, subj: _Subject) -> bool:
        """Seen, and the gap growing at under half the lead-off speed: they walk after
        the robot, whatever the action head (still remembering them standing) says."""
        return subj.seen and subj.gap_rate_mps <= 0.5 * self._cfg.lead_off.speed_mps

    def _keeping_pace(self, subj: _Subject, linear_mps: float) -> bool:
        """Seen behind a robot that moves (at least half ``min_creep_speed_mps``), the gap
        growing at under half the robot's speed: they walk after it at more than half its
        pace. Someone who stops lets the gap grow at the robot's speed; a stop the action
        head reports meanwhile (its 2 s window still holding someone else's boxes, after a
        look-alike took the track for a moment) is not what the robot sees."""
        return (
            subj.seen
            and linear_mps >= 0.5 * self._cfg.min_creep_speed_mps
            and subj.gap_rate_mps <= 0.5 * linear_mps
        )

    def _held_after_grace(self, since_s: float | None, t: float) -> bool:
        """A halt condition held ``stop_detection.hold_s``, counted from the end of the
        start grace at the earliest: what was seen during the grace (the escortee's
        reaction time as the robot sets off) does not count towards the hold."""
        if since_s is None:
            return False
        since_s = max(since_s, self._stop_grace_until_s)
        return self._held(since_s, self._cfg.stop_detection.hold_s, t)

    def _stop_pending(self, t: float) -> bool:
        """A stop seen but not yet held ``stop_detection.hold_s`` (after the start grace):
        the robot creeps meanwhile, as a guide slows when the person behind seems to stop,
        so that the halt that confirms it has less speed left to brake away."""
        return self._stop_since_s is not None and t >= self._stop_grace_until_s - _EPS_S

    def _lagging(self, subj: _Subject) -> bool:
        return subj.action is Action.LAGGING or subj.gap_m > self._follow_gap_m

    def _following(self, subj: _Subject) -> bool:
        return subj.action is Action.FOLLOWING and subj.gap_m < self._exit_gap_m

    @staticmethod
    def _held(since_s: float | None, hold_s: float, t: float) -> bool:
        return since_s is not None and t - since_s >= hold_s - _EPS_S

    def _observe(self, subj: _Subject, t: float) -> None:
        """Update the last-measurement time and the "held" timers for this tick."""
        if subj.last_measured_s is not None:
            previous = self._last_seen_s if self._last_seen_s is not None else -math.inf
            self._last_seen_s = max(previous, subj.last_measured_s)
        seen = subj.seen
        if seen:
            self._last_seen_gap_m = subj.gap_m
            rate = subj.gap_rate_mps
            self._last_seen_gap_rate_mps = rate if math.isfinite(rate) else 0.0
            self._last_seen_tick_s = t
            stopped = subj.p_stopping >= self._stop_probability
            moving = subj.p_moving >= self._resume_probability and not stopped
            behind = subj.gap_m >= self._halt_gap_m
            following = self._following(subj)
        else:
            stopped = moving = behind = following = False
        self._stop_since_s = _since(self._stop_since_s, stopped, t)
        self._behind_since_s = _since(self._behind_since_s, behind, t)
        self._unseen_since_s = _since(self._unseen_since_s, not seen, t)
        self._moving_since_s = _since(self._moving_since_s, moving, t)
        self._following_since_s = _since(self._following_since_s, following, t)

    def _issue_prompt(self, subj: _Subject, t: float, count: int = 1) -> None:
        prompt = self._cfg.prompt
        self._tick_prompt = prompt.text if subj.seen else prompt.lost_text
        self._prompts_issued += count
        self._total_prompts += 1
        self._last_prompt_s = t

    def _enter(self, to: Mode, trigger: Trigger, reason: str, t: float, subj: _Subject) -> None:
        """Take a declared transition and run the new mode's entry actions."""
        came_from = self._mode
        if (came_from, to, trigger) not in DECLARED:
            raise UndeclaredTransitionError(
                f"transition {came_from.value} -> {to.value} on {trigger.value!r} is not in "
                "escort_robot.behaviours.transitions.TRANSITIONS"
            )
        transition = Transition(stamp_s=t, from_mode=came_from, to_mode=to, reason=reason)
        self._transitions.append(transition)
        self._tick_transition = transition
        self._mode = to
        self._cause = reason
        logger.debug("%.3f s: %s -> %s (%s)", t, came_from.value, to.value, reason)

        if not (came_from in _MOVING and to in _MOVING):
            # Durations count from the entry into the new mode (see module docstring).
            self._stop_since_s = t if self._stop_since_s is not None else None
            self._behind_since_s = t if self._behind_since_s is not None else None
            self._unseen_since_s = t if self._unseen_since_s is not None else None
            self._moving_since_s = t if self._moving_since_s is not None else None
        leads_off = trigger in (Trigger.LEAD_OFF, Trigger.LEAD_OFF_BLIND)
        if leads_off or trigger is Trigger.REACQUIRED_LAGGING:
            # Creep and watch; the lead-off window is also the stop grace.
            self._lead_off_until_s = t + self._cfg.lead_off.watch_s
            self._stop_grace_until_s = self._lead_off_until_s
            self._lead_offs += 1 if leads_off else 0
        else:
            self._lead_off_until_s = None
        if to in _MOVING and (came_from is Mode.ACQUIRING or trigger is Trigger.REACQUIRED):
            # Setting off with an escortee who stood still (at START, or behind the
            # halted robot): they need a moment to walk, the action window to forget.
            self._stop_grace_until_s = t + self._cfg.stop_detection.start_grace_s
        walked_s, self._lead_off_walked_s = self._lead_off_walked_s, None
        if to is Mode.SLOWING and not leads_off:
            self._lead_off_walked_s = walked_s  # still the lead-off's slowing
        if to is Mode.ACQUIRING:
            self._acquire_t0_s = t
            self._last_seen_s = subj.last_measured_s
            self._last_seen_gap_m = math.nan
            self._last_seen_gap_rate_mps = 0.0
        elif to is Mode.HALTED:
            self._halt_trigger = trigger
            self._halt_unseen = not subj.seen
            # Halting again right after a lead-off judged a success is the lead-off
            # failing late (a standing escortee's noisy gap read as keeping up): the same
            # halt, as not_following is (module docstring).
            late = walked_s is not None and t - walked_s <= self._cfg.lead_off.watch_s + _EPS_S
            if trigger is not Trigger.NOT_FOLLOWING and not late:  # a new halt
                self._halt_t0_s = t
                self._prompts_issued = 0
                self._lead_offs = 0
                self._last_prompt_s = -math.inf
                unseen = trigger is Trigger.UNSEEN
                self._halt_prompt_delay_s = self._cfg.prompt.lost_delay_s if unseen else 0.0
                if self._halt_prompt_delay_s <= 0.0:
                    self._issue_prompt(subj, t)
        elif to is Mode.TERMINATED:
            self._tick_prompt = self._cfg.terminate.announce_text

    # ---------------------------------------------------------------------- output

    def _output(self, inp: BehaviourInput, subj: _Subject) -> Decision:
        cfg, t, mode = self._cfg, inp.stamp_s, self._mode
        target_mps = 0.0
        emergency = disable_driver = False
        if mode is Mode.IDLE:
            reason = f"idle: {self._cause}" if self._cause else "idle"
        elif mode is Mode.ACQUIRING:
            if not inp.reference_captured:
                reason = "acquiring: waiting for the reference"
            else:
                waited_s = t - self._acquire_t0_s
                reason = (
                    f"acquiring: looking for the escortee "
                    f"({waited_s:.1f} of {cfg.acquire_timeout_s:.1f} s)"
                )
        elif mode in _MOVING and self._lead_off_until_s is None and self._stop_pending(t):
            # A guide slows as soon as the person behind seems to stop (_stop_pending).
            target_mps = cfg.min_creep_speed_mps
            reason = f"creeping at {target_mps:.2f} m/s" + self._moving_note(subj, t)
        elif mode is Mode.ESCORTING:
            target_mps = self._cruise_speed_mps
            reason = "cruising" + self._moving_note(subj, t)
        elif mode is Mode.SLOWING and self._lead_off_until_s is not None:
            target_mps = cfg.lead_off.speed_mps
            left_s = max(self._lead_off_until_s - t, 0.0)
            reason = f"leading off: {target_mps:.2f} m/s, watching the escortee"
            reason += f" ({left_s:.1f} s)" if left_s > 0.0 else ""
        elif mode is Mode.SLOWING:
            target_mps = self._slowdown_speed(subj.gap_m)
            if math.isfinite(subj.gap_m):
                reason = f"lagging: gap {subj.gap_m:.1f} m → {target_mps:.2f} m/s"
            else:
                reason = f"lagging: gap unknown → creep {target_mps:.2f} m/s"
            reason += self._moving_note(subj, t)
        elif mode is Mode.HALTED:
            if not subj.seen:
                state = "subject not seen"
            elif self._waiting_to_close_in(subj):
                state = f"waiting for the escortee to close in: gap {subj.gap_m:.1f} m"
            elif self._moving_since_s is not None:
                state = "escortee moving again"
            else:
                state = "escortee stopped"
            reason = f"halted: {state}, prompt {self._prompts_issued}/{cfg.prompt.max_prompts}"
        elif mode is Mode.TERMINATED:
            emergency = disable_driver = True
            reason = f"terminated: {self._cause}"
        elif mode is Mode.ARRIVED:
            reason = "arrived at the goal"
        else:  # FAULT
            emergency = True
            reason = self._cause
        # By position, in the field order: every tick (keywords cost a real-time tick
        # several µs, docs/benchmarks.md "The tick, lighter still").
        return Decision(
            t,  # stamp_s
            mode,
            target_mps,  # target_linear_mps
            reason,
            emergency,
            self._tick_prompt,  # prompt
            self._tick_transition,  # transition
            disable_driver,
        )

    def _moving_note(self, subj: _Subject, t: float) -> str:
        """Why a moving mode has not halted yet, when a halt condition is pending."""
        if self._unseen_since_s is not None:
            return f" (subject not seen for {t - self._unseen_since_s:.2f} s)"
        if self._stop_since_s is not None:
            if self._held_after_grace(self._stop_since_s, t):  # held, yet not halted
                return f" (a stop read for {t - self._stop_since_s:.2f} s, but keeping pace)"
            return f" (escortee may be stopping: {t - self._stop_since_s:.2f} s)"
        return ""


def _since(since_s: float | None, condition: bool, t: float) -> float | None:
    """The start of the current run of ``condition`` (None while it is false)."""
    if not condition:
        return None
    return t if since_s is None else since_s
