"""A path a command cannot write is refused when the options are parsed, before any
work starts: one line naming the option and the path, exit code 2. An operating-system
error that no check foresaw is one line and exit code 1, never a traceback."""

from __future__ import annotations

import argparse
import errno
import os
from pathlib import Path

import pytest

from escort_robot import cli
from escort_robot.commands import config as config_command
from escort_robot.commands.outputs import output_file, output_folder


def _fails(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    with pytest.raises(SystemExit) as exc:
        cli.main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err.strip().splitlines()[-1]


def test_a_folder_inside_a_file_is_refused_before_the_escort_runs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    a_file = tmp_path / "notes.txt"
    a_file.write_text("kept\n")
    line = _fails(capsys, ["sim", "--scenario", "follow_to_goal", "--out", f"{a_file}/run"])
    assert "argument --out" in line and f"{a_file} is a file, not a folder" in line
    assert a_file.read_text() == "kept\n"  # nothing written over it


@pytest.mark.parametrize(
    "argv",
    [
        ["detect", "--model", "default", "--input", "x", "--out", "{file}"],
        ["demo", "--out", "{file}"],
        ["report", "x.mcap", "--out", "{file}"],
    ],
    ids=["detect", "demo", "report"],
)
def test_a_file_given_for_an_output_folder_is_named(
    argv: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    a_file = tmp_path / "summary.json"
    a_file.write_text("{}\n")
    line = _fails(capsys, [a.format(file=a_file) for a in argv])
    assert "argument --out" in line and "is a file, not a folder" in line


def test_a_folder_given_for_a_json_file_is_named(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    line = _fails(capsys, ["bench", "control", "--json", str(tmp_path)])
    assert "argument --json" in line and "is a folder, not a file" in line


def test_an_unwritable_folder_is_named(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # root may write anywhere, so the permission is what os.access reports
    real_access = os.access
    monkeypatch.setattr(
        os, "access", lambda p, mode: False if Path(p) == tmp_path else real_access(p, mode)
    )
    with pytest.raises(argparse.ArgumentTypeError, match="not writable"):
        output_folder(str(tmp_path / "new" / "deeper"))
    with pytest.raises(argparse.ArgumentTypeError, match="not writable"):
        output_file(str(tmp_path / "fuzz.json"))


def test_good_paths_pass_and_nothing_is_created(tmp_path: Path) -> None:
    assert output_folder(str(tmp_path / "a" / "b")) == tmp_path / "a" / "b"
    assert output_file(str(tmp_path / "c" / "out.json")) == tmp_path / "c" / "out.json"
    assert output_folder(str(tmp_path)) == tmp_path  # an existing folder
    assert list(tmp_path.iterdir()) == []
    for bad in ("", "   ", "a\0b"):
        with pytest.raises(argparse.ArgumentTypeError):
            output_folder(bad)


def test_an_os_error_no_check_foresaw_is_one_line_and_exit_1(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def full_disk(args: argparse.Namespace) -> int:
        raise OSError(errno.ENOSPC, "No space left on device", "/media/robot/runs/summary.json")

    monkeypatch.setattr(config_command, "run_check", full_disk)
    assert cli.main(["config", "check"]) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert err.strip() == (
        "escort-robot config: error: No space left on device: /media/robot/runs/summary.json"
    )


def test_a_folder_that_cannot_be_looked_into_is_one_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def denied(self: Path, *args: object, **kwargs: object) -> bool:
        raise PermissionError(errno.EACCES, "Permission denied", str(self))

    monkeypatch.setattr(Path, "exists", denied)
    monkeypatch.setattr(Path, "is_dir", denied)
    with pytest.raises(argparse.ArgumentTypeError, match="Permission denied"):
        output_folder(str(tmp_path / "runs"))
    with pytest.raises(argparse.ArgumentTypeError, match="Permission denied"):
        output_file(str(tmp_path / "out.json"))
