"""`sim --fuzz`: drawn escorts, fuzz.json, and violating runs as replayable scenarios."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import escort_robot.sim.fuzz as fuzz_module
from escort_robot.cli import main
from escort_robot.sim.closed_loop import run_scenario
from escort_robot.sim.fuzz import scenario_yaml
from escort_robot.sim.fuzz_draw import draw_scenario
from escort_robot.sim.invariants import INVARIANTS
from escort_robot.sim.scenario import Scenario, load_scenario


def short(seed: int, index: int) -> Scenario:
    """A drawn escort cut to 4 s on a 10 m route: quick, and it cannot arrive in time."""
    s = draw_scenario(seed, index)
    return s.model_copy(
        update={"duration_s": 4.0, "world": s.world.model_copy(update={"route_length_m": 10.0})}
    )


def test_escorts_are_drawn_the_same_every_time_and_differ_between_indices() -> None:
    a, b = draw_scenario(1, 0), draw_scenario(1, 0)
    assert a == b
    drawn = [draw_scenario(1, i) for i in range(12)]
    assert len({s.model_dump_json() for s in drawn}) == 12
    assert {s.venue for s in drawn} == {"mall", "airport", "hospital"}
    for s in drawn:
        assert s.escortee.behaviour is not None and not s.escortee.script
        assert 0.8 <= s.escortee.behaviour.preferred_gap_m <= 2.5
        assert 0.8 <= s.escortee.behaviour.preferred_speed_mps <= 1.8
        assert s.perception.labels_from == "geometry"
        assert s.expect.invariants == INVARIANTS
    assert draw_scenario(2, 0) != a


def test_a_scenario_file_loads_back_to_the_drawn_escort(tmp_path: Path) -> None:
    for index in range(6):
        drawn = draw_scenario(1, index)
        path = tmp_path / f"{drawn.name}.yaml"
        path.write_text(scenario_yaml(drawn))
        loaded, _ = load_scenario(path)
        assert loaded == drawn


def test_fuzz_command_end_to_end_with_the_oracle(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(fuzz_module, "draw_scenario", short)
    out = tmp_path / "fuzz"
    code = main(["sim", "--fuzz", "2", "--seed", "1", "--perception", "oracle", "--out", str(out)])
    assert code == 0
    record = json.loads((out / "fuzz.json").read_text())
    assert record["complete"] and record["escorts"] == 2 and record["seed"] == 1
    assert [r["index"] for r in record["runs"]] == [0, 1]
    for r in record["runs"]:
        assert [v["name"] for v in r["verdicts"]] == list(INVARIANTS)
        assert r["sim_s"] > 3.5 and r["outcome"] in ("timeout", "terminated")
        # 4 s cannot bring anyone 10 m: "arrives" broke (unless they never resume).
        assert ("arrives" in r["violations"]) == ("never_resume" not in r["escortee"]["episodes"])
    assert record["violating_runs"] == sum(1 for r in record["runs"] if r["violations"])
    # The oracle's gap is the labels' (1.5 px of jitter): its error is centimetres.
    for r in record["runs"]:
        gap = r["gap_error_m"]
        assert gap["ticks"] > 50 and abs(gap["median"]) < 0.1 and 0.0 < gap["p95_abs"] < 0.5
    assert record["gap_error_m"]["runs"] == 2
    assert abs(record["gap_error_m"]["median_of_medians"]) < 0.1
    assert record["violations_by_invariant"]["arrives"] >= 1
    written = sorted((out / "violations").glob("*.yaml"))
    assert [p.stem for p in written] == [r["name"] for r in record["runs"] if r["violations"]]
    text = capsys.readouterr().out
    assert "escorts broke an invariant" in text and "arrives" in text
    assert "gap error (tracked - true) over the 2 runs that saw the escortee" in text

    # The violating run, replayed from its file by `sim --scenario FILE --check`, breaks
    # the same invariants the same way, and the command fails.
    row = next(r for r in record["runs"] if r["name"] == written[0].stem)
    replayed = tmp_path / "replay"
    assert main(["sim", "--scenario", str(written[0]), "--check", "--out", str(replayed)]) == 1
    summary = json.loads((replayed / "summary.json").read_text())
    assert summary["outcome"] == row["outcome"]
    broken = [v for v in row["verdicts"] if not v["ok"]]
    assert [f["name"] for f in summary["failed_expectations"]] == [
        f"invariant {v['name']}" for v in broken
    ]
    assert [f["actual"] for f in summary["failed_expectations"]] == [
        f"{v['detail']} (from {v['at_s']:.2f} s)" for v in broken
    ]
    assert "failed: invariant arrives" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--fuzz", "0"], "--fuzz 0: must be in [1, 10000]"),
        (["--fuzz", "2", "--scenario", "demo"], "--scenario is for a scenario"),
        (["--fuzz", "2", "--jobs", "0"], "--jobs 0: must be >= 1"),
        (["--fuzz", "2", "--seed", "-1"], "--seed must be >= 0"),
        ([], "give --scenario NAME (or --fuzz N)"),
    ],
)
def test_bad_fuzz_arguments_are_one_clear_line(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["sim", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]


def test_pixels_for_a_video_do_not_change_the_course() -> None:
    """A fuzzed escort with labels from geometry renders pixels only when asked (a video,
    a recording); the run is the same with them."""
    scenario = short(1, 3).model_copy(update={"duration_s": 2.0})
    images: list[tuple[int, ...]] = []
    plain = run_scenario(scenario)
    filmed = run_scenario(scenario, on_frame=lambda image, frame, tick: images.append(image.shape))
    assert images and all(shape == (180, 320, 3) for shape in images)
    assert [r.command for r in filmed.ticks] == [r.command for r in plain.ticks]
    assert [f.observation for f in filmed.frames] == [f.observation for f in plain.frames]


def test_fuzz_with_the_network_renders_and_perceives(
    untrained_model: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """--perception network: the drawn escort perceived by the EscortE pipeline on
    rendered frames (an untrained tiny model), judged by the same invariants."""

    def tiny(seed: int, index: int) -> Scenario:
        return short(seed, index).model_copy(update={"duration_s": 1.5})

    monkeypatch.setattr(fuzz_module, "draw_scenario", tiny)
    out = tmp_path / "net"
    argv = ["sim", "--fuzz", "1", "--perception", "network", "--model", str(untrained_model)]
    assert main([*argv, "--out", str(out)]) == 0
    record = json.loads((out / "fuzz.json").read_text())
    assert record["perception"] == "network" and record["model"] == str(untrained_model)
    (run,) = record["runs"]
    assert run["outcome"] != "error" and run["sim_s"] >= 1.4
    assert [v["name"] for v in run["verdicts"]] == list(INVARIANTS)
