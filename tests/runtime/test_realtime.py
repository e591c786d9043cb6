"""The threaded runtime: hand-offs and their counters, braking on stop and on signals, `run`."""

from __future__ import annotations

import math
import os
import select
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from escort_robot import cli
from escort_robot.clock import MonotonicClock
from escort_robot.config import Config
from escort_robot.config_load import load_config
from escort_robot.hardware import MockBase, MockBaseConfig, RecordingPrompter, open_camera
from escort_robot.hardware import registry as registry_module
from escort_robot.motion import ExternalHeading, SpeedProfiler
from escort_robot.recording import Recorder, read_recording
from escort_robot.runtime.bench_runtime import StagedStandInPerception, StandInPerception
from escort_robot.runtime.control_stack import ControlStack, TickRecord
from escort_robot.runtime.realtime import Runtime, RuntimeOptions, stop_on_signals
from escort_robot.types import BoxPx, Mode, Observation, OperatorCommand

# Small frames; the robot's own (quicker) normal ramps, so that runs stay short.
SMALL = {
    "robot": {"camera": {"width_px": 160, "height_px": 120}},
    "venue": {"limits": {"normal": {"linear": {"acceleration": 0.8, "jerk": 2.0}}}},
}
CAMERA = "mock://?fps=30&width=160&height=120"
ROBOT_YAML = "name: test\ncamera:\n  width_px: 160\n  height_px: 120\n"


@dataclass
class Rig:
    cfg: Config
    runtime: Runtime
    base: MockBase
    ticks: list[TickRecord]
    perception: StandInPerception
    path: Path


def make_rig(
    tmp_path: Path,
    perception_cost_s: float = 0.0,
    perception: StandInPerception | None = None,
    **runtime_options: Any,
) -> Rig:
    cfg = load_config(overrides=SMALL)
    clock = MonotonicClock()
    base = MockBase(MockBaseConfig.from_robot(cfg.robot), clock)
    stack = ControlStack(cfg, base, clock, ExternalHeading(), RecordingPrompter())
    ticks: list[TickRecord] = []
    stack.listeners.append(ticks.append)
    path = tmp_path / "run.mcap"
    perception = perception or StandInPerception(cfg.robot.camera, cost_s=perception_cost_s)
    runtime = Runtime(
        stack,
        open_camera(CAMERA, clock),
        perception,
        recorder=Recorder(path, cfg.recording),
        **runtime_options,
    )
    return Rig(cfg, runtime, base, ticks, perception, path)


# For tests of hand-offs, not of the camera watchdog: a loaded CI machine once paused
# the camera thread 0.42 s, past the default stall limit (max_perception_age_s), and the
# watchdog's fault stopped the robot before the test saw it move.
PATIENT_CAMERA = RuntimeOptions(camera_stall_s=2.0)


def wait_for(pred: Callable[[], bool], timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.01)
    return pred()


def speed(rig: Rig) -> float:
    return rig.base.true_odometry().linear_mps


def test_escorts_a_subject_and_counts_every_hand_off(tmp_path: Path) -> None:
    # 20 fps of perception, 30 fps camera
    rig = make_rig(tmp_path, perception_cost_s=0.05, options=PATIENT_CAMERA)
    rig.runtime.start()
    try:
        assert wait_for(lambda: speed(rig) > 0.15, 5.0)
    finally:
        result = rig.runtime.close()
    assert Mode.ESCORTING in {t.decision.mode for t in rig.ticks}
    c = result.counters
    assert c["frames_dropped_before_perception"] > 0  # perception is slower than the camera
    new_frames = c["frames_read"] - c["frames_repeated"]
    handed = c["frames_perceived"] + c["frames_dropped_before_perception"]
    assert handed in (new_frames, new_frames - 1)  # at most one left in the mailbox
    assert 0 < c["observations_used"] <= c["frames_perceived"]
    lat = list(rig.runtime.latencies)
    assert len(lat) == c["observations_used"]
    assert all(x.capture_s <= x.observed_s <= x.command_s for x in lat)
    assert all(x.observed_s - x.capture_s >= 0.05 for x in lat)  # the perception's cost
    indices = [x.frame_index for x in lat]
    assert indices == sorted(set(indices))
    assert result.faults == [] and result.at_rest


class WatchfulPerception(StandInPerception):
    """The stand-in, keeping the tracker's predicted box and the base's speed it was
    handed for each frame."""

    predicted: list[BoxPx | None]
    ego_speeds: list[float | None]

    def process(
        self,
        image_bgr: np.ndarray,
        stamp_s: float,
        frame_index: int,
        predicted_box: BoxPx | None = None,
        ego_speed_mps: float | None = None,
    ) -> Observation:
        self.predicted.append(predicted_box)
        self.ego_speeds.append(ego_speed_mps)
        return super().process(image_bgr, stamp_s, frame_index, predicted_box)


