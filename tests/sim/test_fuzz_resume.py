"""`sim --fuzz N --resume`: an interrupted fuzz continued runs only what is missing,
and ends as the uninterrupted fuzz does; a fuzz.json that is not this fuzz's is an error."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import pytest

import escort_robot.sim.fuzz as fuzz_module
from escort_robot.cli import main
from escort_robot.sim.code_fingerprint import code_fingerprint
from escort_robot.sim.fuzz import FuzzSpec, fuzz
from escort_robot.sim.fuzz_draw import draw_scenario
from escort_robot.sim.fuzz_resume import ResumeError
from escort_robot.sim.scenario import Scenario

# Per run, what depends on the machine rather than the escort.
TIMINGS = ("wall_s", "cpu_s", "realtime_factor")


def short(seed: int, index: int) -> Scenario:
    """A drawn escort cut to 3 s on a 10 m route: quick, and it cannot arrive in time
    (so most break `arrives` and are written out as violations)."""
    s = draw_scenario(seed, index)
    return s.model_copy(
        update={"duration_s": 3.0, "world": s.world.model_copy(update={"route_length_m": 10.0})}
    )


@pytest.fixture
def counted(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """The indices run_escort is called with (short escorts, in this process)."""
    monkeypatch.setattr(fuzz_module, "draw_scenario", short)
    calls: list[int] = []
    real = fuzz_module.run_escort

    def run_escort(spec: FuzzSpec) -> dict[str, Any]:
        calls.append(spec.index)
        return real(spec)

    monkeypatch.setattr(fuzz_module, "run_escort", run_escort)
    return calls


def _interrupt_at(monkeypatch: pytest.MonkeyPatch, index: int, raise_at: int | None) -> None:
    """run_escort raises at ``raise_at`` (a broken run) and is interrupted (Ctrl-C, the
    session's end) at ``index``."""
    real = fuzz_module.run_escort

    def run_escort(spec: FuzzSpec) -> dict[str, Any]:
        if spec.index == index:
            raise KeyboardInterrupt
        if spec.index == raise_at:
            raise RuntimeError("worker lost")
        return real(spec)

    monkeypatch.setattr(fuzz_module, "run_escort", run_escort)


def _without_timings(record: dict[str, Any]) -> list[dict[str, Any]]:
    return [{k: v for k, v in r.items() if k not in TIMINGS} for r in record["runs"]]


def _files(folder: Path) -> dict[str, str]:
    return {p.name: p.read_text() for p in sorted(folder.glob("*.yaml"))}


def test_an_interrupted_fuzz_resumed_runs_only_the_missing_escorts_and_ends_the_same(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, counted: list[int]
) -> None:
    whole = fuzz(3, 1, out=tmp_path / "whole")
    assert counted == [0, 1, 2] and whole["complete"] and whole["resumed_runs"] == 0
    assert whole["violating_runs"] >= 2  # 3 s cannot bring anyone 10 m
    counted.clear()

    # A session that ends at escort 2, after escort 1 raised (an error row).
    out = tmp_path / "cut"
    with monkeypatch.context() as m:
        _interrupt_at(m, index=2, raise_at=1)
        with pytest.raises(KeyboardInterrupt):
            fuzz(3, 1, out=out)
    cut = json.loads((out / "fuzz.json").read_text())
    assert not cut["complete"] and [r["outcome"] for r in cut["runs"]][1] == "error"
    assert counted == [0]
    # As today's code writes it (no key added for resuming), and a kept violation file
    # marked, to see it kept rather than drawn again.
    del cut["resumed_runs"]
    (out / "fuzz.json").write_text(json.dumps(cut))
    kept_file = out / "violations" / "fuzz_s1_0000.yaml"
    kept_file.write_text(kept_file.read_text() + "# kept\n")
    counted.clear()

    argv = ["sim", "--fuzz", "3", "--seed", "1", "--out", str(out), "--resume"]
    assert main(argv) == 0
    assert counted == [1, 2]  # escort 0 was kept; the one that raised ran again
    resumed = json.loads((out / "fuzz.json").read_text())
    assert resumed["complete"] and resumed["resumed_runs"] == 1
    assert _without_timings(resumed) == _without_timings(whole)
    for key in ("violating_runs", "violations_by_invariant", "sim_s"):
        assert resumed[key] == whole[key], key
    assert resumed["cpu_s"] == pytest.approx(sum(r["cpu_s"] for r in resumed["runs"]))
    assert resumed["wall_s"] > cut["wall_s"]  # both sessions' wall time
    assert kept_file.read_text().endswith("# kept\n")
    kept_file.write_text(kept_file.read_text().removesuffix("# kept\n"))
    assert _files(out / "violations") == _files(tmp_path / "whole" / "violations")

    # Resuming a complete fuzz runs nothing; a kept violation file lost is drawn again.
    kept_file.unlink()
    counted.clear()
    assert main(argv) == 0
    assert counted == []
    again = json.loads((out / "fuzz.json").read_text())
    assert again["complete"] and again["resumed_runs"] == 3
    assert _without_timings(again) == _without_timings(whole)
    assert _files(out / "violations") == _files(tmp_path / "whole" / "violations")


def test_resume_in_an_empty_folder_is_a_new_fuzz(tmp_path: Path, counted: list[int]) -> None:
    record = fuzz(1, 1, out=tmp_path / "new", resume=True)
    assert counted == [0] and record["complete"] and record["resumed_runs"] == 0


def _a_fuzz_json(tmp_path: Path, **changes: Any) -> Path:
    """A folder with a fuzz.json of seed 1, 3 escorts, oracle, one row (index 0)."""
    row = {
        "index": 0,
        "name": "fuzz_s1_0000",
        "venue": draw_scenario(1, 0).venue,
        "outcome": "arrived",
        "sim_s": 30.0,
        "wall_s": 3.0,
        "cpu_s": 3.0,
        "realtime_factor": 10.0,
        "escortee": fuzz_module.escortee_brief(draw_scenario(1, 0)),
        "violations": [],
        "verdicts": [],
    }
    record = {"seed": 1, "escorts": 3, "perception": "oracle", "model": None, "wall_s": 3.0}
    record["runs"] = [row]
    record.update(changes)
    out = tmp_path / "fuzz"
    out.mkdir(parents=True)
    (out / "fuzz.json").write_text(json.dumps(record))
    return out


def _one_error_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--seed", "2"], "seed 1, not 2 (--seed)"),
        (["--fuzz", "5"], "3 escorts, not 5 (--fuzz)"),
        (["--seed", "2", "--fuzz", "5"], "seed 1, not 2 (--seed); 3 escorts, not 5"),
    ],
)
def test_resuming_another_fuzz_is_one_line_naming_the_difference(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    counted: list[int],
    argv: list[str],
    message: str,
) -> None:
    out = _a_fuzz_json(tmp_path)
    before = (out / "fuzz.json").read_text()
    options = {"--fuzz": "3", "--seed": "1"}
    options.update(dict(zip(argv[::2], argv[1::2], strict=True)))
    flat = [x for kv in options.items() for x in kv]
    assert main(["sim", *flat, "--out", str(out), "--resume"]) == 2
    line = _one_error_line(capsys)
    assert f"{out / 'fuzz.json'} is another fuzz" in line and message in line
    assert "new --out" in line
    assert counted == [] and (out / "fuzz.json").read_text() == before


