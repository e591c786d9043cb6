"""The timeline plot and summary of a run: one path for recordings, sim and demo.

:class:`Timeline` is the columnar form (numpy arrays, one row per tick) built from
TickRecords; :func:`plot_timeline` draws it (mode band, gap, speeds, action
probabilities against time) and :func:`summarize` condenses it, with the run's
transitions, prompts and faults, into a JSON-ready dict.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from escort_robot.types import ACTION_NAMES, Mode, Transition

if TYPE_CHECKING:
    from escort_robot.recording.reader import Recording
    from escort_robot.records import TickRecord

MODE_COLOURS: dict[Mode, str] = {
    Mode.IDLE: "#bdbdbd",
    Mode.ACQUIRING: "#9ecae1",
    Mode.ESCORTING: "#74c476",
    Mode.SLOWING: "#fdd0a2",
    Mode.HALTED: "#fd8d3c",
    Mode.TERMINATED: "#de2d26",
    Mode.ARRIVED: "#6baed6",
    Mode.FAULT: "#756bb1",
}


@dataclass(frozen=True)
class Timeline:
    """One row per tick. NaN where a tick had no value (no estimate, no odometry)."""

    t_s: np.ndarray  # [N] tick stamps
    gap_m: np.ndarray  # [N] tracker's gap; NaN where no estimate or escortee unseen
    commanded_mps: np.ndarray  # [N] linear speed sent to the base
    measured_mps: np.ndarray  # [N] linear speed from odometry
    target_mps: np.ndarray  # [N] the behaviours' target before jerk limiting
    probs: np.ndarray  # [N, 3] smoothed (following, lagging, stopping); NaN rows: none
    modes: tuple[Mode, ...]  # [N]
    true_gap_m: np.ndarray | None = None  # [N] simulator ground truth, when known

    @classmethod
    def from_ticks(
        cls, ticks: Sequence[TickRecord], true_gap_m: Sequence[float] | None = None
    ) -> Timeline:
        n = len(ticks)
        nan = math.nan
        probs = np.full((n, 3), nan)
        gap = np.full(n, nan)
        for i, r in enumerate(ticks):
            est = r.estimate
            if est is not None:
                probs[i] = est.action_probs
                if est.seen:
                    gap[i] = est.gap_m
        true_gap = None
        if true_gap_m is not None:
            if len(true_gap_m) != n:
                raise ValueError(f"true_gap_m has {len(true_gap_m)} values for {n} ticks")
            true_gap = np.asarray(true_gap_m, dtype=float)
        return cls(
            t_s=np.array([r.stamp_s for r in ticks], dtype=float),
            gap_m=gap,
            commanded_mps=np.array([r.command.twist.linear_mps for r in ticks], dtype=float),
            measured_mps=np.array(
                [r.odometry.linear_mps if r.odometry else nan for r in ticks], dtype=float
            ),
            target_mps=np.array([r.decision.target_linear_mps for r in ticks], dtype=float),
            probs=probs,
            modes=tuple(r.decision.mode for r in ticks),
            true_gap_m=true_gap,
        )

    def __len__(self) -> int:
        return len(self.t_s)

    def mode_spans(self) -> list[tuple[Mode, float, float]]:
        """(mode, start_s, end_s) runs; each ends where the next starts (or one tick on)."""
        spans: list[tuple[Mode, float, float]] = []
        if not len(self):
            return spans
        dt = float(np.median(np.diff(self.t_s))) if len(self) > 1 else 0.0
        start = 0
        for i in range(1, len(self) + 1):
            if i == len(self) or self.modes[i] is not self.modes[start]:
                end = float(self.t_s[i]) if i < len(self) else float(self.t_s[-1]) + dt
                spans.append((self.modes[start], float(self.t_s[start]), end))
                start = i
        return spans

    def accel_jerk(self) -> tuple[np.ndarray, np.ndarray]:
        """Finite differences of the commanded speed: a [N-1] (m/s^2), j [N-2] (m/s^3).

        a_i = (v_{i+1} - v_i) / (t_{i+1} - t_i), placed at the interval midpoints;
        j_i = (a_{i+1} - a_i) / (mid_{i+1} - mid_i).
        """
        if len(self) < 2:
            return np.zeros(0), np.zeros(0)
        dt = np.diff(self.t_s)
        a = np.diff(self.commanded_mps) / dt
        mid = 0.5 * (self.t_s[1:] + self.t_s[:-1])
        j = np.diff(a) / np.diff(mid) if len(a) > 1 else np.zeros(0)
        return a, j


def plot_timeline(
    timeline: Timeline,
    out_png: str | Path,
    *,
    title: str = "",
    follow_gap_m: float | None = None,
    lag_gap_m: float | None = None,
    marked: Sequence[tuple[float, float]] = (),
) -> Path:
    """Mode band, gap, speeds and action probabilities against time, to ``out_png``.
    ``marked``: (start_s, end_s) spans shaded on the gap plot as "wrong person" (the
    simulator's episodes of someone else accepted as the escortee)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(
        4,
        1,
        figsize=(11, 8),
        sharex=True,
        gridspec_kw={"height_ratios": [0.35, 1, 1, 1]},
        constrained_layout=True,
    )
    band, ax_gap, ax_speed, ax_probs = axes
    t = timeline.t_s
    spans = timeline.mode_spans()
    for mode, start, end in spans:
        band.axvspan(start, end, color=MODE_COLOURS[mode], linewidth=0)
        for ax in axes[1:]:
            ax.axvspan(start, end, color=MODE_COLOURS[mode], alpha=0.12, linewidth=0)
    band.set_yticks([])
    band.set_ylabel("mode")
    visited = list(dict.fromkeys(m for m, _, _ in spans))
    band.legend(
        handles=[Patch(color=MODE_COLOURS[m], label=m.value) for m in visited],
        loc="upper left",
        bbox_to_anchor=(1.0, 1.0),
        fontsize=8,
    )
    if title:
        band.set_title(title)

    ax_gap.plot(t, timeline.gap_m, label="tracked gap", color="#08519c")
    if timeline.true_gap_m is not None:
        ax_gap.plot(t, timeline.true_gap_m, label="true gap", color="black", lw=0.8, ls="--")
    for value, name in ((follow_gap_m, "follow gap"), (lag_gap_m, "lag gap")):
        if value is not None:
            ax_gap.axhline(value, color="grey", lw=0.8, ls=":", label=name)
    for k, (start, end) in enumerate(marked):
        # At least 0.15 s wide: a one-frame episode would not show at this scale.
        label = "wrong person" if k == 0 else None
        ax_gap.axvspan(
            start, max(end, start + 0.15), color="#e7298a", alpha=0.45, lw=0, label=label
        )
    ax_gap.set_ylabel("gap (m)")
    ax_gap.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8)

    ax_speed.plot(t, timeline.target_mps, label="target", color="grey", lw=0.8, ls="--")
    ax_speed.plot(t, timeline.commanded_mps, label="commanded", color="#a50f15")
    ax_speed.plot(t, timeline.measured_mps, label="measured", color="#fb6a4a", lw=0.8)
    ax_speed.set_ylabel("speed (m/s)")
    ax_speed.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8)

    for k, (name, colour) in enumerate(
        zip(ACTION_NAMES, ("#31a354", "#fd8d3c", "#de2d26"), strict=True)
    ):
        ax_probs.plot(t, timeline.probs[:, k], label=f"P({name})", color=colour)
    ax_probs.set_ylim(-0.02, 1.02)
    ax_probs.set_ylabel("action probability")
    ax_probs.set_xlabel("time (s)")
    ax_probs.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8)

    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def _max_abs(values: np.ndarray) -> float:
    v = np.abs(values[np.isfinite(values)])
    return float(v.max()) if len(v) else 0.0