def test_two_perception_stages_run_the_network_beside_the_rest_in_frame_order(
    tmp_path: Path,
) -> None:
    cfg = load_config(overrides=SMALL)
    perception = StagedStandInPerception(cfg.robot.camera, net_s=0.02)
    rig = make_rig(tmp_path, perception=perception, options=PATIENT_CAMERA)
    assert rig.runtime.perception_worker.stages == 2  # chosen: it can, and 2+ cores
    before_switch_s = sys.getswitchinterval()
    rig.runtime.start()
    try:
        # The control thread gets the GIL within 0.5 ms while perception runs Python.
        assert sys.getswitchinterval() == pytest.approx(0.0005)
        assert wait_for(lambda: speed(rig) > 0.15, 5.0)
    finally:
        result = rig.runtime.close()
    assert sys.getswitchinterval() == pytest.approx(before_switch_s)  # restored at close
    assert perception.network_threads == {"escort-network"}
    assert perception.finish_threads == {"escort-perception"}
    indices = [i for i, _ in perception.finished]
    assert len(indices) > 10 and indices == sorted(set(indices))  # each once, in order
    c = result.counters
    assert c["frames_perceived"] == len(perception.finished)
    assert Mode.ESCORTING in {t.decision.mode for t in rig.ticks}
    assert result.faults == [] and result.at_rest
    # One stage: the same perception, whole frames on the perception thread.
    single = StagedStandInPerception(cfg.robot.camera)
    (tmp_path / "one").mkdir()
    (tmp_path / "two").mkdir()
    one = make_rig(tmp_path / "one", perception=single, options=RuntimeOptions(perception_stages=1))
    assert one.runtime.perception_worker.stages == 1
    one.runtime.close()
    with pytest.raises(ValueError, match="network_pass"):
        make_rig(tmp_path / "two", options=RuntimeOptions(perception_stages=2))  # stand-in


