"""`sim --seeds`: one scenario over many seeds, and how often it meets its expectations."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from escort_robot.cli import main
from escort_robot.sim.closed_loop import run_scenario
from escort_robot.sim.scenario import load_scenario, reseeded
from escort_robot.sim.sim_report import shown, sim_summary
from escort_robot.sim.sweep import SeedListError, parse_seeds, sweep


@pytest.fixture(scope="module")
def short_follow(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """follow_to_goal over 12 m instead of 40 (its seed and crowd seed are both 1)."""
    _, path = load_scenario("follow_to_goal")
    text = path.read_text().replace("route_length_m: 40", "route_length_m: 12")
    out = tmp_path_factory.mktemp("scenario") / "short_follow.yaml"
    out.write_text(text)
    return out


def test_seed_lists_are_parsed_and_bad_ones_are_named() -> None:
    assert parse_seeds("11-15") == [11, 12, 13, 14, 15]
    assert parse_seeds("3, 7,9") == [3, 7, 9]
    assert parse_seeds("1-3,10") == [1, 2, 3, 10]
    assert parse_seeds("4") == [4]
    assert shown(4.4399999999999995) == "4.44" and shown(3) == 3 and shown("x") == "x"
    for bad, words in (
        ("", "empty entry"),
        ("1,,2", "empty entry"),
        ("a", "'a' is not a seed"),
        ("-3", "is not a seed"),
        ("5-2", "runs backwards"),
        ("1-3,2", "seed 2 given twice"),
        ("0-5000", "more than 1000"),
    ):
        with pytest.raises(SeedListError, match=words):
            parse_seeds(bad)


def test_reseeding_changes_the_crowd_and_the_noise_not_the_route() -> None:
    scenario, _ = load_scenario("demo")
    other = reseeded(scenario, 12)
    assert other.seed == 12 and other.crowd.seed == 12
    assert other.world == scenario.world and other.escortee == scenario.escortee
    assert other.crowd.count == scenario.crowd.count and other.expect == scenario.expect
    assert reseeded(scenario, 11) == scenario  # the demo's own seeds are both 11


@pytest.mark.slow
def test_a_sweep_is_the_same_in_parallel_and_its_own_seed_is_the_plain_run(
    short_follow: Path, tmp_path: Path
) -> None:
    scenario, _ = load_scenario(short_follow)
    serial = sweep(scenario, [1, 2], out=tmp_path / "serial")
    parallel = sweep(scenario, [1, 2], jobs=2, out=tmp_path / "parallel")
    assert serial == parallel
    plain = sim_summary(run_scenario(scenario))
    assert serial[0]["seed"] == 1 and serial[0]["duration_s"] == plain["duration_s"]
    assert serial[0]["min_gap_m"] == plain["min_gap_m"]
    # Another seed is another course: another crowd, other gaps; in parallel, the same.
    summaries = {
        (run, seed): (tmp_path / run / f"seed_{seed}" / "summary.json").read_text()
        for run in ("serial", "parallel")
        for seed in (1, 2)
    }
    assert (
        json.loads(summaries["serial", 1])["gap_m"] != json.loads(summaries["serial", 2])["gap_m"]
    )
    assert summaries["serial", 1] == summaries["parallel", 1]
    assert summaries["serial", 2] == summaries["parallel", 2]
    # --seed S is the sweep's run for S.
    single = tmp_path / "single"
    assert main(["sim", "--scenario", str(short_follow), "--seed", "2", "--out", str(single)]) == 0
    assert (single / "summary.json").read_text() == summaries["serial", 2]
    record = json.loads((tmp_path / "serial" / "sweep.json").read_text())
    assert record["seeds"] == [1, 2] and record["met"] == sum(r["expectations_met"] for r in serial)
    assert [r["seed"] for r in record["runs"]] == [1, 2]


@pytest.mark.slow
def test_sim_seeds_reports_the_rate_and_check_fails_unless_every_run_meets_it(
    short_follow: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # Same escort, expecting a termination that cannot happen: every run fails it.
    bad = tmp_path / "expect_wrong.yaml"
    bad.write_text(short_follow.read_text().replace("outcome: arrived", "outcome: terminated"))
    out = tmp_path / "sweep"
    args = ["sim", "--scenario", str(bad), "--seeds", "1-2", "--out", str(out), "--check"]
    assert main(args) == 1
    text = capsys.readouterr().out
    assert "expectations met in 0 of 2 runs" in text
    assert "wrong-person observations accepted: 0 in 2 runs" in text
    assert "outcome: expected terminated, got arrived" in text
    assert (out / "seed_2" / "summary.json").exists() and (out / "sweep.json").exists()
    # Without --check the sweep reports and exits 0.
    assert main(["sim", "--scenario", str(bad), "--seeds", "3"]) == 0
    assert "expectations met in 0 of 1 runs" in capsys.readouterr().out


def test_sim_seeds_refuses_options_for_a_single_run(
    short_follow: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    base = ["sim", "--scenario", str(short_follow)]
    for extra, words in (
        (["--seeds", "1-2", "--video", "--out", "x"], "--video is for one run"),
        (["--seeds", "1-2", "--seed", "3"], "--seed is for one run"),
        (["--seeds", "1-2", "--jobs", "0"], "--jobs 0: must be >= 1"),
        (["--seeds", "2-1"], "--seeds '2-1': range '2-1' runs backwards"),
        (["--jobs", "2"], "--jobs is for --seeds"),
        (["--seeds", "1", "--operator"], "--operator is for one run"),
        (["--seeds", "1", "--venue", "nowhere"], "bad configuration"),
    ):
        assert main(base + extra) == 2
        assert words in capsys.readouterr().err


def test_a_network_sweep_loads_the_model_in_each_worker(
    untrained_model: Path, short_escort: Path
) -> None:
    """--perception network in the sweep's worker processes (the tiny untrained model:
    the runs cannot arrive in 4 s, and each says so)."""
    short_escort.write_text(short_escort.read_text() + "expect:\n  outcome: arrived\n")
    scenario, _ = load_scenario(short_escort)
    rows = sweep(scenario, [1, 2], perception="network", model=untrained_model, jobs=2)
    assert [r["seed"] for r in rows] == [1, 2]
    for r in rows:
        assert r["outcome"] == "timeout" and not r["expectations_met"]
        assert r["failed_expectations"][0]["name"] == "outcome"


def test_a_run_that_fails_is_reported_and_the_others_are_kept(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    import escort_robot.sim.sweep as sweep_module

    scenario, _ = load_scenario("follow_to_goal")
    arrived = {
        "outcome": "arrived",
        "expectations_met": True,
        "failed_expectations": [],
        "events": [],
        "identity_switches": 0,
        "wrong_person_episodes": [],
        "min_gap_m": 1.2,
        "duration_s": 10.0,
    }

    def run_one(spec: sweep_module.RunSpec) -> dict[str, object]:
        if spec.seed == 2:
            raise RuntimeError("camera model exploded")
        return arrived

    monkeypatch.setattr(sweep_module, "run_one", run_one)
    seen: list[int] = []
    rows = sweep(scenario, [1, 2, 3], out=tmp_path, on_done=lambda r, n, t: seen.append(n))
    assert [r["outcome"] for r in rows] == ["arrived", "error", "arrived"] and seen == [1, 2, 3]
    assert rows[1]["failed_expectations"][0]["actual"] == "RuntimeError: camera model exploded"
    assert "seed    2: error" in sweep_module.format_row(rows[1])
    record = json.loads((tmp_path / "sweep.json").read_text())
    assert record["complete"] and record["met"] == 2 and len(record["runs"]) == 3
    assert record["wrong_person"] == {"observations": 0, "by_kind": {}}  # 2 runs finished


def test_a_row_says_what_kind_of_boxes_were_taken_for_the_escortee() -> None:
    import escort_robot.sim.sweep as sweep_module

    episode = {
        "start_s": 57.97,
        "end_s": 58.6,
        "observations": 18,
        "people": {"look-alike 1014560177": 12, "nobody's box": 6},
        "kinds": {"look-alike": 12, "nobody's box": 6},
    }
    summary = {
        "outcome": "arrived",
        "expectations_met": False,
        "failed_expectations": [],
        "events": [],
        "identity_switches": 18,
        "wrong_person_episodes": [episode],
        "min_gap_m": 1.2,
        "duration_s": 80.0,
    }
    r = sweep_module.row(11, summary)
    assert r["wrong_person"] == {"look-alike": 12, "nobody's box": 6}
    line = sweep_module.format_row(r)
    assert "identity switches  18 (look-alike 12, nobody's box 6); min gap 1.20 m" in line
    clean = sweep_module.row(12, {**summary, "identity_switches": 0, "wrong_person_episodes": []})
    assert "identity switches   0; min gap" in sweep_module.format_row(clean)
    # The sweep's total: over the runs that finished (a run that raised has no count).
    broken = sweep_module.failed_row(13, RuntimeError("camera model exploded"))
    rows = [r, clean, broken, sweep_module.row(14, summary)]
    assert sweep_module.wrong_person_total(rows) == {
        "observations": 36,
        "by_kind": {"look-alike": 24, "nobody's box": 12},
    }
    assert sweep_module.format_total(rows) == (
        "wrong-person observations accepted: 36 in 3 runs (look-alike 24, nobody's box 12)"
    )
    assert sweep_module.format_total([clean]) == "wrong-person observations accepted: 0 in 1 run"
