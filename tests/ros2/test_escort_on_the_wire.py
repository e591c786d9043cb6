"""A short escort through ros2:// base and camera against a ROS-speaking fake in another
process (zenoh, peer mode, tcp/127.0.0.1, no scouting; and Cyclone DDS on loopback),
beside the same escort on mock://; and the faults a ROS base can have: its publisher
vanishing, stale stamps."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest

pytest.importorskip("zenoh")
pytest.importorskip("rosbags")

from escort_robot.clock import MonotonicClock
from escort_robot.config_load import load_config
from escort_robot.hardware import (
    DriverTimeoutError,
    MockBase,
    MockBaseConfig,
    MotorDriver,
    RecordingPrompter,
    open_base,
    open_camera,
)
from escort_robot.motion import ExternalHeading
from escort_robot.runtime.bench_runtime import StandInPerception
from escort_robot.runtime.control_stack import ControlStack, TickRecord
from escort_robot.runtime.realtime import RunResult, Runtime, RuntimeOptions
from escort_robot.types import Mode

from .conftest import Peer, free_port

SMALL = {
    "robot": {"camera": {"width_px": 160, "height_px": 120, "fx_px": 80.0}},
    "venue": {"limits": {"normal": {"linear": {"acceleration": 0.8, "jerk": 2.0}}}},
}
MOVING_MPS = 0.15


@dataclass
class Escort:
    result: RunResult
    ticks: list[TickRecord]
    top_speed_mps: float


def wait_for(pred: Callable[[], bool], timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.01)
    return pred()


def escort(
    base: Callable[[MonotonicClock], MotorDriver],
    camera: str,
    inject: Callable[[], None] | None = None,
) -> Escort:
    """Escort the stand-in subject until moving; inject a fault (and wait for FAULT) or
    stop; return what the controller did."""
    cfg = load_config(overrides=SMALL)
    clock = MonotonicClock()
    stack = ControlStack(cfg, base(clock), clock, ExternalHeading(), RecordingPrompter())
    ticks: list[TickRecord] = []
    stack.listeners.append(ticks.append)
    runtime = Runtime(
        stack,
        open_camera(camera, clock),
        StandInPerception(cfg.robot.camera),
        options=RuntimeOptions(camera_stall_s=2.0),
    )
    runtime.start()
    try:
        moving = wait_for(
            lambda: bool(ticks) and ticks[-1].command.twist.linear_mps > MOVING_MPS, 8
        )
        assert moving, "the robot never got going"
        if inject is not None:
            inject()
            assert wait_for(lambda: ticks[-1].decision.mode is Mode.FAULT, 5.0)
    finally:
        result = runtime.close()
    top = max(t.command.twist.linear_mps for t in ticks)
    return Escort(result, ticks, top)


def link(port: int) -> str:
    return f"transport=zenoh&connect=tcp/127.0.0.1:{port}&mode=peer"


def assert_goes_as_on_the_mock(on_wire: Escort, peer: Peer) -> None:
    """The escort on the wire against the same escort on mock://: both escort without a
    fault and end at rest; the commands went over the wire and braked to zero there; the
    same controller reaches the same top speed (within the ramp's tick)."""
    on_mock = escort(
        lambda clock: MockBase(MockBaseConfig.from_robot(load_config().robot), clock),
        "mock://?fps=30&width=160&height=120",
    )
    for run in (on_wire, on_mock):
        modes = {t.decision.mode for t in run.ticks}
        assert Mode.ESCORTING in modes and Mode.FAULT not in modes
        assert run.result.faults == [] and run.result.at_rest
        assert run.result.counters["frames_perceived"] > 10
    assert max(v for v, _ in peer.commands()) > MOVING_MPS
    assert wait_for(lambda: peer.commands()[-1] == (0.0, 0.0), 2.0)
    assert abs(on_wire.top_speed_mps - on_mock.top_speed_mps) < 0.1


def test_an_escort_on_the_wire_goes_as_on_the_mock(start_peer: Callable) -> None:
    port = free_port()
    peer = start_peer("--listen", f"tcp/127.0.0.1:{port}", "--base", "--camera")
    on_wire = escort(
        lambda clock: open_base(f"ros2://cmd_vel?odom=odom&{link(port)}", clock),
        f"ros2://image_raw?{link(port)}&expect_width=160&expect_height=120&expect_fx=80",
    )
    assert_goes_as_on_the_mock(on_wire, peer)


def test_an_escort_over_dds_goes_as_on_the_mock(
    dds_env: dict[str, str], start_peer: Callable
) -> None:
    """The same escort over Cyclone DDS (loopback only, multicast off), base and camera
    from one peer process."""
    pytest.importorskip("cyclonedds")
    peer = start_peer("--transport", "dds", "--base", "--camera", env=dds_env)
    dds = "transport=dds&connect_timeout_s=5"
    on_wire = escort(
        lambda clock: open_base(f"ros2://cmd_vel?odom=odom&{dds}", clock),
        f"ros2://image_raw?{dds}&expect_width=160&expect_height=120&expect_fx=80",
    )
    assert_goes_as_on_the_mock(on_wire, peer)


@pytest.mark.parametrize("transport", ["zenoh", "dds"])
@pytest.mark.parametrize("fault", ["vanish", "frozen_stamps"])
def test_a_base_whose_odometry_stops_or_goes_stale_faults_and_brakes(
    fault: str,
    transport: str,
    start_peer: Callable,
    caplog: pytest.LogCaptureFixture,
    request: pytest.FixtureRequest,
) -> None:
    caplog.set_level(logging.WARNING)
    flag = "--vanish-after-s" if fault == "vanish" else "--freeze-stamps-after-s"
    if transport == "zenoh":
        port, cam_port = free_port(), free_port()
        base_link, cam_link = link(port), link(cam_port)
        start_peer("--listen", f"tcp/127.0.0.1:{cam_port}", "--camera")
        base_peer = start_peer("--listen", f"tcp/127.0.0.1:{port}", "--base", flag, "3.0")
    else:  # one DDS domain, camera and base from two processes
        pytest.importorskip("cyclonedds")
        env = request.getfixturevalue("dds_env")
        base_link = cam_link = "transport=dds&connect_timeout_s=5"
        start_peer("--transport", "dds", "--camera", env=env)
        base_peer = start_peer("--transport", "dds", "--base", flag, "3.0", env=env)
    run = escort(
        lambda clock: open_base(f"ros2://cmd_vel?{base_link}&odom_timeout_ms=200", clock),
        f"ros2://image_raw?{cam_link}",
        inject=lambda: None,  # the peer times its own fault, 3 s in
    )
    faults = [f for f in run.result.faults if f.source == "driver"]
    assert faults and "stale" in faults[0].message
    # One line for the driver's fault, however many ticks it lasted.
    lines = [r for r in caplog.records if "fault from driver" in r.getMessage()]
    assert len(lines) == 1
    # Once faulted only zero was commanded.
    first = next(i for i, t in enumerate(run.ticks) if t.decision.mode is Mode.FAULT)
    assert all(t.command.twist.linear_mps == 0.0 for t in run.ticks[first + 1 :])
    if fault == "frozen_stamps":  # still listening: the last it heard was zero
        assert wait_for(lambda: base_peer.commands()[-1] == (0.0, 0.0), 2.0)


def test_no_router_no_publisher_and_a_wrong_type_are_one_line_each(
    start_peer: Callable,
) -> None:
    clock = MonotonicClock()
    nobody = free_port()
    base = open_base(f"ros2://cmd_vel?{link(nobody)}&connect_timeout_ms=300", clock)
    with pytest.raises(Exception) as no_router:
        base.connect()
    assert "no zenoh router or peer at tcp/127.0.0.1" in str(no_router.value)

    port = free_port()
    start_peer("--listen", f"tcp/127.0.0.1:{port}", "--camera")  # no base on this peer
    base = open_base(f"ros2://cmd_vel?{link(port)}&connect_timeout_ms=500", clock)
    with pytest.raises(DriverTimeoutError) as silent:
        base.connect()
    assert "no odometry on /odom within 0.5 s" in str(silent.value)

    port = free_port()
    start_peer(
        "--listen", f"tcp/127.0.0.1:{port}", "--base", "--odom-type", "geometry_msgs/msg/Twist"
    )
    base = open_base(f"ros2://cmd_vel?{link(port)}&connect_timeout_ms=500", clock)
    with pytest.raises(DriverTimeoutError) as wrong:
        base.connect()
    assert "/odom is published as geometry_msgs/msg/Twist, expected nav_msgs/msg/Odometry" in str(
        wrong.value
    )
    for exc in (no_router.value, silent.value, wrong.value):
        assert "\n" not in str(exc)


def test_a_camera_with_no_publisher_or_a_wrong_type_is_one_line_each(
    start_peer: Callable,
) -> None:
    from escort_robot.hardware import CameraError

    clock = MonotonicClock()
    port = free_port()
    start_peer("--listen", f"tcp/127.0.0.1:{port}", "--base")  # odometry, no camera
    quick = f"{link(port)}&connect_timeout_ms=500"
    with pytest.raises(CameraError) as silent:
        open_camera(f"ros2://image_raw?{quick}", clock).connect()
    assert "no image on /image_raw within 0.5 s" in str(silent.value)
    with pytest.raises(CameraError) as wrong:  # a topic that carries something else
        open_camera(f"ros2://odom?{quick}&info=none", clock).connect()
    assert "/odom is published as nav_msgs/msg/Odometry, expected sensor_msgs/msg/Image" in str(
        wrong.value
    )
    for exc in (silent.value, wrong.value):
        assert "\n" not in str(exc)


def test_run_refuses_an_unreachable_ros_base_and_a_camera_the_robot_file_disagrees_with(
    start_peer: Callable, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """`escort-robot run`: one line and exit 4 (the device), as docs/ros2.md says; the
    camera's CameraInfo is checked against the robot file's intrinsics, which `run` fills
    in as the camera's expect_* options."""
    from escort_robot import cli

    robot = tmp_path / "robot.yaml"
    robot.write_text("name: test\ncamera:\n  width_px: 160\n  height_px: 120\n  fx_px: 100\n")
    args = ["run", "--robot", str(robot), "--perception", "scripted", "--max-frames", "30"]
    caplog.set_level(logging.ERROR)
    nobody = free_port()
    no_router = f"ros2://cmd_vel?{link(nobody)}&connect_timeout_ms=200"
    mock_camera = "mock://?fps=30&width=160&height=120"
    assert cli.main([*args, "--camera", mock_camera, "--base", no_router]) == 4
    port = free_port()
    start_peer("--listen", f"tcp/127.0.0.1:{port}", "--camera")  # CameraInfo says fx=80
    camera = f"ros2://image_raw?{link(port)}"
    assert cli.main([*args, "--camera", camera, "--base", "mock://"]) == 4
    lines = [r.getMessage() for r in caplog.records if r.levelname == "ERROR"]
    assert len(lines) == 2, lines
    assert lines[0].startswith("refusing to start: ")
    assert f"no zenoh router or peer at tcp/127.0.0.1:{nobody} within 0.2 s" in lines[0]
    assert lines[1].startswith("refusing to start: ")
    assert "CameraInfo on /camera_info says fx=80, the robot file's camera 100" in lines[1]
    assert all("\n" not in line for line in lines)
