"""A configuration that can never run exits 2 (systemd does not restart it), never 1."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from escort_robot import cli
from escort_robot.clock import Clock, MonotonicClock
from escort_robot.config import RobotConfig
from escort_robot.config_load import load_config
from escort_robot.hardware import MockBase, MockBaseConfig, Spec
from escort_robot.hardware import registry as registry_module
from escort_robot.hardware.bases.roboclaw import open_roboclaw, register
from escort_robot.hardware.errors import DeviceConfigError
from escort_robot.hardware.spec import parse_spec
from tests.hardware.roboclaw_emulator import RoboClawEmulator

CAMERA = "mock://?fps=30&width=160&height=120"
# Valid on its own: 10 M counts a turn on a 1 cm wheel is 1.6e8 counts/m; at 50 m/s^2
# the RoboClaw's acceleration would be 8e9 counts/s^2, past its unsigned 32-bit register.
FINE_COUNTS = "kinematics:\n  wheel_radius_m: 0.01\n  encoder_counts_per_rev: 10000000\n"


@pytest.fixture(autouse=True)
def _commands(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in ("run", "base"):
        if name not in cli.COMMAND_MODULES:
            monkeypatch.setattr(cli, "COMMAND_MODULES", (*cli.COMMAND_MODULES, name))
    monkeypatch.setattr(registry_module, "_CAMERAS", dict(registry_module._CAMERAS))
    monkeypatch.setattr(registry_module, "_BASES", dict(registry_module._BASES))


@pytest.fixture
def emu() -> Iterator[RoboClawEmulator]:
    with RoboClawEmulator() as e:
        yield e


def _robot(tmp_path: Path, extra: str) -> Path:
    path = tmp_path / "robot.yaml"
    path.write_text("name: test\ncamera:\n  width_px: 160\n  height_px: 120\n" + extra)
    return path


def test_registers_the_driver_cannot_hold_are_a_configuration_error(
    tmp_path: Path, emu: RoboClawEmulator
) -> None:
    cfg = load_config(robot=_robot(tmp_path, FINE_COUNTS))
    spec = parse_spec(f"roboclaw://{emu.port}?accel_mps2=50")
    with pytest.raises(DeviceConfigError, match="32-bit register"):
        open_roboclaw(spec, MonotonicClock(), cfg.robot)


def test_run_exits_2_not_1_on_a_configuration_the_base_cannot_run(
    tmp_path: Path, emu: RoboClawEmulator, caplog: pytest.LogCaptureFixture
) -> None:
    register()
    args = [
        "run",
        "--robot",
        str(_robot(tmp_path, FINE_COUNTS)),
        "--camera",
        CAMERA,
        "--base",
        f"roboclaw://{emu.port}?accel_mps2=50&timeout_ms=100",
        "--perception",
        "scripted",
        "--max-frames",
        "3",
    ]
    assert cli.main(args) == 2
    (line,) = [r.getMessage() for r in caplog.records if r.levelname == "ERROR"]
    assert line.startswith("refusing to start: configuration the device cannot run:")
    assert "encoder_counts_per_rev" in line


def test_base_check_exits_2_on_it_too(
    tmp_path: Path, emu: RoboClawEmulator, capsys: pytest.CaptureFixture[str]
) -> None:
    robot = _robot(tmp_path, FINE_COUNTS)
    base = f"roboclaw://{emu.port}?accel_mps2=50&timeout_ms=100"
    assert cli.main(["base", "check", "--robot", str(robot), "--base", base]) == 2
    assert "32-bit register" in capsys.readouterr().err


def test_absurd_intrinsics_are_refused_before_the_control_loop_runs(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    robot = _robot(tmp_path, "  fx_px: 1.0e-300\n")
    args = ["run", "--robot", str(robot), "--camera", CAMERA, "--base", "mock://"]
    assert cli.main([*args, "--perception", "scripted", "--max-frames", "3"]) == 2
    (line,) = [r.getMessage() for r in caplog.records if r.levelname == "ERROR"]
    assert "robot.camera.fx_px" in line


class _OverflowingBase(MockBase):
    """A third-party driver that finds, at connect, a number its device cannot take."""

    def connect(self) -> None:
        raise OverflowError("speed register overflow: 4e12 counts/s")


def test_any_driver_refusing_numbers_at_connect_exits_2(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    def factory(spec: Spec, clock: Clock, robot: RobotConfig | None) -> MockBase:
        return _OverflowingBase(MockBaseConfig.from_robot(robot), clock)

    registry_module.register_base_scheme("overflowing", factory)
    robot = _robot(tmp_path, "")
    args = ["run", "--robot", str(robot), "--camera", CAMERA, "--base", "overflowing://"]
    assert cli.main([*args, "--perception", "scripted", "--max-frames", "3"]) == 2
    (line,) = [r.getMessage() for r in caplog.records if r.levelname == "ERROR"]
    assert "cannot run with this configuration: OverflowError" in line
