"""A whole escort of the closed-loop simulator driven through ``ros2://`` base and camera
against the world's base and camera speaking ROS 2 from a second process (ros_peer.py
``--world``): over zenoh (peer mode, tcp/127.0.0.1, no scouting; rmw_zenoh's key layout
written with raw zenoh and rosbags) and over Cyclone DDS (loopback, multicast off). The
escort ends as it does on ``mock://``; a base that vanishes or whose stamps freeze
mid-escort faults it, one line, a controlled stop.

The loop runs on the simulator's fake clock; the wiring waits, in real time, for each
message (odometry before a tick, the command after it, each camera frame), so the run
is the same every time and the same as the one without a wire.
"""

from __future__ import annotations

import logging
import struct
import threading
import time
from collections.abc import Callable

import numpy as np
import pytest

pytest.importorskip("zenoh")
pytest.importorskip("rosbags")

from escort_robot.clock import FakeClock
from escort_robot.hardware import Frame, MockBase, MotorDriver, open_base, open_camera
from escort_robot.hardware.cameras.camera import Camera
from escort_robot.records import TickRecord
from escort_robot.sim.closed_loop import SimRun, run_scenario
from escort_robot.sim.scenario import Scenario, load_scenario
from escort_robot.types import Mode, Odometry, Twist

from .conftest import Peer, free_port

# A short walk to the goal: the escortee follows, two passers-by.
ESCORT = """
venue: mall
world: {kind: mall, seed: 1, route_length_m: 6}
escortee:
  identity: 910001
  script:
    - {kind: follow, duration_s: 40}
crowd: {count: 2, lookalikes: 0, seed: 1}
duration_s: 30
seed: 1
expect: {outcome: arrived}
"""
RENDER_WH = (320, 180)  # the oracle's own size: the frames the robot perceives in the sim
# The base and camera stamp on their own clock, started long before the controller's
# (a zero stamp would mean "unset" to the drivers); the drivers map it onto ours.
EPOCH_S = 1000.0
WAIT_S = 5.0  # longest a message may take on loopback before the test gives up
CONNECT_S = 10.0  # longest the drivers may take to find the world (DDS discovery)
FAULT_AT_S = 3.0  # the injected faults: the robot is under way by then


def wait_for(pred: Callable[[], bool], what: str, timeout_s: float = WAIT_S) -> None:
    end = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > end:
            raise AssertionError(f"over the wire: {what} did not arrive in {timeout_s:g} s")
        time.sleep(0.0002)


class WireClock:
    """The loop's fake time for the ROS drivers. A driver that polls the clock for its
    first message (connect) sleeps in real time here, so the message has time to come;
    fake time does not move: the loop's own clock moves it, between ticks."""

    def __init__(self, fake: FakeClock) -> None:
        self.fake = fake
        self.slept_s = 0.0

    def now_s(self) -> float:
        return self.fake.now_s()

    def sleep_until(self, t_s: float) -> None:
        if self.slept_s > CONNECT_S:
            raise AssertionError("over the wire: a driver waited too long to connect")
        time.sleep(0.005)
        self.slept_s += 0.005


class FakeRosWorld:
    """The simulated world's base and camera as a ROS 2 robot shows them, published by a
    second process: the commands it hears on ``/cmd_vel`` (Twist) drive the world's mock
    base here, whose odometry it publishes on ``/odom`` (nav_msgs/Odometry); the rendered
    frames go out on ``/image_raw`` (bgr8) with ``/camera_info``."""

    def __init__(
        self, start_peer: Callable[..., Peer], args: list[str], env: dict[str, str], base: MockBase
    ) -> None:
        self.base = base
        self.commands: list[tuple[float, float]] = []
        self.peer = start_peer("--world", *args, env=env, on_command=self._on_cmd)

    def _on_cmd(self, v: float, w: float) -> None:
        self.base.send(Twist(v, w))  # on the fake clock's now: the loop waits for it
        self.commands.append((v, w))

    def odometry(self, odom: Odometry) -> None:
        values = (odom.x_m, odom.y_m, odom.yaw_rad, odom.linear_mps, odom.angular_radps)
        self.peer.send(b"O", struct.pack("<6d", EPOCH_S + odom.stamp_s, *values))

    def image(self, image: np.ndarray, stamp_s: float) -> None:
        h, w = image.shape[:2]
        head = struct.pack("<2d2I", EPOCH_S + stamp_s, w / 2, w, h)  # fx: 90 degrees across
        self.peer.send(b"I", head + np.ascontiguousarray(image).tobytes())

    def freeze_stamps(self) -> None:
        self.peer.send(b"F")

    def vanish(self) -> None:
        self.peer.kill()  # as a crash: no goodbye