def test_resuming_with_another_perception_or_model_is_refused(
    tmp_path: Path, counted: list[int]
) -> None:
    out = _a_fuzz_json(tmp_path)
    with pytest.raises(ResumeError, match="perception 'oracle', not 'network'"):
        fuzz(3, 1, perception="network", model=tmp_path, out=out, resume=True)
    network = _a_fuzz_json(tmp_path / "n", perception="network", model=str(tmp_path / "a"))
    with pytest.raises(ResumeError, match=r"model '.*a', not '.*b' \(--model\)"):
        fuzz(3, 1, perception="network", model=tmp_path / "b", out=network, resume=True)
    assert counted == []


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('{"seed": 1, "escorts": 3, "runs": [{"ind', "cannot read it as a fuzz record"),
        ("[1, 2]", "not a fuzz record (a JSON list)"),
        ('{"seed": 1, "escorts": 3}', "not a fuzz record: no perception, model, runs"),
    ],
)
def test_a_corrupt_fuzz_json_is_one_line_and_left_as_it_is(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    counted: list[int],
    text: str,
    message: str,
) -> None:
    out = tmp_path / "fuzz"
    out.mkdir()
    (out / "fuzz.json").write_text(text)
    argv = ["sim", "--fuzz", "3", "--seed", "1", "--out", str(out), "--resume"]
    assert main(argv) == 2
    line = _one_error_line(capsys)
    assert str(out / "fuzz.json") in line and message in line
    assert counted == [] and (out / "fuzz.json").read_text() == text