class PassEnrollingPerception(StagedStandInPerception):
    """Two stages that can enrol from a network pass (as EscortPerception can while the
    pass holds the real detector's boxes of its own frame); ``own`` says whether it can."""

    def __init__(self, *args: Any, own: bool, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.own = own
        self.enrolled_from: list[str] = []

    def enrol_pass(self, net: Any) -> bool | None:
        if not self.own:
            return None
        self.enrolled_from.append("pass")
        return True

    def enrol(self, image_bgr: np.ndarray, box: BoxPx | None = None) -> bool:
        self.enrolled_from.append("frame")
        return True


@pytest.mark.parametrize(("own", "expected"), [(True, ["pass"]), (False, ["frame"])])
def test_enrolment_reuses_the_frames_network_pass_when_it_can(
    tmp_path: Path, own: bool, expected: list[str]
) -> None:
    """Enrolling on the frame would run its network a second time while stage 1 goes
    on: the bench saw one frame dropped between the stages at every start."""
    cfg = load_config(overrides=SMALL)
    perception = PassEnrollingPerception(cfg.robot.camera, net_s=0.005, own=own)
    rig = make_rig(tmp_path, perception=perception, options=PATIENT_CAMERA)
    assert rig.runtime.perception_worker.stages == 2
    rig.runtime.start()
    try:
        assert wait_for(lambda: speed(rig) > 0.1, 5.0)
    finally:
        rig.runtime.close()
    assert perception.enrolled_from == expected
    assert rig.runtime.stack.reference_captured


def test_the_operator_start_enrols_the_escortee_then_escorts(tmp_path: Path) -> None:
    cfg = load_config(overrides=SMALL)
    perception = WatchfulPerception(cfg.robot.camera)
    perception.predicted, perception.ego_speeds = [], []
    shown: list[tuple[np.ndarray, Observation | None]] = []
    rig = make_rig(
        tmp_path,
        perception=perception,
        options=RuntimeOptions(start="operator"),
        frame_sink=lambda image, obs: shown.append((image, obs)),
    )
    stack = rig.runtime.stack
    rig.runtime.start()
    try:
        assert wait_for(lambda: len(shown) >= 5, 3.0)  # the operator view gets frames
        assert stack.mode is Mode.IDLE and not stack.reference_captured and speed(rig) == 0.0
        rig.runtime.arm_enrolment()  # what the operator view's Start does, then START
        stack.operator(OperatorCommand.START)
        assert wait_for(lambda: speed(rig) > 0.1, 5.0)
        assert stack.reference_captured
    finally:
        rig.runtime.close()
    assert any(obs is not None and obs.subject is not None for _, obs in shown)
    # Once tracking, perception is told where the escortee should be: the stand-in's box.
    boxes = [b for b in perception.predicted if b is not None]
    assert boxes and abs(boxes[-1].centre_x_px - perception.box.centre_x_px) < 8.0
    assert abs(boxes[-1].y2_px - perception.box.y2_px) < 12.0
    # And how fast the base was moving (the action head's ego input): at rest before
    # START, moving once the escort was under way.
    assert perception.ego_speeds[0] == 0.0
    assert max(s for s in perception.ego_speeds if s is not None) > 0.02


def stopping_ticks(cfg: Config, record: TickRecord, emergency: bool) -> int:
    limits = cfg.effective_limits()
    axis = (limits.emergency if emergency else limits.normal).linear
    t_s = SpeedProfiler.braking_time_s(
        record.command.twist.linear_mps, record.command.linear_accel_mps2, axis
    )
    return math.ceil(t_s * cfg.control.rate_hz) + 2


def test_sigterm_brakes_to_zero_on_the_normal_profile_before_exit(tmp_path: Path) -> None:
    rig = make_rig(tmp_path)

    def send_sigterm_once_moving() -> None:
        if wait_for(lambda: speed(rig) > 0.2, 5.0):
            os.kill(os.getpid(), signal.SIGTERM)
        else:
            rig.runtime.request_stop("never moved")

    before = signal.getsignal(signal.SIGTERM)
    killer = threading.Thread(target=send_sigterm_once_moving, daemon=True)
    with stop_on_signals(rig.runtime):
        killer.start()
        result = rig.runtime.run()
    killer.join(1.0)
    assert signal.getsignal(signal.SIGTERM) is before  # handlers restored
    assert result.stop_reason == "SIGTERM received" and result.at_rest
    assert result.last_command is not None and result.last_command.twist.linear_mps == 0.0
    # A controlled stop: cancelled to idle, within the normal-profile braking time,
    # never decelerating harder than the normal limit.
    ticks = rig.ticks
    i_stop = next(i for i, t in enumerate(ticks) if t.decision.mode is Mode.IDLE and i > 5)
    i_zero = next(i for i in range(i_stop, len(ticks)) if ticks[i].command.twist.linear_mps == 0)
    assert i_zero - i_stop <= stopping_ticks(rig.cfg, ticks[i_stop - 1], emergency=False)
    normal_a = rig.cfg.effective_limits().normal.linear.acceleration
    assert max(abs(t.command.linear_accel_mps2) for t in ticks[i_stop:]) <= normal_a + 1e-6
    last = rig.base.history[-1]
    assert last.kind == "stop" and last.actual.linear_mps == 0.0
    rec = read_recording(rig.path)
    assert rec.truncated is None and rec.ticks[-1].command.twist.linear_mps == 0.0
    assert rec.events[-1].kind == "stop" and "SIGTERM" in rec.events[-1].text


def test_a_second_signal_stops_the_base_at_once(tmp_path: Path) -> None:
    rig = make_rig(tmp_path)
    rig.runtime.start()
    try:
        assert wait_for(lambda: speed(rig) > 0.3, 5.0)
        rig.runtime.request_stop("SIGINT received", hurry=True)
        rig.runtime.request_stop("SIGINT received", hurry=True)
    finally:
        result = rig.runtime.close()
    # The profile had no time to brake; driver.stop() sent zero and the base took it.
    assert result.last_command is not None and result.last_command.twist.linear_mps > 0.1
    assert not result.at_rest
    last = rig.base.history[-1]
    assert last.commanded.linear_mps == 0.0 and last.actual.linear_mps == 0.0


# --------------------------------------------------------------------- the command


@pytest.fixture
def run_command(monkeypatch: pytest.MonkeyPatch) -> None:
    if "run" not in cli.COMMAND_MODULES:  # until the lead lists it
        monkeypatch.setattr(cli, "COMMAND_MODULES", (*cli.COMMAND_MODULES, "run"))
    monkeypatch.setattr(registry_module, "_CAMERAS", dict(registry_module._CAMERAS))
    monkeypatch.setattr(registry_module, "_BASES", dict(registry_module._BASES))


def robot_file(tmp_path: Path) -> Path:
    path = tmp_path / "robot.yaml"
    path.write_text(ROBOT_YAML)
    return path


def write_clip(path: Path, n: int = 30) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 30.0, (160, 120))
    for i in range(n):
        img = np.full((120, 160, 3), 40, np.uint8)
        img[:, (4 * i) % 150 : (4 * i) % 150 + 6] = 255
        writer.write(img)
    writer.release()
    return path