class RosWiring:
    """:class:`~escort_robot.sim.wiring.SimWiring` through ``ros2://`` base and camera,
    over ``transport``; ``fault`` ("vanish", "freeze") is done to the world's base at
    :data:`FAULT_AT_S`, after which no odometry is waited for (none comes fresh)."""

    def __init__(
        self, transport: str, start_peer: Callable[..., Peer], env: dict[str, str], fault: str = ""
    ) -> None:
        self.transport = transport
        self.start_peer = start_peer
        self.env = env
        self.fault = fault
        self.faulted = False
        self.world: FakeRosWorld | None = None
        self.driver: MotorDriver | None = None
        self.camera: Camera | None = None
        self.frames = 0
        self._sent_before = 0  # commands the driver sent before the world could hear

    def connect(self, base: MockBase, clock: FakeClock) -> MotorDriver:
        if self.transport == "zenoh":
            port = free_port()
            args = ["--listen", f"tcp/127.0.0.1:{port}"]
            link = f"transport=zenoh&connect=tcp/127.0.0.1:{port}&mode=peer"
        else:
            args = ["--transport", "dds"]
            link = f"transport=dds&connect_timeout_s={CONNECT_S:g}"
        self.world = world = FakeRosWorld(self.start_peer, args, self.env, base)
        # What a robot's drivers publish before anyone listens: the base at rest, a frame.
        world.odometry(base.odometry())
        world.image(np.zeros((RENDER_WH[1], RENDER_WH[0], 3), np.uint8), 0.0)
        wire_clock = WireClock(clock)
        self.driver = driver = open_base(f"ros2://cmd_vel?odom=odom&{link}", wire_clock)
        w, h = RENDER_WH  # as `run` fills them in from the robot file
        expect = f"expect_width={w}&expect_height={h}&expect_fx={w / 2:g}"
        self.camera = open_camera(f"ros2://image_raw?{link}&timeout_ms=2000&{expect}", wire_clock)
        driver.connect()  # it waits for odometry, then commands zero
        self.camera.connect()  # it waits for an image and CameraInfo
        # That zero may go out before the world's subscription is matched (volatile, as
        # ROS's): stop again until the world hears one, then count from there.
        for _ in range(int(CONNECT_S)):
            try:
                wait_for(lambda: bool(world.commands), "the driver's first (zero) command", 1.0)
                break
            except AssertionError:
                driver.stop()
        wait_for(lambda: bool(world.commands), "the driver's first (zero) command", 1.0)
        self._sent_before = driver.stats["commands"] - len(world.commands)  # type: ignore[attr-defined]
        return driver

    def frame(self, frame: Frame) -> Frame:
        assert self.world is not None and self.camera is not None
        if self.faulted and self.fault == "vanish":
            return frame  # the camera went with the base: the escort is over by now
        self.world.image(frame.image, frame.stamp_s)
        got = self.camera.read()
        while not np.array_equal(got.image, frame.image):  # an earlier frame still arriving
            got = self.camera.read()
        assert abs(got.stamp_s - frame.stamp_s) < 1e-6  # the header's stamp, on our clock
        self.frames += 1
        return got

    def before_tick(self, t_s: float) -> None:
        assert self.world is not None and self.driver is not None
        if self.fault and not self.faulted and t_s >= FAULT_AT_S:
            self.faulted = True
            self.world.freeze_stamps() if self.fault == "freeze" else self.world.vanish()
        if self.faulted:
            if self.fault == "freeze":
                self.world.odometry(self.world.base.odometry())  # new poses, the old stamp
            return  # nothing fresh will come: the driver must see it go stale
        self.world.odometry(self.world.base.odometry())
        driver = self.driver
        wait_for(lambda: driver.odometry().stamp_s >= t_s - 1e-6, f"odometry of {t_s:.2f} s")

    def after_tick(self, record: TickRecord) -> None:
        assert self.world is not None and self.driver is not None
        if self.faulted and self.fault == "vanish":
            return  # nobody hears it
        world = self.world
        sent = self.driver.stats["commands"] - self._sent_before  # type: ignore[attr-defined]
        wait_for(lambda: len(world.commands) >= sent, f"the command of {record.stamp_s:.2f} s")

    def close(self) -> None:
        for device in (self.camera, self.driver):
            if device is not None:
                device.disconnect()
        if self.world is not None:
            self.world.peer.kill()


@pytest.fixture(params=["zenoh", "dds"])
def transport_env(request: pytest.FixtureRequest) -> tuple[str, dict[str, str]]:
    """The transport, and the environment of a peer on it (DDS: loopback only)."""
    if request.param == "dds":
        pytest.importorskip("cyclonedds")
        return "dds", request.getfixturevalue("dds_env")
    import os

    return "zenoh", dict(os.environ)


