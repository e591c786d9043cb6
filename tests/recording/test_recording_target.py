"""Where ``--record`` may write: never over a file, never into a FIFO or a device.

And a recording that stops during a run (a full disk) is in the run's last lines and
its exit status, not only one log line in the middle of it.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from escort_robot import cli
from escort_robot.recording import Recorder, RecordingError
from escort_robot.recording import writer as writer_module

from .test_recording_full_disk import QuotaFile, _tick


def _one_line(text: str) -> str:
    lines = [line for line in text.strip().splitlines() if line.strip()]
    assert len(lines) == 1, lines
    assert "Traceback" not in text
    return lines[0]


def test_an_existing_file_is_refused_and_kept(tmp_path: Path) -> None:
    path = tmp_path / "today.mcap"
    path.write_bytes(b"an earlier run" * 1000)
    with pytest.raises(RecordingError, match=r"today\.mcap: exists \(14000 bytes\).*never"):
        Recorder(path, background=False)
    assert path.read_bytes() == b"an earlier run" * 1000  # not truncated, not touched


def test_overwrite_replaces_only_a_regular_file(tmp_path: Path) -> None:
    path = tmp_path / "demo.mcap"
    path.write_bytes(b"x" * 5000)
    with Recorder(path, background=False, overwrite=True) as rec:
        rec.record_tick(_tick(0))
    assert path.read_bytes()[:8] == b"\x89MCAP0\r\n"
    with pytest.raises(RecordingError, match="is a folder"):
        Recorder(tmp_path, background=False, overwrite=True)


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs on this system")
def test_a_fifo_without_a_reader_is_refused_at_once(tmp_path: Path) -> None:
    fifo = tmp_path / "pipe.mcap"
    os.mkfifo(fifo)
    # Opening a FIFO for writing blocks until a reader comes: in a child, with a timeout.
    code = (
        "import sys\n"
        "from escort_robot.recording import Recorder, RecordingError\n"
        "try:\n"
        "    Recorder(sys.argv[1])\n"
        "except RecordingError as exc:\n"
        "    print(exc)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, str(fifo)], capture_output=True, text=True, timeout=60
    )
    assert "pipe.mcap: is a FIFO, not a regular file" in out.stdout, out.stderr


@pytest.mark.parametrize(
    ("target", "message"),
    [
        ("/dev/null", "is a character device"),
        ("/dev/full", "is a character device"),
    ],
)
def test_devices_are_refused(target: str, message: str) -> None:
    if not Path(target).exists():
        pytest.skip(f"no {target} here")
    with pytest.raises(RecordingError, match=message):
        Recorder(target, background=False)


def test_a_dangling_symlink_is_not_followed(tmp_path: Path) -> None:
    link = tmp_path / "link.mcap"
    link.symlink_to(tmp_path / "elsewhere.mcap")
    with pytest.raises(RecordingError, match=r"link\.mcap: (exists|cannot create)"):
        Recorder(link, background=False)
    assert not (tmp_path / "elsewhere.mcap").exists()


def test_outcome_says_what_was_kept_when_the_disk_fills(tmp_path: Path) -> None:
    path = tmp_path / "full.mcap"
    rec = Recorder(path, stream=QuotaFile(path, quota_bytes=40_000), chunk_bytes=4096)
    for k in range(2000):
        rec.record_tick(_tick(k))
    rec.close()
    line = rec.outcome()
    assert line.startswith(f"recording {path} STOPPED early: No space left on device")
    assert f"{rec.stats.ticks_flushed} of 2000 ticks are on disk" in line
    good = Recorder(tmp_path / "fine.mcap", background=False)
    good.record_tick(_tick(0))
    good.close()
    assert "STOPPED" not in good.outcome() and "1 ticks" in good.outcome()


# ------------------------------------------------------------------ commands


ROBOT_YAML = "name: test\ncamera:\n  width_px: 160\n  height_px: 120\n"
CAMERA = "mock://?fps=30&width=160&height=120"


@pytest.fixture
def run_cli(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Any:
    from escort_robot.hardware import registry as registry_module

    if "run" not in cli.COMMAND_MODULES:
        monkeypatch.setattr(cli, "COMMAND_MODULES", (*cli.COMMAND_MODULES, "run"))
    monkeypatch.setattr(registry_module, "_CAMERAS", dict(registry_module._CAMERAS))
    monkeypatch.setattr(registry_module, "_BASES", dict(registry_module._BASES))
    robot = tmp_path / "robot.yaml"
    robot.write_text(ROBOT_YAML)

    def run(record: Path, *extra: str) -> int:
        args = ["run", "--robot", str(robot), "--camera", CAMERA, "--base", "mock://"]
        return cli.main([*args, "--perception", "scripted", *extra, "--record", str(record)])

    return run


def test_run_refuses_an_existing_recording(
    run_cli: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    old = tmp_path / "yesterday.mcap"
    old.write_bytes(b"precious" * 100)
    assert run_cli(old, "--max-frames", "3") == 2
    line = _one_line(capsys.readouterr().err)
    assert line.startswith(f"escort-robot: --record {old}: exists") or f"--record {old}" in line
    assert old.read_bytes() == b"precious" * 100


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs on this system")
def test_run_refuses_a_fifo_without_hanging(tmp_path: Path) -> None:
    fifo = tmp_path / "pipe.mcap"
    os.mkfifo(fifo)
    robot = tmp_path / "robot.yaml"
    robot.write_text(ROBOT_YAML)
    args = ["run", "--robot", str(robot), "--camera", CAMERA, "--base", "mock://"]
    args += ["--perception", "scripted", "--max-frames", "3", "--record", str(fifo)]
    # In a child with a timeout: a blocking open of the FIFO would wait for ever.
    out = subprocess.run(
        [sys.executable, "-m", "escort_robot", *args], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 2
    assert f"--record {fifo}: is a FIFO" in _one_line(out.stderr)


def test_run_ends_with_the_recording_that_stopped(
    run_cli: Any,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level("INFO")
    real_open = writer_module.open_target

    def small_disk(path: Path, overwrite: bool = False) -> Any:
        real_open(path, overwrite=overwrite).close()
        return QuotaFile(path, quota_bytes=12_000)

    monkeypatch.setattr(writer_module, "open_target", small_disk)
    path = tmp_path / "run.mcap"
    assert run_cli(path, "--max-frames", "40") == 5  # recording.EXIT_RECORDING_STOPPED
    last = caplog.records[-1].getMessage()
    assert last.startswith(f"--record recording {path} STOPPED early: No space left")
    assert caplog.records[-1].levelname == "ERROR"


def test_run_ends_with_the_recording_it_kept(
    run_cli: Any, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level("INFO")
    path = tmp_path / "run.mcap"
    assert run_cli(path, "--max-frames", "5") == 0
    last = caplog.records[-1].getMessage()
    assert last.startswith(f"recording {path}: ") and " ticks, " in last


def test_sim_refuses_an_existing_recording(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    old = tmp_path / "sim.mcap"
    old.write_bytes(b"keep me")
    code = cli.main(["sim", "--scenario", "follow_to_goal", "--record", str(old)])
    assert code == 2
    assert f"--record {old}: exists" in _one_line(capsys.readouterr().err)
    assert old.read_bytes() == b"keep me"