def _finite_stats(values: np.ndarray) -> dict[str, float] | None:
    v = values[np.isfinite(values)]
    if not len(v):
        return None
    return {"min": float(v.min()), "max": float(v.max()), "mean": float(v.mean())}


def summarize(
    ticks: Sequence[TickRecord],
    *,
    timeline: Timeline | None = None,
    extra_faults: Sequence[Any] = (),
) -> dict[str, Any]:
    """Duration, modes, transitions, prompts, faults, gap range, peak |accel| and |jerk|."""
    tl = timeline or Timeline.from_ticks(ticks)
    transitions: list[Transition] = [r.decision.transition for r in ticks if r.decision.transition]
    time_in_mode: dict[str, float] = {}
    for mode, start, end in tl.mode_spans():
        time_in_mode[mode.value] = time_in_mode.get(mode.value, 0.0) + (end - start)
    a, j = tl.accel_jerk()
    faults = [f for r in ticks for f in r.faults] + list(extra_faults)
    distance_m = 0.0
    odoms = [r.odometry for r in ticks if r.odometry is not None]
    for p, q in itertools.pairwise(odoms):
        distance_m += math.hypot(q.x_m - p.x_m, q.y_m - p.y_m)
    return {
        "duration_s": float(tl.t_s[-1] - tl.t_s[0]) if len(tl) else 0.0,
        "ticks": len(tl),
        "modes_visited": list(dict.fromkeys(m.value for m in tl.modes)),
        "final_mode": tl.modes[-1].value if len(tl) else None,
        "time_in_mode_s": time_in_mode,
        "transitions": [
            {
                "stamp_s": t.stamp_s,
                "from": t.from_mode.value,
                "to": t.to_mode.value,
                "reason": t.reason,
            }
            for t in transitions
        ],
        "prompts": [
            {"stamp_s": r.stamp_s, "text": r.decision.prompt} for r in ticks if r.decision.prompt
        ],
        "faults": [
            {"stamp_s": f.stamp_s, "source": f.source, "message": f.message} for f in faults
        ],
        "gap_m": _finite_stats(tl.gap_m),
        "true_gap_m": None if tl.true_gap_m is None else _finite_stats(tl.true_gap_m),
        "max_commanded_mps": _max_abs(tl.commanded_mps),
        "max_abs_accel_mps2": _max_abs(a),
        "max_abs_jerk_mps3": _max_abs(j),
        "distance_m": distance_m,
        "observations": sum(1 for r in ticks if r.observation is not None),
        "observations_rejected": sum(
            1
            for r in ticks
            if r.observation is not None and r.observation.subject is not None and not r.accepted
        ),
    }


