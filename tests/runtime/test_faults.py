"""Each runtime fault ends in a controlled stop (or a refusal to start), one log line,
and a recording that is still readable: the mocked base and the emulated RoboClaw."""

from __future__ import annotations

import dataclasses
import math
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from escort_robot import cli
from escort_robot.clock import MonotonicClock
from escort_robot.config import Config
from escort_robot.config_load import load_config
from escort_robot.hardware import (
    MockBase,
    MockBaseConfig,
    MotorDriver,
    RecordingPrompter,
    open_base,
    open_camera,
)
from escort_robot.hardware import registry as registry_module
from escort_robot.hardware.bases.roboclaw import register as register_roboclaw
from escort_robot.motion import ExternalHeading, SpeedProfiler
from escort_robot.recording import Recorder, Recording, read_recording
from escort_robot.runtime.bench_runtime import StandInPerception
from escort_robot.runtime.control_stack import ControlStack, TickRecord
from escort_robot.runtime.realtime import RunResult, Runtime, RuntimeOptions
from escort_robot.types import Mode
from tests.hardware.roboclaw_emulator import RoboClawEmulator

SMALL = {
    "robot": {"camera": {"width_px": 160, "height_px": 120}},
    "venue": {"limits": {"normal": {"linear": {"acceleration": 0.8, "jerk": 2.0}}}},
}
CAMERA = "mock://?fps=30&width=160&height=120"
MOVING_MPS = 0.15  # the robot is this fast before each fault