@pytest.mark.parametrize(
    ("row_changes", "message"),
    [
        ({"index": 3}, "runs[0]: index 3: must be an integer in [0, 3)"),
        ({"sim_s": "long"}, "runs[0]: sim_s is 'long': must be a number"),
        ({"violations": "arrives"}, "runs[0]: violations is 'arrives': must be a list"),
        ({"escortee": {"preferred_gap_m": 9.0}}, "has escortee {'preferred_gap_m': 9.0}, but"),
    ],
)
def test_a_row_that_is_not_this_fuzzs_run_is_refused(
    tmp_path: Path, counted: list[int], row_changes: dict[str, Any], message: str
) -> None:
    out = _a_fuzz_json(tmp_path)
    record = json.loads((out / "fuzz.json").read_text())
    record["runs"][0].update(row_changes)
    (out / "fuzz.json").write_text(json.dumps(record))
    with pytest.raises(ResumeError, match="^" + re.escape(str(out / "fuzz.json"))) as exc:
        fuzz(3, 1, out=out, resume=True)
    assert message in str(exc.value)
    assert counted == []


def test_a_fuzz_without_resume_never_overwrites_a_fuzz_json(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], counted: list[int]
) -> None:
    out = _a_fuzz_json(tmp_path)
    before = (out / "fuzz.json").read_text()
    assert main(["sim", "--fuzz", "3", "--seed", "1", "--out", str(out)]) == 2
    line = _one_error_line(capsys)
    assert f"{out / 'fuzz.json'} exists: give --resume" in line and "new --out" in line
    assert counted == [] and (out / "fuzz.json").read_text() == before


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--fuzz", "2", "--resume"], "--resume continues the fuzz in --out DIR: give --out"),
        (["--scenario", "demo", "--resume"], "--resume continues a fuzz: it needs --fuzz N"),
    ],
)
def test_resume_without_a_fuzz_to_continue_is_one_clear_line(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["sim", *argv]) == 2
    assert message in _one_error_line(capsys)


def test_a_fuzz_written_by_other_code_is_refused_and_an_old_one_resumes_with_a_warning(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], counted: list[int]
) -> None:
    argv = ["sim", "--fuzz", "3", "--seed", "1", "--resume"]
    other = _a_fuzz_json(tmp_path / "other", code_fingerprint="0123456789abcdef")
    before = (other / "fuzz.json").read_text()
    assert main([*argv, "--out", str(other)]) == 2
    line = _one_error_line(capsys)
    assert "written by other code or another model" in line and "'0123456789abcdef'" in line
    assert counted == [] and (other / "fuzz.json").read_text() == before

    old = _a_fuzz_json(tmp_path / "old")  # from before fuzz.json recorded its code
    assert main([*argv, "--out", str(old)]) == 0
    assert "does not say which code wrote it" in capsys.readouterr().out
    assert counted == [1, 2]
    resumed = json.loads((old / "fuzz.json").read_text())
    assert resumed["code_fingerprint"] == code_fingerprint()  # this code, from now on


def test_the_fingerprint_follows_the_model_files(tmp_path: Path) -> None:
    model = tmp_path / "model"
    model.mkdir()
    (model / "weights.bin").write_bytes(b"\x00" * 64)
    first = code_fingerprint(model)
    assert code_fingerprint(model) == first and code_fingerprint() != first
    (model / "weights.bin").write_bytes(b"\x00" * 63 + b"\x01")
    assert code_fingerprint(model) != first
