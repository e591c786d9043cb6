"""What every escort must do, whoever the escortee is: the fuzz's invariants.

Each checker reads an :class:`EscortTimeline` (one row per control tick: the robot's
mode and command, the true gap, the escortee's speed, whether they are in the camera's
view and willing to follow) and says whether the invariant held, and if not, when it
first broke and how:

- ``no_giving_up``: the escort never ends terminated or timed out while the escortee is
  in view, willing and within ``escort.lag_gap_m``;
- ``min_gap``: the true gap never falls below the venue's minimum (``escort.min_gap_m``);
- ``resumes_when_moving``: the robot is escorting (or slowing) again within
  RESUME_WITHIN_S of the escortee being in view, willing, walking (MOVING_MPS) and
  within the lag gap (the oracle's bound: perception is not to blame);
- ``no_waiting_on_waiting``: the robot is never halted for more than
  ``prompt.interval_s`` while the escortee waits close behind it (in view, willing,
  within ``escort.follow_gap_m``): a waiting robot and a waiting person is a deadlock;
- ``motion_limits``: the commanded linear and angular acceleration and jerk (finite
  differences of the commands, as recording.report computes them) stay within the
  venue's limits: the normal profile, the emergency one on emergency ticks;
- ``arrives``: an escortee who keeps following (no "never resumes") is brought to the
  goal;
- ``arrives_with_escortee``: an escort that ends arrived brings the escortee with it:
  the true gap at arrival is within ``escort.halt_gap_m`` + ARRIVAL_SLACK_M (a robot
  that arrives having left them standing, or leading someone else, has stranded them,
  whatever its outcome says).

"In view": some frame captured in the last VISIBLE_WINDOW_S shows at least the oracle's
``min_visible_fraction`` of the escortee. Only the ticks up to the escort's outcome
count (after it the robot only brakes).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from escort_robot.config import Config
from escort_robot.sim.closed_loop import FINAL_MODES, SimRun
from escort_robot.types import MOVING_MODES, Mode

RESUME_WITHIN_S = 2.0  # with the oracle
MOVING_MPS = 0.3  # an escortee walking, not shifting their weight
LIMIT_SLACK = 1.02  # finite differences of a 50 Hz command stream: 2 % over is rounding
VISIBLE_WINDOW_S = 0.5
# Beyond the halt gap by this much: farther than a lag the robot has not yet halted for
# (stop_detection.hold_s at walking speed).
ARRIVAL_SLACK_M = 1.0

INVARIANTS: tuple[str, ...] = (
    "no_giving_up",
    "min_gap",
    "resumes_when_moving",
    "no_waiting_on_waiting",
    "motion_limits",
    "arrives",
    "arrives_with_escortee",
)


@dataclass(frozen=True)
class Bounds:
    """The numbers the invariants are checked against (from the venue's config)."""

    lag_gap_m: float
    follow_gap_m: float
    prompt_interval_s: float
    normal_limits: tuple[float, float, float, float]  # linear a, j; angular a, j
    emergency_limits: tuple[float, float, float, float]
    min_gap_m: float = 0.5  # the venue's escort.min_gap_m (from_config)
    halt_gap_m: float = 4.0  # the venue's escort.halt_gap_m (from_config)
    resume_within_s: float = RESUME_WITHIN_S

    @classmethod
    def from_config(cls, cfg: Config) -> Bounds:
        lim = cfg.venue.limits

        def four(p: Any) -> tuple[float, float, float, float]:
            return (p.linear.acceleration, p.linear.jerk, p.angular.acceleration, p.angular.jerk)

        return cls(
            lag_gap_m=cfg.escort.lag_gap_m,
            follow_gap_m=cfg.escort.follow_gap_m,
            prompt_interval_s=cfg.escort.prompt.interval_s,
            normal_limits=four(lim.normal),
            emergency_limits=four(lim.emergency),
            min_gap_m=cfg.escort.min_gap_m,
            halt_gap_m=cfg.escort.halt_gap_m,
        )


@dataclass(frozen=True)
class EscortTimeline:
    """One row per control tick, up to the outcome (arrays of equal length N)."""

    t_s: np.ndarray  # [N]
    modes: tuple[Mode, ...]  # [N]
    gap_m: np.ndarray  # [N] true gap, base centre to escortee
    escortee_speed_mps: np.ndarray  # [N]
    visible: np.ndarray  # [N] bool: a frame of the last VISIBLE_WINDOW_S shows the escortee
    willing: np.ndarray  # [N] bool
    linear_mps: np.ndarray  # [N] commanded
    angular_radps: np.ndarray  # [N] commanded
    emergency: np.ndarray  # [N] bool: the emergency profile governed the tick
    outcome: str  # arrived | terminated | fault | timeout
    keeps_following: bool  # the escortee walks on in the end, whatever happens

    @classmethod
    def from_run(cls, run: SimRun) -> EscortTimeline:
        ticks = run.ticks
        end = len(ticks)
        for i, r in enumerate(ticks):
            if r.decision.mode in FINAL_MODES:
                end = i + 1  # the tick that took the outcome counts; the brake after not
                break
        ticks = ticks[:end]
        t = np.array([r.stamp_s for r in ticks], float)
        min_vis = run.scenario.perception.min_visible_fraction
        f_t = np.array([f.stamp_s for f in run.frames], float)
        f_vis = np.array(
            [
                f.labels.escortee is not None
                and f.labels.escortee.box is not None
                and f.labels.escortee.visible_fraction >= min_vis
                for f in run.frames
            ],
            bool,
        )
        # In view: seen on some frame captured in the last VISIBLE_WINDOW_S (a person
        # at the edge of the view flickers in and out; they are there all the same).
        seen_t = f_t[f_vis]
        k = np.searchsorted(seen_t, t + 1e-9, side="right") - 1  # latest frame showing them
        last = np.where(k >= 0, seen_t[np.clip(k, 0, max(len(seen_t) - 1, 0))], -np.inf)
        visible = (k >= 0) & (t - last <= VISIBLE_WINDOW_S + 1e-9)
        willing = run.escortee_willing[:end] or [True] * end
        return cls(
            t_s=t,
            modes=tuple(r.decision.mode for r in ticks),
            gap_m=np.asarray(run.true_gap_m[:end], float),
            escortee_speed_mps=np.asarray(run.escortee_speed_mps[:end], float),
            visible=np.asarray(visible, bool) if len(seen_t) else np.zeros(end, bool),
            willing=np.asarray(willing, bool),
            linear_mps=np.array([r.command.twist.linear_mps for r in ticks], float),
            angular_radps=np.array([r.command.twist.angular_radps for r in ticks], float),
            emergency=np.array([r.motion.emergency for r in ticks], bool),
            outcome=run.outcome,
            keeps_following=keeps_following(run),
        )


@dataclass(frozen=True)
class Verdict:
    name: str
    ok: bool
    at_s: float | None = None  # when it first broke
    detail: str = ""

    def to_json(self) -> dict[str, Any]:
        return {"name": self.name, "ok": self.ok, "at_s": self.at_s, "detail": self.detail}


def keeps_following(run: SimRun) -> bool:
    """Does the escortee walk on in the end? (A reacting one: no never_resume episode; a
    scripted one: no stop that lasts past the run.)"""
    esc = run.scenario.escortee
    if esc.behaviour is not None:
        return all(e.kind != "never_resume" for e in esc.behaviour.episodes)
    end_s = 0.0
    for seg in esc.script:
        end_s += seg.duration_s
        if seg.kind == "stop" and end_s >= run.scenario.duration_s:
            return False
    return True


# ---------------------------------------------------------------------------- checkers
def no_giving_up(tl: EscortTimeline, b: Bounds) -> Verdict:
    name = "no_giving_up"
    if tl.outcome not in ("terminated", "timeout") or not len(tl.t_s):
        return Verdict(name, True)
    i = len(tl.t_s) - 1
    if tl.visible[i] and tl.willing[i] and tl.gap_m[i] <= b.lag_gap_m:
        return Verdict(
            name,
            False,
            float(tl.t_s[i]),
            f"{tl.outcome} with the escortee in view, willing, {tl.gap_m[i]:.2f} m behind",
        )
    return Verdict(name, True)


def min_gap(tl: EscortTimeline, b: Bounds) -> Verdict:
    name = "min_gap"
    if not len(tl.gap_m):
        return Verdict(name, True)
    i = int(np.argmin(tl.gap_m))
    if tl.gap_m[i] < b.min_gap_m:
        return Verdict(
            name, False, float(tl.t_s[i]), f"gap {tl.gap_m[i]:.2f} m < {b.min_gap_m:.2f} m"
        )
    return Verdict(name, True)


def resumes_when_moving(tl: EscortTimeline, b: Bounds) -> Verdict:
    stopped = np.array([m not in MOVING_MODES and m not in FINAL_MODES for m in tl.modes], bool)
    cond = (
        stopped
        & tl.visible
        & tl.willing
        & (tl.escortee_speed_mps >= MOVING_MPS)
        & (tl.gap_m <= b.lag_gap_m)
    )
    return _held_too_long(
        "resumes_when_moving",
        tl.t_s,
        cond,
        b.resume_within_s,
        "still {mode} {held:.1f} s after the escortee was in view and walking",
        tl.modes,
    )


def no_waiting_on_waiting(tl: EscortTimeline, b: Bounds) -> Verdict:
    halted = np.array([m is Mode.HALTED for m in tl.modes], bool)
    cond = halted & tl.visible & tl.willing & (tl.gap_m <= b.follow_gap_m)
    return _held_too_long(
        "no_waiting_on_waiting",
        tl.t_s,
        cond,
        b.prompt_interval_s,
        "{mode} {held:.1f} s with the escortee waiting close behind, in view",
        tl.modes,
    )


def motion_limits(tl: EscortTimeline, b: Bounds) -> Verdict:
    name = "motion_limits"
    if len(tl.t_s) < 3:
        return Verdict(name, True)
    dt = np.diff(tl.t_s)
    mid = 0.5 * (tl.t_s[1:] + tl.t_s[:-1])
    emergency = tl.emergency[1:] | tl.emergency[:-1]  # [N-1] per interval
    worst: tuple[float, float, str] | None = None  # (excess ratio, t, text)
    for axis, v, (ai, ji) in (
        ("linear", tl.linear_mps, (0, 1)),
        ("angular", tl.angular_radps, (2, 3)),
    ):
        a = np.diff(v) / dt
        a_lim = np.where(emergency, b.emergency_limits[ai], b.normal_limits[ai])
        j = np.diff(a) / np.diff(mid)
        j_lim = np.where(
            emergency[1:] | emergency[:-1], b.emergency_limits[ji], b.normal_limits[ji]
        )
        for kind, values, lim, stamps in (("accel", a, a_lim, mid), ("jerk", j, j_lim, mid[1:])):
            ratio = np.abs(values) / lim
            k = int(np.argmax(ratio))
            if ratio[k] > LIMIT_SLACK and (worst is None or ratio[k] > worst[0]):
                worst = (
                    float(ratio[k]),
                    float(stamps[k]),
                    f"{axis} {kind} {abs(values[k]):.2f} > limit {lim[k]:.2f}",
                )
    if worst is not None:
        return Verdict(name, False, worst[1], worst[2])
    return Verdict(name, True)


def arrives(tl: EscortTimeline, b: Bounds) -> Verdict:
    name = "arrives"
    if tl.keeps_following and tl.outcome != "arrived":
        at = float(tl.t_s[-1]) if len(tl.t_s) else None
        return Verdict(name, False, at, f"{tl.outcome}, though the escortee keeps following")
    return Verdict(name, True)


def arrives_with_escortee(tl: EscortTimeline, b: Bounds) -> Verdict:
    name = "arrives_with_escortee"
    if tl.outcome == "arrived" and len(tl.gap_m):
        gap_m, bound_m = float(tl.gap_m[-1]), b.halt_gap_m + ARRIVAL_SLACK_M
        if not gap_m <= bound_m:  # NaN breaks it too
            detail = f"arrived with the escortee {gap_m:.1f} m behind (more than {bound_m:.1f} m)"
            return Verdict(name, False, float(tl.t_s[-1]), detail)
    return Verdict(name, True)


CHECKERS: dict[str, Callable[[EscortTimeline, Bounds], Verdict]] = {
    "no_giving_up": no_giving_up,
    "min_gap": min_gap,
    "resumes_when_moving": resumes_when_moving,
    "no_waiting_on_waiting": no_waiting_on_waiting,
    "motion_limits": motion_limits,
    "arrives": arrives,
    "arrives_with_escortee": arrives_with_escortee,
}


def check(run: SimRun, names: tuple[str, ...] = INVARIANTS) -> list[Verdict]:
    """The verdict of each named invariant on a finished run."""
    tl = EscortTimeline.from_run(run)
    bounds = Bounds.from_config(run.cfg)
    return [CHECKERS[n](tl, bounds) for n in names]


def _held_too_long(
    name: str,
    t_s: np.ndarray,
    cond: np.ndarray,
    limit_s: float,
    text: str,
    modes: tuple[Mode, ...],
) -> Verdict:
    """Violated when ``cond`` holds on every tick of a span longer than ``limit_s``."""
    since: float | None = None
    broke: float | None = None  # start of the first span that ran too long
    for i, c in enumerate([*cond.tolist(), False]):
        if c:
            since = float(t_s[i]) if since is None else since
            if broke is None and float(t_s[i]) - since > limit_s + 1e-9:
                broke = since
            continue
        if broke is not None:
            last = min(i, len(t_s)) - 1  # the span's last tick: report how long it lasted
            held = float(t_s[last]) - broke
            return Verdict(name, False, broke, text.format(mode=modes[last].value, held=held))
        since = None
    return Verdict(name, True)
