"""A whole escort of the closed-loop simulator driven through ``ros2://`` base and camera:
the world's base and camera speak ROS 2 (zenoh, peer mode, tcp/127.0.0.1, no scouting)
from a fake written against rmw_zenoh's key layout (ros_peer.py's), and the escort ends
as it does on ``mock://``.

The loop runs on the simulator's fake clock; the wiring waits, in real time, for each
message (odometry before a tick, the command after it, each camera frame), so the run
is the same every time and the same as the one without a wire.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("zenoh")
pytest.importorskip("rosbags")

from escort_robot.clock import FakeClock
from escort_robot.hardware import Frame, MockBase, MotorDriver, open_base, open_camera
from escort_robot.hardware.cameras.camera import Camera
from escort_robot.records import TickRecord
from escort_robot.sim.closed_loop import run_scenario
from escort_robot.sim.scenario import load_scenario
from escort_robot.types import Odometry

from .conftest import free_port
from .ros_peer import TS, Zenoh, camera_info_msg, header, image_msg, key
from .ros_peer import T as RosTypes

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
# The base and camera stamp on their own clock, started long before the controller's
# (a zero stamp would mean "unset" to the drivers); the drivers map it onto ours.
EPOCH_S = 1000.0
WAIT_S = 5.0  # longest a message may take on loopback before the test gives up


def wait_for(pred: Callable[[], bool], what: str) -> None:
    end = time.monotonic() + WAIT_S
    while not pred():
        if time.monotonic() > end:
            raise AssertionError(f"over the wire: {what} did not arrive in {WAIT_S:g} s")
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
        if self.slept_s > WAIT_S:
            raise AssertionError("over the wire: a driver waited too long to connect")
        time.sleep(0.005)
        self.slept_s += 0.005


class FakeRosWorld:
    """The simulated world's base and camera as a ROS 2 robot shows them: ``/cmd_vel``
    (Twist) drives the world's mock base, whose odometry goes out on ``/odom``
    (nav_msgs/Odometry); frames go out on ``/image_raw`` (bgr8) with ``/camera_info``."""

    def __init__(self, port: int, base: MockBase) -> None:
        self.base = base
        self.net = Zenoh(f"tcp/127.0.0.1:{port}")
        self.commands: list[tuple[float, float]] = []
        self._pub_odom = self._publisher("odom", "nav_msgs/msg/Odometry")
        self._pub_image = self._publisher("image_raw", "sensor_msgs/msg/Image")
        self._pub_info = self._publisher("camera_info", "sensor_msgs/msg/CameraInfo")
        self.net.subscribe("cmd_vel", "geometry_msgs/msg/Twist", self._on_cmd)
        self._announcing = threading.Event()
        self._thread: threading.Thread | None = None

    def _publisher(self, topic: str, typename: str) -> Callable[[object], None]:
        """As ros_peer's, but blocking rather than dropping when the link is busy: the
        loop waits for every message, and a dropped one would stall it (loopback TCP
        delivers all that is sent)."""
        import zenoh

        self.net.publisher(topic, typename)  # the liveliness token rmw_zenoh shows
        pub = self.net.session.declare_publisher(
            key(topic, typename), congestion_control=zenoh.CongestionControl.BLOCK
        )
        self.net.tokens.append(pub)
        return lambda msg: pub.put(bytes(TS.serialize_cdr(msg, typename)))

    def _on_cmd(self, msg: object) -> None:
        from escort_robot.types import Twist

        v, w = float(msg.linear.x), float(msg.angular.z)  # type: ignore[attr-defined]
        self.base.send(Twist(v, w))  # on the fake clock's now: the loop waits for it
        self.commands.append((v, w))

    def odometry(self, odom: Odometry) -> None:
        yaw = odom.yaw_rad
        vec, cov = RosTypes["geometry_msgs/msg/Vector3"], np.zeros(36)
        self._pub_odom(
            TS.types["nav_msgs/msg/Odometry"](
                header=header(EPOCH_S + odom.stamp_s, "odom"),
                child_frame_id="base_link",
                pose=RosTypes["geometry_msgs/msg/PoseWithCovariance"](
                    pose=RosTypes["geometry_msgs/msg/Pose"](
                        position=RosTypes["geometry_msgs/msg/Point"](x=odom.x_m, y=odom.y_m, z=0.0),
                        orientation=RosTypes["geometry_msgs/msg/Quaternion"](
                            x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)
                        ),
                    ),
                    covariance=cov,
                ),
                twist=RosTypes["geometry_msgs/msg/TwistWithCovariance"](
                    twist=RosTypes["geometry_msgs/msg/Twist"](
                        linear=vec(x=odom.linear_mps, y=0.0, z=0.0),
                        angular=vec(x=0.0, y=0.0, z=odom.angular_radps),
                    ),
                    covariance=cov,
                ),
            )
        )

    def image(self, image: np.ndarray, stamp_s: float) -> None:
        h, w = image.shape[:2]
        self._pub_image(image_msg(image, EPOCH_S + stamp_s))
        self._pub_info(camera_info_msg(w, h, w / 2, EPOCH_S + stamp_s))

    def announce(self, image_wh: tuple[int, int]) -> None:
        """Until :meth:`quiet`: odometry of the base at rest and a blank frame, every 10 ms
        (what a robot's drivers publish before anyone listens)."""
        blank = np.zeros((image_wh[1], image_wh[0], 3), np.uint8)
        first = self.base.odometry()  # at rest, at the start (no noise: no draw)

        def run() -> None:
            while not self._announcing.wait(0.01):
                self.odometry(first)
                self.image(blank, first.stamp_s)

        self._thread = threading.Thread(target=run, name="fake-ros-announce", daemon=True)
        self._thread.start()

    def quiet(self) -> None:
        self._announcing.set()
        if self._thread is not None:
            self._thread.join()

    def close(self) -> None:
        self.quiet()
        for item in self.net.tokens:
            item.undeclare()
        self.net.session.close()


class RosWiring:
    """:class:`~escort_robot.sim.wiring.SimWiring` through ``ros2://`` base and camera."""

    def __init__(self, image_wh: tuple[int, int]) -> None:
        self.port = free_port()
        self.image_wh = image_wh
        self.world: FakeRosWorld | None = None
        self.driver: MotorDriver | None = None
        self.camera: Camera | None = None
        self.frames = 0

    def connect(self, base: MockBase, clock: FakeClock) -> MotorDriver:
        self.world = world = FakeRosWorld(self.port, base)
        world.announce(self.image_wh)
        link = f"transport=zenoh&connect=tcp/127.0.0.1:{self.port}&mode=peer"
        wire_clock = WireClock(clock)
        self.driver = open_base(f"ros2://cmd_vel?odom=odom&{link}", wire_clock)
        self.camera = open_camera(f"ros2://image_raw?{link}&timeout_ms=2000", wire_clock)
        self.driver.connect()  # it waits for odometry, then commands zero
        self.camera.connect()  # it waits for an image and CameraInfo
        world.quiet()
        wait_for(lambda: len(world.commands) >= 1, "the driver's first (zero) command")
        return self.driver

    def frame(self, frame: Frame) -> Frame:
        assert self.world is not None and self.camera is not None
        self.world.image(frame.image, frame.stamp_s)
        got = self.camera.read()
        while not np.array_equal(got.image, frame.image):  # an announcement still arriving
            got = self.camera.read()
        assert abs(got.stamp_s - frame.stamp_s) < 1e-6  # the header's stamp, on our clock
        self.frames += 1
        return got

    def before_tick(self, t_s: float) -> None:
        assert self.world is not None and self.driver is not None
        self.world.odometry(self.world.base.odometry())
        driver = self.driver
        wait_for(lambda: driver.odometry().stamp_s >= t_s - 1e-6, f"odometry of {t_s:.2f} s")

    def after_tick(self, record: TickRecord) -> None:
        assert self.world is not None and self.driver is not None
        world, sent = self.world, self.driver.stats["commands"]  # type: ignore[attr-defined]
        wait_for(lambda: len(world.commands) >= sent, f"the command of {record.stamp_s:.2f} s")

    def close(self) -> None:
        for device in (self.camera, self.driver):
            if device is not None:
                device.disconnect()
        if self.world is not None:
            self.world.close()


def test_a_sim_escort_through_ros2_base_and_camera_ends_as_on_the_mock(tmp_path: Path) -> None:
    path = tmp_path / "escort.yaml"
    path.write_text(ESCORT)
    scenario, _ = load_scenario(path)
    on_mock = run_scenario(scenario)
    wiring = RosWiring(image_wh=(320, 180))
    on_wire = run_scenario(scenario, wiring=wiring)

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
    # The zenoh sessions are closed: no thread of theirs keeps the process alive. (A
    # callback thread of a closed session may take a moment to end; one of a session
    # left open never does, and hung pytest at exit.)
    others = [t for t in threading.enumerate() if not t.daemon and t is not threading.main_thread()]
    for t in others:
        t.join(timeout=2.0)
    assert [t.name for t in others if t.is_alive()] == []