def write_report(
    ticks: Sequence[TickRecord],
    out_dir: str | Path,
    *,
    title: str = "",
    true_gap_m: Sequence[float] | None = None,
    follow_gap_m: float | None = None,
    lag_gap_m: float | None = None,
    extra: dict[str, Any] | None = None,
    extra_faults: Sequence[Any] = (),
) -> dict[str, Any]:
    """timeline.png and summary.json in ``out_dir``; returns the summary."""
    if not ticks:
        raise ValueError("no ticks to report on")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tl = Timeline.from_ticks(ticks, true_gap_m)
    plot_timeline(
        tl, out / "timeline.png", title=title, follow_gap_m=follow_gap_m, lag_gap_m=lag_gap_m
    )
    summary = summarize(ticks, timeline=tl, extra_faults=extra_faults)
    if extra:
        summary.update(extra)
    (out / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n")
    return summary


def report_recording(rec: Recording, out_dir: str | Path) -> dict[str, Any]:
    """The report of a recording: the run's own thresholds on the gap plot."""
    cfg = rec.config
    extra: dict[str, Any] = {
        "recording": str(rec.path),
        "truncated": rec.truncated,
        "frames": len(rec.frames),
        "events": [{"stamp_s": e.stamp_s, "kind": e.kind, "text": e.text} for e in rec.events],
    }
    return write_report(
        rec.ticks,
        out_dir,
        title=rec.path.name,
        follow_gap_m=cfg.escort.follow_gap_m if cfg else None,
        lag_gap_m=cfg.escort.lag_gap_m if cfg else None,
        extra=extra,
        extra_faults=rec.reported_faults,
    )