def test_max_frames_ends_the_run_cleanly(
    tmp_path: Path, run_command: None, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level("INFO")
    args = ["run", "--robot", str(robot_file(tmp_path)), "--camera", CAMERA, "--base", "mock://"]
    assert cli.main([*args, "--perception", "scripted", "--max-frames", "10"]) == 0
    assert "stop requested (10 frames processed)" in caplog.text
    assert "at rest; last command 0.000 m/s" in caplog.text


def test_refuses_to_start_without_a_model(
    tmp_path: Path,
    run_command: None,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import escort_robot.shipped

    # An installation without the shipped model (e.g. a slimmed wheel).
    monkeypatch.setattr(escort_robot.shipped, "SHIPPED_MODEL_DIR", tmp_path / "none")
    assert cli.main(["run", "--camera", CAMERA, "--base", "mock://"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no --model given" in err[0] and "--perception scripted" in err[0]


def test_refuses_to_start_with_a_model_whose_box_calibration_is_bad(
    tmp_path: Path, run_command: None, capsys: pytest.CaptureFixture[str]
) -> None:
    """The model folder's box_calibration.json ranges every box: a bad one is bad input
    (exit 2, one line naming the file), not a model that silently ranges long."""
    model = tmp_path / "model"
    model.mkdir()
    (model / "box_calibration.json").write_text('{"format": "escort-robot-box-calibration"}')
    args = ["run", "--camera", CAMERA, "--base", "mock://", "--model", str(model)]
    assert cli.main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "box_calibration.json" in err[0] and "format_version" in err[0]


@pytest.mark.parametrize(
    ("camera", "code", "message"),
    [
        (CAMERA, 2, "camera frames are 160x120 px but robot.camera is 1280x720 px"),
        ("v4l2:///dev/video97", 4, "cannot open the v4l2 source '/dev/video97'"),
        ("mock://?fsp=30", 2, "did you mean 'fps'"),
    ],
)
def test_refuses_cameras_it_cannot_use(
    camera: str,
    code: int,
    message: str,
    run_command: None,
    caplog: pytest.LogCaptureFixture,
    capsys: pytest.CaptureFixture[str],
) -> None:
    args = ["run", "--camera", camera, "--base", "mock://", "--perception", "scripted"]
    assert cli.main(args) == code
    assert message in caplog.text + capsys.readouterr().err


def _shim_command() -> list[str]:
    """`python -m escort_robot`, or the same CLI with `run` listed until the lead adds it."""
    if "run" in cli.COMMAND_MODULES:
        return [sys.executable, "-m", "escort_robot"]
    code = (
        "import sys; from escort_robot import cli; "
        "cli.COMMAND_MODULES = (*cli.COMMAND_MODULES, 'run'); sys.exit(cli.main())"
    )
    return [sys.executable, "-c", code]


def test_the_command_brakes_and_exits_cleanly_on_sigint_and_sigterm(tmp_path: Path) -> None:
    clip = write_clip(tmp_path / "clip.avi")
    robot = robot_file(tmp_path)
    procs: dict[signal.Signals, subprocess.Popen[str]] = {}
    lines: dict[signal.Signals, list[str]] = {}
    try:
        for signum in (signal.SIGINT, signal.SIGTERM):  # both at once: half the wait
            cmd = [*_shim_command(), "run", "--robot", str(robot), "--base", "mock://"]
            cmd += ["--camera", f"file://{clip}?loop=1", "--perception", "scripted"]
            cmd += ["--record", str(tmp_path / f"{signum.name}.mcap"), "--prompter", "log"]
            procs[signum] = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
            lines[signum] = []
        end = time.monotonic() + 20.0
        for signum, proc in procs.items():
            assert proc.stderr is not None
            while not any("running at" in line for line in lines[signum]):
                timeout_s = max(0.0, end - time.monotonic())
                ready, _, _ = select.select([proc.stderr], [], [], timeout_s)
                assert ready and proc.poll() is None, "".join(lines[signum])
                lines[signum].append(proc.stderr.readline())
        time.sleep(0.3)  # some ticks and frames go by
        for signum, proc in procs.items():
            proc.send_signal(signum)
        for signum, proc in procs.items():
            _, rest = proc.communicate(timeout=15.0)
            lines[signum].append(rest)
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait(5.0)
    for signum, proc in procs.items():
        text = "".join(lines[signum])
        assert proc.returncode == 0, text
        assert f"stop requested ({signum.name} received): braking to zero" in text
        assert "at rest; last command 0.000 m/s 0.000 rad/s" in text
        rec = read_recording(tmp_path / f"{signum.name}.mcap")
        assert rec.truncated is None and len(rec.ticks) > 10 and rec.frames
        assert rec.ticks[-1].command.twist.linear_mps == 0.0
        assert rec.events[-1].kind == "stop" and signum.name in rec.events[-1].text


def test_run_refuses_two_perception_stages_for_a_perception_without_them(
    run_command: None, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["run", "--camera", CAMERA, "--base", "mock://", "--perception", "scripted"]
    assert cli.main([*args, "--perception-stages", "2"]) == 2
    assert "--perception-stages" in capsys.readouterr().err
