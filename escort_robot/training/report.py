"""`train report`: the curves and the table of a set of training runs, for a model card.

Each run folder is what `train detector|reid|action --out DIR` wrote: ``curve.json`` (the
periodic evaluations on dev, with the CPU-minutes spent so far) and, for finished runs,
``report.json`` (the final dev and test figures). The plot puts AP50, ReID precision and
action precision against CPU-minutes, one line per run, so choices (features, learning
rates, schedules) are compared at equal cost.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

# What each task is judged by, in curve.json points and report.json.
METRIC = {
    "detector": ("ap50", "AP50 (dev)"),
    "reid": ("reid_precision_best", "ReID precision (dev, calibrated threshold)"),
    "action": ("action_mean_precision", "action mean precision (dev)"),
}


class ReportError(ValueError):
    """A folder that is not a training run, or one whose files are unreadable."""


@dataclass
class Run:
    name: str
    task: str
    features: list[str]
    steps: int
    points: list[dict[str, Any]]
    report: dict[str, Any] = field(default_factory=dict)
    # A detector continued from another run (--init): that run's CPU-minutes come first.
    start_cpu_min: float = 0.0
    continued_from: str = ""

    @property
    def label(self) -> str:
        if self.features:
            return f"{self.name} ({'+'.join(self.features)})"
        if self.continued_from:
            return f"{self.name} (continues {self.continued_from})"
        return self.name

    def curve(self) -> tuple[list[float], list[float]]:
        key = METRIC[self.task][0]
        pts = [p for p in self.points if isinstance(p.get(key), int | float)]
        xs = [self.start_cpu_min + float(p["cpu_min"]) for p in pts]
        return xs, [float(p[key]) for p in pts]

    def final(self, split: str) -> float | None:
        """The finished run's figure on ``split`` (None: not reported)."""
        r = self.report.get(split)
        if not isinstance(r, dict):
            return None
        key = METRIC[self.task][0]
        if self.task == "reid":
            r = r.get("head", {})
            key = "reid_precision"  # at the threshold stored with the head
        value = r.get(key) if isinstance(r, dict) else None
        return float(value) if isinstance(value, int | float) else None


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ReportError(f"{path}: cannot read ({exc})") from None


def load_run(folder: Path) -> Run:
    curve_path = folder / "curve.json"
    if not curve_path.is_file():
        raise ReportError(f"{folder}: no curve.json (not a `train` output folder)")
    curve = _read_json(curve_path)
    task = curve.get("task") if isinstance(curve, dict) else None
    if task not in METRIC:
        raise ReportError(f"{curve_path}: unknown task {task!r}")
    config = curve.get("config", {})
    features = list(config.get("features", [])) + list(config.get("extras", []))
    if config.get("boxes") == "detected":
        features.append("detected boxes")
    if config.get("wrong_person_cost", 1.0) != 1.0:
        features.append(f"wrong-person cost {config['wrong_person_cost']:g}")
    report = _read_json(folder / "report.json") if (folder / "report.json").is_file() else {}
    start, parent = 0.0, ""
    init = config.get("init") if task == "detector" else None
    if init:
        for candidate in (Path(init), Path(init).parent):
            if (candidate / "curve.json").is_file():
                earlier = load_run(candidate)
                xs, _ = earlier.curve()
                start, parent = (xs[-1] if xs else 0.0), earlier.name
                break
    return Run(
        name=folder.name,
        task=task,
        features=[str(f) for f in features],
        steps=int(config.get("steps", 0)),
        points=list(curve.get("points", [])),
        report=report if isinstance(report, dict) else {},
        start_cpu_min=start,
        continued_from=parent,
    )


def markdown_table(runs: list[Run]) -> str:
    lines = [
        "| run | task | features | steps | CPU-min | best dev | final dev | final test |",
        "|---|---|---|---:|---:|---:|---:|---:|",
    ]
    for r in runs:
        xs, ys = r.curve()

        def fmt(v: float | None) -> str:
            return "–" if v is None else f"{v:.3f}"

        lines.append(
            f"| {r.name} | {r.task} | {'+'.join(r.features) or '–'} | {r.steps} | "
            f"{xs[-1] if xs else 0:.1f} | {fmt(max(ys) if ys else None)} | "
            f"{fmt(r.final('dev'))} | {fmt(r.final('test'))} |"
        )
    return "\n".join(lines) + "\n"


def plot_runs(runs: list[Run], out_png: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = [t for t in METRIC if any(r.task == t for r in runs)]
    fig, axes = plt.subplots(1, len(tasks), figsize=(5.2 * len(tasks), 4.0), squeeze=False)
    for ax, task in zip(axes[0], tasks, strict=True):
        for r in (r for r in runs if r.task == task):
            xs, ys = r.curve()
            ax.plot(xs, ys, marker="o", markersize=3, label=r.label)
        ax.set_title(METRIC[task][1], fontsize=10)
        ax.set_xlabel("CPU-minutes of training (one core)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png