@pytest.fixture(autouse=True)
def info_logs(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level("INFO")


@dataclass
class Outcome:
    cfg: Config
    result: RunResult
    ticks: list[TickRecord]
    recording: Recording
    runtime: Runtime


RT_PRIORITY = 50 if hasattr(os, "geteuid") and os.geteuid() == 0 else 0


def escort_until_fault(
    tmp_path: Path,
    *,
    camera: str = CAMERA,
    base: Callable[[Config, MonotonicClock], MotorDriver] | None = None,
    perception: StandInPerception | None = None,
    inject: Callable[[Runtime], None] | None = None,
    after_fault_s: float = 0.3,
) -> Outcome:
    """Escort a stand-in subject; once moving, ``inject`` the fault (or wait for the
    camera's own); run on ``after_fault_s``; stop; read the recording back."""
    cfg = load_config(overrides=SMALL)
    clock = MonotonicClock()
    if base is None:
        mock_cfg = dataclasses.replace(MockBaseConfig.from_robot(cfg.robot), watchdog_s=0.25)
        driver: MotorDriver = MockBase(mock_cfg, clock)
    else:
        driver = base(cfg, clock)
    stack = ControlStack(cfg, driver, clock, ExternalHeading(), RecordingPrompter())
    ticks: list[TickRecord] = []
    stack.listeners.append(ticks.append)
    path = tmp_path / "run.mcap"
    runtime = Runtime(
        stack,
        open_camera(camera, clock),
        perception or StandInPerception(cfg.robot.camera),
        recorder=Recorder(path, cfg.recording),
        # As on the robot: the control thread under SCHED_FIFO where permitted, so the
        # braking timed here on the real clock is the controller's, not the scheduler's.
        options=RuntimeOptions(control_priority=RT_PRIORITY),
    )
    runtime.start()
    try:
        assert wait_for(lambda: moving(ticks), 5.0), "the robot never got going"
        if inject is not None:
            inject(runtime)
        assert wait_for(lambda: bool(ticks) and ticks[-1].decision.mode is Mode.FAULT, 5.0)
        time.sleep(after_fault_s)
    finally:
        result = runtime.close()
    return Outcome(cfg, result, ticks, read_recording(path), runtime)


def wait_for(pred: Callable[[], bool], timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.005)
    return pred()


def moving(ticks: list[TickRecord]) -> bool:
    return bool(ticks) and ticks[-1].command.twist.linear_mps > MOVING_MPS


def fault_lines(caplog: pytest.LogCaptureFixture, source: str) -> list[str]:
    return [
        r.getMessage() for r in caplog.records if r.getMessage().startswith(f"fault from {source}")
    ]


def fault_stamp(out: Outcome) -> float:
    """When the behaviours latched FAULT (it stays latched to the end)."""
    i_fault = next(i for i, t in enumerate(out.ticks) if t.decision.mode is Mode.FAULT)
    assert all(t.decision.mode is Mode.FAULT for t in out.ticks[i_fault:])
    return out.ticks[i_fault].stamp_s


def braked_within_stopping_time(out: Outcome) -> float:
    """Ticks from FAULT to a zero command: within the emergency braking time (+2 ticks).
    Returns the fault tick's stamp."""
    fault_s = fault_stamp(out)
    ticks = out.ticks
    i_fault = next(i for i, t in enumerate(ticks) if t.stamp_s == fault_s)
    i_zero = next(i for i in range(i_fault, len(ticks)) if ticks[i].command.twist.linear_mps == 0)
    assert i_zero - i_fault <= math.ceil(brake_s(out) * out.cfg.control.rate_hz) + 2
    return fault_s


def brake_s(out: Outcome) -> float:
    i_fault = next(i for i, t in enumerate(out.ticks) if t.decision.mode is Mode.FAULT)
    before = out.ticks[i_fault - 1].command
    axis = out.cfg.effective_limits().emergency.linear
    return SpeedProfiler.braking_time_s(before.twist.linear_mps, before.linear_accel_mps2, axis)


def recording_kept_everything(out: Outcome, source: str, *, braked: bool = True) -> None:
    rec = out.recording
    assert rec.truncated is None and rec.config is not None
    assert len(rec.ticks) == len(out.ticks)  # every tick, up to the last
    if braked:
        assert rec.ticks[-1].command.twist.linear_mps == 0.0
    assert rec.frames and rec.events[-1].kind == "stop"
    recorded = rec.reported_faults + [f for t in rec.ticks for f in t.faults]
    assert any(f.source == source for f in recorded)


def mock_of(runtime: Runtime) -> MockBase:
    base = runtime.stack.driver
    assert isinstance(base, MockBase)
    return base


def mock_base_stopped(out: Outcome, fault_s: float, within_s: float) -> None:
    base = mock_of(out.runtime)
    at_rest = [s for s in base.history if s.stamp_s >= fault_s and s.actual.linear_mps == 0.0]
    assert at_rest and at_rest[0].stamp_s - fault_s <= within_s
    assert base.true_odometry().linear_mps == 0.0


# ------------------------------------------------------------------------- camera


def test_camera_unplugged_mid_run(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    out = escort_until_fault(tmp_path, camera=f"{CAMERA}&vanish_at=25", after_fault_s=0.5)
    (line,) = fault_lines(caplog, "camera")
    assert "camera lost" in line and "vanished at frame 25" in line
    fault_s = braked_within_stopping_time(out)
    mock_base_stopped(out, fault_s, brake_s(out) + 0.1)
    assert out.result.counters["camera_reconnects"] == 1  # reopened; still halted
    assert "camera reconnected after 1 attempt(s)" in caplog.text
    recording_kept_everything(out, "camera")
    assert out.recording.frames[-1].stamp_s > fault_s  # frames recorded after it came back


def test_frozen_frames(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    cfg = load_config(overrides=SMALL)
    perception = StandInPerception(cfg.robot.camera)
    out = escort_until_fault(tmp_path, camera=f"{CAMERA}&freeze_at=25", perception=perception)
    (line,) = fault_lines(caplog, "camera")
    assert "frozen:" in line and "repeated frames" in line
    braked_within_stopping_time(out)
    c = out.result.counters
    assert c["frames_repeated"] > 5
    assert perception.frames <= 25  # no repeated image reached perception
    recording_kept_everything(out, "camera")


# -------------------------------------------------------------------------- perception


def test_an_exception_inside_perception(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    cfg = load_config(overrides=SMALL)
    perception = StandInPerception(cfg.robot.camera)

    def fail_now(runtime: Runtime) -> None:
        perception.fail_at_frame = 0

    out = escort_until_fault(tmp_path, perception=perception, inject=fail_now)
    (line,) = fault_lines(caplog, "perception")
    assert "RuntimeError: stand-in perception failed on purpose" in line
    fault_s = braked_within_stopping_time(out)
    # The camera thread kept reading and the recording kept its frames.
    assert out.result.counters["frames_read"] > perception.frames + 10
    assert sum(f.stamp_s > fault_s for f in out.recording.frames) >= 3
    recording_kept_everything(out, "perception")


def test_an_exception_in_the_network_stage(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    from escort_robot.runtime.bench_runtime import StagedStandInPerception

    cfg = load_config(overrides=SMALL)
    perception = StagedStandInPerception(cfg.robot.camera)

    def fail_now(runtime: Runtime) -> None:
        assert runtime.perception_worker.stages == 2
        perception.fail_in_network = True

    out = escort_until_fault(tmp_path, perception=perception, inject=fail_now)
    (line,) = fault_lines(caplog, "perception")
    assert "RuntimeError: network pass failed on purpose" in line
    fault_s = braked_within_stopping_time(out)
    assert sum(f.stamp_s > fault_s for f in out.recording.frames) >= 3
    recording_kept_everything(out, "perception")


# -------------------------------------------------------------------------- the base


def set_base_fault(**options: float) -> Callable[[Runtime], None]:
    """Switch the mock base's fault knobs now (the robot is already moving)."""

    def inject(runtime: Runtime) -> None:
        base = mock_of(runtime)
        base.config = dataclasses.replace(base.config, **options)

    return inject


@pytest.mark.parametrize(
    ("knob", "error"),
    [("drop_probability", "DriverTimeoutError"), ("garbage_probability", "ProtocolError")],
)
def test_a_mock_base_that_stops_acknowledging_or_sends_garbage(
    tmp_path: Path, knob: str, error: str, caplog: pytest.LogCaptureFixture
) -> None:
    # Every command is lost or its reply garbled: nothing reaches the base (a failed
    # command is never applied), so its own watchdog must stop it.
    out = escort_until_fault(tmp_path, inject=set_base_fault(**{knob: 1.0}), after_fault_s=0.6)
    (line,) = fault_lines(caplog, "driver")
    assert error in line
    fault_s = braked_within_stopping_time(out)
    base = mock_of(out.runtime)
    assert [e for e in base.events if e.kind == "watchdog"]
    speed_mps = max(t.command.twist.linear_mps for t in out.ticks)
    limit_s = base.config.watchdog_s + speed_mps / base.config.brake_decel_mps2 + 0.1
    mock_base_stopped(out, fault_s, limit_s)
    recording_kept_everything(out, "driver")


@pytest.fixture
def emu(monkeypatch: pytest.MonkeyPatch) -> Iterator[RoboClawEmulator]:
    monkeypatch.setattr(registry_module, "_BASES", dict(registry_module._BASES))
    register_roboclaw()
    with RoboClawEmulator() as e:
        yield e


def roboclaw(emu: RoboClawEmulator) -> Callable[[Config, MonotonicClock], MotorDriver]:
    def build(cfg: Config, clock: MonotonicClock) -> MotorDriver:
        return open_base(f"roboclaw://{emu.port}?timeout_ms=20&retries=1", clock, cfg.robot)

    return build


def wheels_stopped_by(emu: RoboClawEmulator, fault_s: float) -> float:
    """Seconds from the fault until the emulated wheels stood still for good."""
    assert emu.speed_cps == (0.0, 0.0)
    turning = [w for w in emu.wheels if w.stamp_s >= fault_s and (w.m1_cps or w.m2_cps)]
    return (turning[-1].stamp_s if turning else fault_s) - fault_s


def test_roboclaw_camera_unplugged(tmp_path: Path, emu: RoboClawEmulator) -> None:
    out = escort_until_fault(tmp_path, camera=f"{CAMERA}&vanish_at=25", base=roboclaw(emu))
    fault_s = braked_within_stopping_time(out)
    # The controller ramps at its own (higher) acceleration behind the command.
    assert wheels_stopped_by(emu, fault_s) <= brake_s(out) + 0.15
    recording_kept_everything(out, "camera")


@pytest.mark.parametrize("fault", ["silent", "garbage"])
def test_roboclaw_that_stops_acknowledging_or_sends_garbage(
    tmp_path: Path, emu: RoboClawEmulator, fault: str, caplog: pytest.LogCaptureFixture
) -> None:
    def inject(runtime: Runtime) -> None:
        if fault == "silent":
            emu.silent = True
        else:
            emu.corrupt_probability = 1.0

    out = escort_until_fault(tmp_path, base=roboclaw(emu), inject=inject)
    (line,) = fault_lines(caplog, "driver")
    assert ("no reply within" if fault == "silent" else "no valid reply") in line
    fault_s = fault_stamp(out)
    # Commands still reach the wheels (only the replies are lost or garbled): from the
    # first failed transaction only zero is sent, and the controller's ramp brakes.
    assert wheels_stopped_by(emu, fault_s) <= brake_s(out)
    assert "only zero goes to the base until a reset" in caplog.text
    # The recording shows what went out: zero from the fault on.
    recording_kept_everything(out, "driver", braked=True)
    after = [t for t in out.recording.ticks if t.stamp_s > fault_s]
    assert after and all(t.command.twist.linear_mps == 0.0 for t in after)


# ------------------------------------------------------------------ refusals to start


@pytest.fixture
def run_command(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> list[str]:
    if "run" not in cli.COMMAND_MODULES:
        monkeypatch.setattr(cli, "COMMAND_MODULES", (*cli.COMMAND_MODULES, "run"))
    monkeypatch.setattr(registry_module, "_CAMERAS", dict(registry_module._CAMERAS))
    robot = tmp_path / "robot.yaml"
    robot.write_text("name: test\ncamera:\n  width_px: 160\n  height_px: 120\n")
    return ["run", "--robot", str(robot), "--camera", CAMERA, "--base", "mock://"]


def test_a_model_that_fails_to_load(
    tmp_path: Path, run_command: list[str], caplog: pytest.LogCaptureFixture
) -> None:
    model = tmp_path / "model"
    model.mkdir()
    (model / "model.json").write_text("{ broken")
    (model / "model.safetensors").write_bytes(b"\x00 not a safetensors file")
    record = tmp_path / "run.mcap"
    assert cli.main([*run_command, "--model", str(model), "--record", str(record)]) == 3
    (line,) = [r.getMessage() for r in caplog.records if r.levelname == "ERROR"]
    assert line.startswith(f"refusing to start: the model in {model} failed to load: ")
    assert "model.json" in line  # names the file at fault
    assert not record.exists()  # refused before anything was opened


def test_a_venue_config_with_an_error(
    tmp_path: Path, run_command: list[str], caplog: pytest.LogCaptureFixture
) -> None:
    venue = tmp_path / "venue.yaml"
    venue.write_text("escort:\n  cruise_speed_mps: 9.0\n")
    args = [*run_command, "--venue", str(venue), "--perception", "scripted"]
    assert cli.main(args) == 2
    (line,) = [r.getMessage() for r in caplog.records if r.levelname == "ERROR"]
    assert line.startswith("refusing to start: configuration invalid:")
    assert str(venue) in line and "escort.cruise_speed_mps" in line


def test_shutdown_outlives_a_driver_that_raises_something_unexpected(
    caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The exit path's last stop is best effort: a third-party driver's own bug (not a
    HardwareError) is logged, never raised out of the control thread's ``finally``."""
    cfg = load_config(overrides=SMALL)
    clock = MonotonicClock()
    base = MockBase(MockBaseConfig.from_robot(cfg.robot), clock)

    def broken_stop() -> None:
        raise RuntimeError("driver bug")

    monkeypatch.setattr(base, "stop", broken_stop)
    stack = ControlStack(cfg, base, clock, ExternalHeading(), RecordingPrompter())
    stack.shutdown()
    assert "stop on shutdown failed (RuntimeError: driver bug)" in caplog.text
