"""Comparing two sweeps seed by seed: a change or chance (`sim --seeds ... --baseline`)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from escort_robot.cli import main
from escort_robot.sim.compare import (
    CompareError,
    compare,
    format_comparison,
    load_sweep,
    signed_rank,
)


def sweep_of(
    wrong: list[int | None], met: list[bool] | None = None, seed0: int = 1, scenario: str = "demo"
) -> dict[str, Any]:
    met = met if met is not None else [w == 0 for w in wrong]
    runs = [
        {"seed": seed0 + i, "expectations_met": m, "identity_switches": w}
        for i, (w, m) in enumerate(zip(wrong, met, strict=True))
    ]
    return {"scenario": scenario, "runs": runs}


def test_a_shift_over_many_seeds_is_a_change_and_one_lucky_run_is_not() -> None:
    before = sweep_of([28, 3, 9, 171, 9, 5, 3, 7, 12, 4])
    after = sweep_of([2, 0, 1, 11, 0, 0, 1, 0, 3, 0])
    result = compare(before, after)
    assert result["wrong_person"]["p"] < 0.05 and result["wrong_person"]["fewer"] == 10
    assert result["met"]["gained"] == 5 and result["met"]["lost"] == 0
    lines = format_comparison(result)
    assert "wrong-person observations: 251 -> 18 (fewer in 10 runs, more in 0 runs" in lines[-1]
    assert lines[-1].endswith(": better")
    # Two of eight met against one of eight: one run lost, which chance gives as often.
    a = sweep_of([28, 3, 9, 171, 9, 0, 3, 0])
    b = sweep_of([34, 4, 5, 177, 9, 0, 3, 36])
    lines = format_comparison(compare(a, b))
    assert lines[8].startswith("expectations met: 2 -> 1 of 8 paired runs (0 gained, 1 lost")
    assert all("no evidence of a change" in line for line in lines[8:10])
    assert lines[7] == "  seed    8:     met -> NOT met wrong-person    0 -> 36"


def test_latencies_are_compared_per_event_kind_and_never_handled_ones_counted() -> None:
    before, after = sweep_of([0] * 8), sweep_of([0] * 8)
    for i, (a, b) in enumerate(zip(before["runs"], after["runs"], strict=True)):
        a["worst_latency_s"] = {"stop": 3.0 + 0.1 * i}
        b["worst_latency_s"] = {"stop": 2.5 + 0.1 * i, "reappear": 1.0}
    after["runs"][7]["worst_latency_s"]["stop"] = None  # that stop was never handled
    result = compare(before, after)
    stop = result["latency_s"]["stop"]
    assert stop["runs"] == 7 and stop["shorter"] == 7 and stop["p"] < 0.05
    assert stop["never_handled"] == [0, 1]
    assert result["latency_s"]["reappear"]["runs"] == 0  # only in one sweep: not paired
    lines = format_comparison(result)
    assert lines[-1] == (
        "stop latency, worst per run: median 3.30 -> 2.80 s over 7 runs (shorter in 7 runs, "
        "longer in 0 runs; Wilcoxon p = 0.02): better; never handled in 0 -> 1 runs"
    )


def test_the_direction_follows_the_ranks_not_the_count_of_runs() -> None:
    # Two small rises, eight large falls, and the reverse.
    assert signed_rank([1, 2, -30, -40, -50, -60, -70, -80, -90, -99])["direction"] == -1
    assert signed_rank([-1, -2, 30, 40, 50, 60, 70, 80, 90, 99])["direction"] == 1
    assert signed_rank([0, 0]) == {"p": None, "direction": 0}
    result = compare(sweep_of([50, 60, 0, 0]), sweep_of([0, 0, 1, 1]))
    assert result["wrong_person"]["fewer"] == 2 == result["wrong_person"]["more"]
    assert result["wrong_person"]["direction"] == -1


def test_only_shared_finished_seeds_are_paired_and_the_rest_are_named() -> None:
    before = sweep_of([5, 0, 7, None], seed0=1)  # seed 4 raised
    after = sweep_of([5, 0, 2, 1, 0], seed0=2)  # seeds 2-6
    result = compare(before, after)
    assert result["seeds"] == [2, 3]
    assert format_comparison(result)[-1] == (
        "left out of the pairs: seeds 1 (only in the baseline); seeds 5, 6 (only in this "
        "sweep); seeds 4 (did not finish)"
    )
    same = compare(sweep_of([3, 0]), sweep_of([3, 0]))
    assert format_comparison(same)[-1].endswith(": unchanged in every run")


def test_sweeps_that_cannot_be_compared_are_refused_with_the_reason(tmp_path: Path) -> None:
    with pytest.raises(CompareError, match="compare sweeps of one scenario"):
        compare(sweep_of([1]), sweep_of([1], scenario="crowd_occlusion"))
    with pytest.raises(CompareError, match="ran seeds 1, none of these"):
        compare(sweep_of([1], seed0=1), sweep_of([1], seed0=9))
    with pytest.raises(CompareError, match="share no finished seed"):
        compare(sweep_of([None], seed0=1), sweep_of([1], seed0=1))
    with pytest.raises(CompareError, match="no such sweep"):
        load_sweep(tmp_path / "missing")
    (tmp_path / "sweep.json").write_text("{not json")
    with pytest.raises(CompareError, match="cannot read it as a sweep"):
        load_sweep(tmp_path)
    (tmp_path / "sweep.json").write_text(json.dumps({"runs": [{"seed": 1}]}))
    with pytest.raises(CompareError, match=r"not a sweep\.json"):
        load_sweep(tmp_path / "sweep.json")


def test_sim_seeds_with_a_baseline_prints_the_comparison_and_writes_it(
    short_escort: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    base = ["sim", "--scenario", str(short_escort), "--seeds", "1-2"]
    assert main([*base, "--out", str(tmp_path / "a")]) == 0
    capsys.readouterr()
    assert main([*base, "--out", str(tmp_path / "b"), "--baseline", str(tmp_path / "a")]) == 0
    text = capsys.readouterr().out
    assert f"against the baseline {tmp_path / 'a'}:" in text
    assert "of 2 paired runs (0 gained, 0 lost): unchanged in every run" in text
    saved = json.loads((tmp_path / "b" / "comparison.json").read_text())
    assert saved["seeds"] == [1, 2] and saved["baseline"] == str(tmp_path / "a")
    # Refused before any run: no --seeds, a missing sweep, another scenario's sweep.
    other = json.loads((tmp_path / "a" / "sweep.json").read_text()) | {"scenario": "demo"}
    (tmp_path / "other.json").write_text(json.dumps(other))
    for extra, words in (
        (["--baseline", str(tmp_path / "a")], "--baseline compares sweeps: it needs --seeds"),
        (["--seeds", "1", "--baseline", str(tmp_path / "none")], "no such sweep"),
        (["--seeds", "1", "--baseline", str(tmp_path / "other.json")], "a sweep of 'demo'"),
        (["--seeds", "5-6", "--baseline", str(tmp_path / "a")], "ran seeds 1, 2, none of these"),
    ):
        assert main(["sim", "--scenario", str(short_escort), *extra]) == 2
        assert words in capsys.readouterr().err
