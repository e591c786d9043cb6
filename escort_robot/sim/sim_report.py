"""What a simulated escort did, and whether it met the scenario's expectations.

``summary.json`` fields (besides those of :func:`escort_robot.recording.report.summarize`:
duration, modes visited, transitions with reasons, prompts, faults, gap statistics,
peak |acceleration| and |jerk|):

- ``scenario``, ``venue``: what ran;
- ``outcome``: arrived | terminated | fault | timeout;
- ``expectations_met`` and ``failed_expectations`` (each: name, expected, actual);
- ``events``: one entry per scripted event with its latency in seconds (null: never):
  ``stop`` (stop onset → robot commanded below 0.05 m/s in halt-and-prompt),
  ``lag`` (lag onset → target speed reduced), ``reappear`` (escortee visible again
  after an absence that halted the robot → escorting again);
- ``identity_switches``: observations of someone else the controller accepted as its
  escortee until the outcome (the ticks after it only show the brake and steer nothing;
  ``perception_identity_errors``: frames where perception chose someone else, whole run);
- ``wrong_person_episodes``: those observations grouped in time, each with start_s,
  end_s, observations, people and kinds (observations per box owner and per kind of
  box: look-alike, passer-by, nobody's box), person_range_m, escortee_visible,
  escortee_range_m and reid_distance as [min, max] (``escort_robot.sim.wrong_person``);
- ``min_gap_m`` / ``max_gap_m``: true gap between base centre and escortee;
- ``state_timeline``: [{t_s, mode, reason}] at every transition.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from escort_robot.recording.report import Timeline, plot_timeline, summarize
from escort_robot.sim.closed_loop import SimRun
from escort_robot.sim.invariants import check as check_invariants
from escort_robot.sim.wrong_person import episodes, wrong_observations
from escort_robot.types import MOVING_MODES, Mode

HALTED_MPS = 0.05


def _first(run: SimRun, after_s: float, pred: Any) -> float | None:
    for r in run.ticks:
        if r.stamp_s >= after_s and pred(r):
            return r.stamp_s
    return None


def events(run: SimRun) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    cruise = run.cfg.escort.cruise_speed_mps
    for kind, start in run.script_starts_s:
        if kind == "stop":
            done = _first(
                run,
                start,
                lambda r: (
                    r.decision.mode is Mode.HALTED and abs(r.command.twist.linear_mps) < HALTED_MPS
                ),
            )
            out.append(_event("stop", start, done))
        elif kind == "lag":
            done = _first(run, start, lambda r: r.decision.target_linear_mps < 0.95 * cruise)
            out.append(_event("lag", start, done))
    # Reappearance after an absence that halted the robot.
    min_vis = run.scenario.perception.min_visible_fraction
    visible = [
        f.labels.escortee is not None
        and f.labels.escortee.box is not None
        and f.labels.escortee.visible_fraction >= min_vis
        for f in run.frames
    ]
    for i in range(1, len(visible)):
        if visible[i] and not visible[i - 1]:
            t = run.frames[i].stamp_s
            halted = [r for r in run.ticks if r.stamp_s <= t and r.decision.mode is Mode.HALTED]
            if not halted or halted[-1].stamp_s < t - 0.1:
                continue  # the robot was not waiting for them
            done = _first(run, t, lambda r: r.decision.mode in MOVING_MODES)
            out.append(_event("reappear", t, done))
    return out


def _event(kind: str, start: float, done: float | None) -> dict[str, Any]:
    return {
        "event": kind,
        "onset_s": start,
        "done_s": done,
        "latency_s": None if done is None else done - start,
    }


def perception_identity_errors(run: SimRun) -> int:
    """Frames on which perception chose someone other than the escortee."""
    return sum(
        1
        for f in run.frames
        if f.observation.subject is not None
        and f.observation.subject.identity != run.escortee_identity
    )


def check_expectations(run: SimRun, summary: dict[str, Any]) -> list[dict[str, Any]]:
    exp = run.scenario.expect
    failed: list[dict[str, Any]] = []

    def fail(name: str, expected: Any, actual: Any) -> None:
        failed.append({"name": name, "expected": expected, "actual": actual})

    if exp.outcome is not None and summary["outcome"] != exp.outcome:
        fail("outcome", exp.outcome, summary["outcome"])
    missing = [m for m in exp.modes_visited if m not in summary["modes_visited"]]
    if missing:
        fail("modes_visited", list(exp.modes_visited), summary["modes_visited"])
    for kind, bound in (
        ("stop", exp.max_halt_latency_s),
        ("lag", exp.max_slowdown_latency_s),
        ("reappear", exp.max_reacquire_latency_s),
    ):
        if bound is None:
            continue
        evs = [e for e in summary["events"] if e["event"] == kind]
        if not evs:
            fail(f"{kind} event", f"at least one, latency <= {bound} s", "none happened")
        for e in evs:
            if e["latency_s"] is None or e["latency_s"] > bound:
                fail(
                    f"{kind} latency (onset {e['onset_s']:.2f} s)", f"<= {bound} s", e["latency_s"]
                )
    if (
        exp.max_identity_switches is not None
        and summary["identity_switches"] > exp.max_identity_switches
    ):
        fail("identity_switches", f"<= {exp.max_identity_switches}", summary["identity_switches"])
    if exp.min_gap_m is not None and summary["min_gap_m"] < exp.min_gap_m:
        fail("min_gap_m", f">= {exp.min_gap_m}", summary["min_gap_m"])
    n_prompts = len(run.prompts)
    if exp.prompts_min is not None and n_prompts < exp.prompts_min:
        fail("prompts", f">= {exp.prompts_min}", n_prompts)
    if exp.prompts_max is not None and n_prompts > exp.prompts_max:
        fail("prompts", f"<= {exp.prompts_max}", n_prompts)
    if exp.invariants:
        for v in check_invariants(run, exp.invariants):
            if not v.ok:
                at = "" if v.at_s is None else f" (from {v.at_s:.2f} s)"
                fail(f"invariant {v.name}", "holds", f"{v.detail}{at}")
    return failed


def gap_error(run: SimRun) -> dict[str, float | int]:
    """The tracked gap minus the true one over the ticks the escortee was seen: how well
    the range from boxes is calibrated (``tracking.range_offset_m``, person height)."""
    err = np.asarray(
        [
            r.estimate.gap_m - true_gap
            for r, true_gap in zip(run.ticks, run.true_gap_m, strict=False)
            if r.estimate is not None and r.estimate.seen
        ],
        dtype=float,
    )
    if not len(err):
        return {"ticks": 0, "median": math.nan, "p95_abs": math.nan}
    return {
        "ticks": len(err),
        "median": float(np.median(err)),
        "p95_abs": float(np.percentile(np.abs(err), 95)),
    }


def sim_summary(run: SimRun) -> dict[str, Any]:
    timeline = Timeline.from_ticks(run.ticks, true_gap_m=run.true_gap_m)
    summary = summarize(run.ticks, timeline=timeline)
    gaps = np.asarray(run.true_gap_m, dtype=float)
    wrong = wrong_observations(run)  # observations of someone else accepted as the escortee
    summary.update(
        {
            "scenario": run.scenario.name,
            "venue": run.cfg.venue.name,
            "outcome": run.outcome,
            "events": events(run),
            "identity_switches": len(wrong),
            "perception_identity_errors": perception_identity_errors(run),
            "wrong_person_episodes": [e.to_json() for e in episodes(wrong)],
            "frames": len(run.frames),
            "min_gap_m": float(gaps.min()) if len(gaps) else math.nan,
            "max_gap_m": float(gaps.max()) if len(gaps) else math.nan,
            "gap_error_m": gap_error(run),
            "prompts_issued": len(run.prompts),
            "state_timeline": [
                {"t_s": r.stamp_s, "mode": r.decision.mode.value, "reason": r.decision.reason}
                for r in run.ticks
                if r.decision.transition is not None
            ],
        }
    )
    failed = check_expectations(run, summary)
    summary["expectations_met"] = not failed
    summary["failed_expectations"] = failed
    return summary


def write_outputs(run: SimRun, out_dir: Path) -> dict[str, Any]:
    """summary.json, commands.csv and timeline.png in ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = sim_summary(run)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2, default=json_default))
    with (out_dir / "commands.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "linear_mps", "angular_radps", "mode"])
        for r in run.ticks:
            tw = r.command.twist
            w.writerow(
                [
                    f"{r.stamp_s:.3f}",
                    f"{tw.linear_mps:.6f}",
                    f"{tw.angular_radps:.6f}",
                    r.command.mode.value,
                ]
            )
    timeline = Timeline.from_ticks(run.ticks, true_gap_m=run.true_gap_m)
    plot_timeline(
        timeline,
        out_dir / "timeline.png",
        title=f"{run.scenario.name} ({run.cfg.venue.name}): {run.outcome}",
        follow_gap_m=run.cfg.escort.follow_gap_m,
        lag_gap_m=run.cfg.escort.lag_gap_m,
        marked=[(e["start_s"], e["end_s"]) for e in summary["wrong_person_episodes"]],
    )
    return summary


def shown(value: Any) -> Any:
    """A measured value as printed: floats to 2 decimals (4.4399999999999995 -> 4.44)."""
    return f"{value:.2f}" if isinstance(value, float) else value


def failed_text(failed: dict[str, Any]) -> str:
    """One failed expectation of a summary's ``failed_expectations``, as printed."""
    return f"{failed['name']}: expected {failed['expected']}, got {shown(failed['actual'])}"


def json_default(value: Any) -> Any:
    """``json.dumps(default=...)`` for summaries: non-finite floats as null, numpy
    scalars as numbers."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, np.floating | np.integer):
        return value.item()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")