@pytest.fixture(scope="module")
def scenario(tmp_path_factory: pytest.TempPathFactory) -> Scenario:
    path = tmp_path_factory.mktemp("sim") / "escort.yaml"
    path.write_text(ESCORT)
    return load_scenario(path)[0]


@pytest.fixture(scope="module")
def on_mock(scenario: Scenario) -> SimRun:
    """The escort without a wire (the simulator is deterministic: run once)."""
    return run_scenario(scenario, render_wh=RENDER_WH)


def test_a_sim_escort_through_ros2_base_and_camera_ends_as_on_the_mock(
    scenario: Scenario,
    on_mock: SimRun,
    transport_env: tuple[str, dict[str, str]],
    start_peer: Callable[..., Peer],
) -> None:
    wiring = RosWiring(transport_env[0], start_peer, transport_env[1])
    on_wire = run_scenario(scenario, render_wh=RENDER_WH, wiring=wiring)

    assert on_mock.outcome == "arrived"
    assert on_wire.outcome == on_mock.outcome
    # Every frame went over the wire; every command came back to the world's base.
    assert wiring.frames == len(on_wire.frames) > 100
    assert wiring.world is not None
    sent = [(c.command.twist.linear_mps, c.command.twist.angular_radps) for c in on_wire.ticks]
    assert max(v for v, _ in wiring.world.commands) > 0.5
    assert abs(wiring.world.commands[-1][0]) < 1e-3  # braked to a stop, there too
    # The same controller on the same world: the same modes at the same ticks, the same
    # commands but for rounding on the wire (yaw through a quaternion, stamps in ns).
    assert [t.decision.mode for t in on_wire.ticks] == [t.decision.mode for t in on_mock.ticks]
    mock_sent = [(t.command.twist.linear_mps, t.command.twist.angular_radps) for t in on_mock.ticks]
    assert np.allclose(sent, mock_sent, atol=1e-6)
    assert on_wire.true_gap_m == pytest.approx(on_mock.true_gap_m, abs=1e-5)
    # The transports are closed: no thread of theirs keeps the process alive. (A
    # callback thread of a closed session may take a moment to end; one of a session
    # left open never does, and hung pytest at exit.)
    others = [t for t in threading.enumerate() if not t.daemon and t is not threading.main_thread()]
    for t in others:
        t.join(timeout=2.0)
    assert [t.name for t in others if t.is_alive()] == []


@pytest.mark.parametrize("fault", ["vanish", "freeze"])
def test_a_base_that_vanishes_or_goes_stale_mid_escort_faults_it_to_a_stop(
    fault: str,
    scenario: Scenario,
    on_mock: SimRun,
    transport_env: tuple[str, dict[str, str]],
    start_peer: Callable[..., Peer],
    caplog: pytest.LogCaptureFixture,
) -> None:
    """The world's base process killed (publisher vanishes), or its odometry stamps
    frozen (stale odometry), 3 s into the escort: the controller faults on the driver
    with one line naming the stale odometry, and commands only zero from then on."""
    caplog.set_level(logging.WARNING)
    wiring = RosWiring(transport_env[0], start_peer, transport_env[1], fault=fault)
    on_wire = run_scenario(scenario, render_wh=RENDER_WH, wiring=wiring)

    assert on_wire.outcome == "fault" and on_mock.outcome == "arrived"
    at = next(i for i, t in enumerate(on_wire.ticks) if t.stamp_s >= FAULT_AT_S)
    moving = [t.command.twist.linear_mps for t in on_wire.ticks[:at]]
    assert max(moving) > 0.3  # under way when it happened
    # Until then the same escort as on the mock.
    assert [t.decision.mode for t in on_wire.ticks[:at]] == [
        t.decision.mode for t in on_mock.ticks[:at]
    ]
    faulted = next(i for i, t in enumerate(on_wire.ticks) if t.decision.mode is Mode.FAULT)
    # Found within the odometry timeout (250 ms) and a tick or two of its own.
    assert on_wire.ticks[faulted].stamp_s - FAULT_AT_S < 0.3
    faults = [f for t in on_wire.ticks for f in t.faults if f.source == "driver"]
    assert faults and "odometry on /odom is stale" in faults[0].message
    lines = [r.getMessage() for r in caplog.records if "fault from driver" in r.getMessage()]
    assert len(lines) == 1 and "\n" not in lines[0]
    assert all(t.command.twist.linear_mps == 0.0 for t in on_wire.ticks[faulted + 1 :])
    assert wiring.world is not None
    if fault == "freeze":  # the base still listens: the last it heard was zero
        assert wiring.world.commands[-1] == (0.0, 0.0)
