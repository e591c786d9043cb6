"""`train report`: a model card's curves and table from training output folders."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from escort_robot.cli import main


def _run(folder: Path, task: str, points: list[dict[str, float]], **extra: object) -> Path:
    folder.mkdir(parents=True)
    config = {"steps": 100, **extra}
    (folder / "curve.json").write_text(
        json.dumps({"task": task, "config": config, "points": points})
    )
    return folder


def test_report_draws_the_curves_and_tabulates_the_final_figures(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    det = _run(
        tmp_path / "det_a",
        "detector",
        [{"step": 50, "cpu_min": 1.0, "ap50": 0.4}, {"step": 100, "cpu_min": 2.0, "ap50": 0.6}],
    )
    longer = _run(
        tmp_path / "det_b",
        "detector",
        [{"step": 100, "cpu_min": 3.0, "ap50": 0.7}],
        init=str(det / "best"),
    )
    reid = _run(
        tmp_path / "reid_c",
        "reid",
        [{"step": 100, "cpu_min": 0.1, "reid_precision_best": 0.93}],
        features=["colour"],
    )
    (reid / "report.json").write_text(
        json.dumps(
            {
                "dev": {"head": {"reid_precision_best": 0.95, "reid_precision": 0.931}},
                "test": {"head": {}},
            }
        )
    )
    out = tmp_path / "card"
    assert main(["train", "report", str(det), str(longer), str(reid), "--out", str(out)]) == 0
    table = capsys.readouterr().out
    assert (out / "training-curves.png").stat().st_size > 10_000
    assert (out / "training-curves.md").read_text() in table
    rows = {line.split("|")[1].strip(): line for line in table.splitlines() if "|" in line}
    assert "0.600" in rows["det_a"]
    # det_b continued det_a: its 3 CPU-minutes come after det_a's 2.
    assert "| 5.0 |" in rows["det_b"]
    # The final figure is the one at the threshold stored with the head.
    assert "colour" in rows["reid_c"] and "0.931" in rows["reid_c"] and "–" in rows["reid_c"]
    assert "0.950" not in rows["reid_c"]


def test_report_names_a_folder_that_is_not_a_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["train", "report", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    assert "no curve.json" in capsys.readouterr().err
