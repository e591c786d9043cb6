"""`escort-robot base check`: on the mock base and on an emulated RoboClaw."""

from __future__ import annotations

import re
from collections.abc import Iterator

import pytest

from escort_robot import cli
from escort_robot.hardware import registry as registry_module
from tests.hardware.roboclaw_emulator import RoboClawEmulator


@pytest.fixture(autouse=True)
def base_command(monkeypatch: pytest.MonkeyPatch) -> None:
    # Until the lead lists "base" in cli.COMMAND_MODULES, add it for these tests.
    if "base" not in cli.COMMAND_MODULES:
        monkeypatch.setattr(cli, "COMMAND_MODULES", (*cli.COMMAND_MODULES, "base"))
    # The command registers roboclaw:// if nobody has; keep that inside these tests.
    monkeypatch.setattr(registry_module, "_BASES", dict(registry_module._BASES))


@pytest.fixture
def emu() -> Iterator[RoboClawEmulator]:
    with RoboClawEmulator() as e:
        yield e


def check(*args: str) -> int:
    return cli.main(["base", "check", *args])


def moving_writes(emu: RoboClawEmulator) -> list[str]:
    return [
        e.detail for e in emu.events_of("write") if "m1=" in e.detail and "m1=0 " not in e.detail
    ]


def test_mock_base_reports_without_moving(capsys: pytest.CaptureFixture[str]) -> None:
    assert check("--base", "mock://") == 0
    out = capsys.readouterr().out
    assert "model: MockBase" in out
    assert "state: ok" in out
    assert "odometry: x=0.000 m" in out
    assert "moving" not in out


def test_mock_base_moves_then_stops(capsys: pytest.CaptureFixture[str]) -> None:
    assert check("--base", "mock://", "--move", "--seconds", "0.3", "--speed-mps", "0.1") == 0
    out = capsys.readouterr().out
    travelled = float(re.search(r"travelled ([\d.]+) m", out).group(1))  # type: ignore[union-attr]
    assert travelled == pytest.approx(0.03, abs=0.015)
    assert out.strip().splitlines()[-1].endswith("v=0.000 m/s  w=0.000 rad/s")


def test_roboclaw_check_does_not_turn_the_wheels(
    emu: RoboClawEmulator, capsys: pytest.CaptureFixture[str]
) -> None:
    assert check("--base", f"roboclaw://{emu.port}?timeout_ms=100") == 0
    out = capsys.readouterr().out
    assert f"firmware: {emu.firmware}" in out
    assert "state: ok" in out
    assert "odometry:" in out
    assert moving_writes(emu) == []


def test_roboclaw_move_turns_the_wheels_and_leaves_them_stopped(
    emu: RoboClawEmulator, capsys: pytest.CaptureFixture[str]
) -> None:
    spec = f"roboclaw://{emu.port}?timeout_ms=100"
    assert check("--base", spec, "--move", "--seconds", "0.3") == 0
    assert "stopped: travelled" in capsys.readouterr().out
    assert len(moving_writes(emu)) >= 3  # commanded repeatedly, not once
    assert emu.target_cps == (0, 0)
    assert emu.speed_cps == (0.0, 0.0)
    left, right = emu.encoder_counts
    assert left > 0 and right > 0


def test_bad_spec_is_one_line_and_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert check("--base", "roboclaw:///dev/ttyACM0?adress=128") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "did you mean 'address'" in err[0]
    assert check("--base", "nonsense") == 2
    assert check("--base", "mock://", "--move", "--speed-mps", "2") == 2


def test_bad_robot_is_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert check("--base", "mock://", "--robot", "/nonexistent/robot.yaml") == 2
    assert "file not found" in capsys.readouterr().err


def test_missing_device_is_a_device_fault(capsys: pytest.CaptureFixture[str]) -> None:
    assert check("--base", "roboclaw:///dev/does-not-exist-roboclaw") == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "DriverDisconnectedError" in err[0]


def test_silent_controller_is_a_device_fault(
    emu: RoboClawEmulator, capsys: pytest.CaptureFixture[str]
) -> None:
    emu.silent = True
    assert check("--base", f"roboclaw://{emu.port}?timeout_ms=20&retries=0") == 1
    err = capsys.readouterr().err
    assert "DriverTimeoutError" in err and "packet serial mode" in err
