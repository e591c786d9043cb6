"""Replay reproduces a recorded run exactly, and shows what a changed threshold changes."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest

from escort_robot import cli
from escort_robot.config_load import load_config
from escort_robot.recording import read_recording, to_json
from escort_robot.runtime.replay import replay
from escort_robot.types import Mode
from escort_robot.world.scripted import Phase, ScriptNoise


def _first_entry(run_ticks: list, mode: Mode) -> float:
    return next(t.stamp_s for t in run_ticks if t.decision.mode is mode)


def test_the_recording_holds_the_run(halt_and_arrive: Any) -> None:
    rec = read_recording(halt_and_arrive.path)
    assert [to_json(t) for t in rec.ticks] == [to_json(t) for t in halt_and_arrive.ticks]
    modes = {t.decision.mode for t in rec.ticks}
    assert {Mode.ESCORTING, Mode.HALTED, Mode.ARRIVED} <= modes  # the run is worth replaying


def test_unchanged_config_reproduces_every_decision(halt_and_arrive: Any) -> None:
    report = replay(halt_and_arrive.path)
    assert report.ticks_compared == len(halt_and_arrive.ticks)
    assert report.identical, "\n".join(report.summary_lines())
    assert report.replayed_transitions == report.recorded_transitions
    # Exactly, not within a tolerance: the same floats come out.
    assert [r.decision for r in report.replayed] == [t.decision for t in halt_and_arrive.ticks]


def test_a_longer_stop_hold_delays_the_halt(halt_and_arrive: Any) -> None:
    recorded_halt_s = _first_entry(halt_and_arrive.ticks, Mode.HALTED)
    cfg = load_config(overrides={"escort": {"stop_detection": {"hold_s": 1.5}}})
    report = replay(halt_and_arrive.path, cfg)
    assert not report.identical
    first = report.first_difference
    assert first is not None and first.stamp_s <= recorded_halt_s
    assert report.config_changes == ["escort.stop_detection.hold_s: 0.5 -> 1.5"]
    # Where the recording halted, the new threshold still escorts, and halts ~1 s later.
    at_halt = next(r for r in report.replayed if r.stamp_s == recorded_halt_s)
    assert at_halt.decision.mode is not Mode.HALTED
    replayed_halt_s = _first_entry(report.replayed, Mode.HALTED)
    assert replayed_halt_s >= recorded_halt_s + 0.9
    assert any(d.field == "mode" for d in report.differences if d.stamp_s == recorded_halt_s)


def test_replay_is_exact_under_noise_dropouts_and_faults(
    tmp_path: Path, record_run_fn: Any
) -> None:
    run = record_run_fn(
        tmp_path / "rough.mcap",
        (Phase("follow", 2.0), Phase("lag", 2.0), Phase("hide", 1.0), Phase("follow", math.inf)),
        7.0,
        base={"noise_linear_mps": 0.02, "latency_s": 0.01, "response_time_s": 0.1},
        noise=ScriptNoise(box_px=3.0, miss_probability=0.1, probs_noise=0.05),
        reported_fault_at_s=6.5,
    )
    assert any(t.decision.mode is Mode.FAULT for t in run.ticks)  # the reported fault acted
    report = replay(run.path)
    assert report.identical, "\n".join(report.summary_lines())


def test_replay_reproduces_driver_errors(tmp_path: Path, record_run_fn: Any) -> None:
    run = record_run_fn(
        tmp_path / "drops.mcap",
        (Phase("follow", math.inf),),
        3.0,
        base={"garbage_probability": 0.02, "drop_probability": 0.02, "seed": 4},
    )
    assert any(f.source == "driver" for t in run.ticks for f in t.faults)
    assert replay(run.path).identical


# ------------------------------------------------------------------ command line


@pytest.fixture()
def main(monkeypatch: pytest.MonkeyPatch):  # type: ignore[no-untyped-def]
    if "recording" not in cli.COMMAND_MODULES:  # until the lead registers the module
        monkeypatch.setattr(cli, "COMMAND_MODULES", (*cli.COMMAND_MODULES, "recording"))
    return cli.main


def test_cli_replay_exit_codes(
    main, halt_and_arrive: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = str(halt_and_arrive.path)
    assert main(["replay", path]) == 0
    assert "decisions identical" in capsys.readouterr().out

    out_json = tmp_path / "diff.json"
    code = main(
        ["replay", path, "--set", "escort.stop_detection.hold_s=1.5", "--json", str(out_json)]
    )
    assert code == 1
    text = capsys.readouterr().out
    assert "config: escort.stop_detection.hold_s: 0.5 -> 1.5" in text
    assert "decisions differ" in text
    data = json.loads(out_json.read_text())
    assert data["identical"] is False and data["first_difference"]["field"] in (
        "mode",
        "reason",
        "target_linear_mps",
    )

    # A venue file's thresholds instead of the recorded ones.
    assert main(["replay", path, "--venue", "hospital"]) in (0, 1)
    assert "config: " in capsys.readouterr().out


@pytest.mark.parametrize(
    ("make", "expected"),
    [
        (lambda d: d / "missing.mcap", "No such file"),
        (lambda d: (d / "junk.mcap").write_bytes(b"\x00" * 64) and d / "junk.mcap", "not an MCAP"),
        (lambda d: (d / "empty.mcap").write_bytes(b"") or d / "empty.mcap", "empty file"),
    ],
)
def test_cli_bad_files_are_one_line_errors(
    main, tmp_path: Path, capsys: pytest.CaptureFixture[str], make, expected: str
) -> None:
    path = make(tmp_path)
    for command in (["replay", str(path)], ["report", str(path), "--out", str(tmp_path / "r")]):
        assert main(command) == 2
        err = capsys.readouterr().err
        assert expected in err and "Traceback" not in err
        assert len(err.strip().splitlines()) == 1


def test_cli_bad_overrides_name_the_key(
    main, halt_and_arrive: Any, capsys: pytest.CaptureFixture[str]
) -> None:
    path = str(halt_and_arrive.path)
    assert main(["replay", path, "--set", "escort.stop_detection.hold_seconds=1"]) == 2
    assert "hold_seconds" in capsys.readouterr().err
    assert main(["replay", path, "--set", "escort.follow_gap_m"]) == 2
    assert "KEY=VALUE" in capsys.readouterr().err


def test_cli_report_writes_plot_and_summary(main, halt_and_arrive: Any, tmp_path: Path) -> None:
    out = tmp_path / "report"
    assert main(["report", str(halt_and_arrive.path), "--out", str(out)]) == 0
    assert (out / "timeline.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summary = json.loads((out / "summary.json").read_text())
    ticks = halt_and_arrive.ticks
    assert summary["duration_s"] == pytest.approx(ticks[-1].stamp_s - ticks[0].stamp_s)
    assert summary["modes_visited"] == list(dict.fromkeys(t.decision.mode.value for t in ticks))
    assert summary["final_mode"] == "arrived"
    transitions = [t.decision.transition for t in ticks if t.decision.transition]
    assert [(x["to"], x["reason"]) for x in summary["transitions"]] == [
        (t.to_mode.value, t.reason) for t in transitions
    ]
    assert len(summary["prompts"]) == sum(1 for t in ticks if t.decision.prompt)
    # The commanded speed obeys the venue's jerk limit (finite differences, float slack).
    assert (
        0.0
        < summary["max_abs_jerk_mps3"]
        <= halt_and_arrive.cfg.effective_limits().normal.linear.jerk + 1e-6
    )
