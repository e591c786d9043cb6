"""The names, hashes, tokens and attachments the ROS 2 drivers put on the wire, DDS on
loopback, and the camera's CameraInfo check."""

from __future__ import annotations

import struct
import time
from collections.abc import Callable

import numpy as np
import pytest

pytest.importorskip("rosbags")
pytest.importorskip("zenoh")

from escort_robot.clock import MonotonicClock
from escort_robot.hardware import CameraError, open_base, open_camera
from escort_robot.hardware.ros2 import messages as m
from escort_robot.hardware.ros2.names import (
    COMMAND_QOS,
    SENSOR_QOS,
    Entity,
    decode_attachment,
    encode_attachment,
    liveliness_key,
    parse_liveliness_key,
    zenoh_topic_key,
)
from escort_robot.types import Twist

from .conftest import free_port

TWIST_KEY = (
    "0/cmd_vel/geometry_msgs::msg::dds_::Twist_/"
    "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a"
)


def test_the_twist_key_is_rmw_zenohs() -> None:
    assert zenoh_topic_key(0, "/cmd_vel", m.TWIST, m.type_hash(m.TWIST)) == TWIST_KEY


def test_a_publisher_token_reads_back_with_its_topic_type_and_qos() -> None:
    e = Entity(0, "aac3178e", 0, 7, "MP", "/robot1", "escort_base", "/robot1/cmd_vel",
               m.TWIST, m.type_hash(m.TWIST), SENSOR_QOS)  # fmt: skip
    key = liveliness_key(e)
    assert key.startswith("@ros2_lv/0/aac3178e/0/7/MP/%/%robot1/escort_base/%robot1%cmd_vel/")
    assert key.endswith("/2::,5:,:,:,,")  # best effort, depth 5, the rest default
    assert parse_liveliness_key(key) == e


def test_attachments_of_both_jazzy_layouts_decode() -> None:
    gid = bytes(range(16))
    assert decode_attachment(encode_attachment(42, 1_700_000_000_123, gid)) == (
        42,
        1_700_000_000_123,
        gid,
    )

    def s(text: str) -> bytes:
        return bytes([len(text)]) + text.encode()

    keyed = (
        s("sequence_number") + struct.pack("<q", 7) + s("source_timestamp")
        + struct.pack("<q", 99) + s("source_gid") + gid
    )  # fmt: skip
    assert decode_attachment(keyed) == (7, 99, gid)
    with pytest.raises(ValueError, match="sequence_number"):
        decode_attachment(s("nonsense") + bytes(30))


def test_dds_twist_bytes_equal_rosbags_and_cross_loopback(
    dds_env: dict[str, str], start_peer: Callable
) -> None:
    pytest.importorskip("cyclonedds")
    from escort_robot.hardware.ros2.dds_transport import idl_class

    msg = m.twist(0.4, -0.2)
    cdr = m.encode(msg, m.TWIST)
    cls = idl_class(m.TWIST)
    assert cls.__idl_typename__ == "geometry_msgs::msg::dds_::Twist_"  # type: ignore[attr-defined]
    assert cls.deserialize(cdr).serialize() == cdr  # type: ignore[attr-defined]
    image = m.msg_class(m.IMAGE)(
        header=m.header(12.5, "camera"), height=2, width=3, encoding="rgb8",
        is_bigendian=0, step=9, data=np.arange(18, dtype=np.uint8),
    )  # fmt: skip
    image_cdr = m.encode(image, m.IMAGE)
    assert idl_class(m.IMAGE).deserialize(image_cdr).serialize() == image_cdr  # type: ignore[attr-defined]

    peer = start_peer("--transport", "dds", "--base", env=dds_env)
    clock = MonotonicClock()
    base = open_base("ros2://cmd_vel?transport=dds&connect_timeout_s=5", clock)
    base.connect()
    try:
        end = time.monotonic() + 5.0
        while time.monotonic() < end and base.odometry().linear_mps != 0.25:
            base.send(Twist(0.25, 0.0))  # out as Twist, back as the peer's odometry
            time.sleep(0.02)
        assert (0.25, 0.0) in peer.commands()
        assert base.odometry().linear_mps == pytest.approx(0.25)
    finally:
        base.disconnect()


def test_dds_samples_come_as_plain_cdr_whatever_the_writer_chose(dds_env: dict[str, str]) -> None:
    """The transport hands over the CDR bytes it takes (no per-element conversion); a
    writer that chose XCDR2 (another layout for the same Twist) still reaches the
    drivers as the plain CDR rosbags reads, and an Image's bytes arrive unchanged."""
    pytest.importorskip("cyclonedds")
    from cyclonedds.core import Policy, Qos
    from cyclonedds.domain import DomainParticipant
    from cyclonedds.pub import DataWriter
    from cyclonedds.topic import Topic

    from escort_robot.hardware.ros2.dds_transport import DdsTransport, idl_class
    from escort_robot.hardware.ros2.transport import LinkOptions

    got: dict[str, list[bytes]] = {"twist": [], "image": []}
    ours = DdsTransport(LinkOptions(transport="dds"))
    ours.open()
    try:
        ours.subscribe("probe", m.TWIST, COMMAND_QOS, lambda b, _s: got["twist"].append(b))
        ours.subscribe("picture", m.IMAGE, COMMAND_QOS, lambda b, _s: got["image"].append(b))
        other = DomainParticipant(0)
        cls = idl_class(m.TWIST)
        xcdr2 = Qos(
            Policy.Reliability.Reliable(0),
            Policy.DataRepresentation(use_xcdrv2_representation=True),
        )
        writer = DataWriter(other, Topic(other, "rt/probe", cls), qos=xcdr2)
        cdr = m.encode(m.twist(0.4, -0.2), m.TWIST)
        sample = cls.deserialize(cdr)  # type: ignore[attr-defined]
        assert sample.serialize(use_version_2=True)[:2] == b"\x00\x07"  # not plain CDR
        image = m.msg_class(m.IMAGE)(
            header=m.header(1.0, "camera"), height=90, width=160, encoding="bgr8",
            is_bigendian=0, step=480, data=np.arange(90 * 480, dtype=np.uint8),
        )  # fmt: skip
        image_cdr = m.encode(image, m.IMAGE)
        pub = ours.publisher("picture", m.IMAGE, COMMAND_QOS)
        end = time.monotonic() + 5.0
        while not (got["twist"] and got["image"]) and time.monotonic() < end:
            writer.write(sample)
            pub.put(image_cdr)
            time.sleep(0.05)
        assert got["twist"] and got["twist"][0] == cdr
        assert got["image"] and m.decode(got["image"][0], m.IMAGE).data.tobytes() == bytes(
            image.data
        )
    finally:
        ours.close()


def test_a_stamped_base_publishes_twist_stamped_on_the_base_clock() -> None:
    """``stamped=1`` (Jazzy's diff_drive_controller wants it): the command goes out as
    TwistStamped under rmw_zenoh's key for that type, in ``frame_id``, stamped on the
    base's own clock (its odometry's), not the controller's. The graph sees the base's
    publisher (reliable, depth 1) and odometry subscription (best effort, depth 5)."""
    import threading

    from .ros_peer import Zenoh, odometry_msg

    port = free_port()
    far = Zenoh(f"tcp/127.0.0.1:{port}")  # the base driver, in this process
    got: list[object] = []
    far.subscribe("cmd_vel", m.TWIST_STAMPED, got.append)
    tokens: list[str] = []
    far.tokens.append(
        far.session.liveliness().declare_subscriber(
            "@ros2_lv/0/**", lambda s: tokens.append(str(s.key_expr)), history=True
        )
    )
    odom = far.publisher("odom", m.ODOMETRY)
    base_epoch_s = 5000.0 - time.monotonic()  # the base's clock: far from ours
    quit_ = threading.Event()

    def publish() -> None:
        while not quit_.wait(0.02):
            odom(odometry_msg(0.0, 0.0, 0.0, 0.0, 0.0, base_epoch_s + time.monotonic()))

    threading.Thread(target=publish, daemon=True).start()
    spec = (
        f"ros2://cmd_vel?connect=tcp/127.0.0.1:{port}&stamped=1&frame_id=base_footprint"
        "&connect_timeout_s=5"
    )
    base = open_base(spec, MonotonicClock())
    try:
        base.connect()
        end = time.monotonic() + 5.0
        while not any(g.twist.linear.x == 0.3 for g in got) and time.monotonic() < end:  # type: ignore[attr-defined]
            base.send(Twist(0.3, 0.1))
            time.sleep(0.02)
        sent_on_base_clock_s = base_epoch_s + time.monotonic()
    finally:
        base.disconnect()
        quit_.set()
    moving = [g for g in got if g.twist.linear.x == 0.3]  # type: ignore[attr-defined]
    assert moving, "no TwistStamped arrived"
    cmd = moving[-1]
    assert cmd.twist.angular.z == pytest.approx(0.1)  # type: ignore[attr-defined]
    assert cmd.header.frame_id == "base_footprint"  # type: ignore[attr-defined]
    assert abs(m.stamp_of(cmd.header) - sent_on_base_clock_s) < 0.5  # type: ignore[attr-defined]
    # Disconnecting stops it: the zero command is the last to arrive (on a loaded machine
    # it may land a moment after disconnect() returns, so wait for it, bounded).
    end = time.monotonic() + 2.0
    while got[-1].twist.linear.x != 0.0 and time.monotonic() < end:  # type: ignore[attr-defined]
        time.sleep(0.01)
    assert got[-1].twist.linear.x == 0.0  # type: ignore[attr-defined]
    seen = {(e.kind, e.topic): e for t in tokens if (e := parse_liveliness_key(t)) is not None}
    cmd_pub, odom_sub = seen[("MP", "/cmd_vel")], seen[("MS", "/odom")]
    assert (cmd_pub.node, cmd_pub.typename, cmd_pub.qos) == (
        "escort_base",
        m.TWIST_STAMPED,
        COMMAND_QOS,
    )
    assert (odom_sub.typename, odom_sub.qos) == (m.ODOMETRY, SENSOR_QOS)
    for item in far.tokens:
        item.undeclare()
    far.session.close()


def test_the_camera_refuses_intrinsics_that_disagree_with_the_robot_file(
    start_peer: Callable,
) -> None:
    port = free_port()
    start_peer("--listen", f"tcp/127.0.0.1:{port}", "--camera", "--compressed", "--fx", "95")
    clock = MonotonicClock()
    spec = f"ros2://image_raw/compressed?connect=tcp/127.0.0.1:{port}&expect_fx=80"
    cam = open_camera(spec, clock)
    with pytest.raises(CameraError) as err:
        cam.connect()
    assert "CameraInfo on /camera_info says fx=95, the robot file's camera 80" in str(err.value)
    # The same camera with the right intrinsics: JPEG frames, newest first, drops counted.
    cam = open_camera(spec.replace("expect_fx=80", "expect_fx=95"), clock)
    cam.connect()
    try:
        first = cam.read()
        assert first.image.shape == (120, 160, 3) and first.image.dtype == np.uint8
        time.sleep(0.3)  # ~9 frames go by unread
        later = cam.read()
        assert later.index - first.index >= 5
        assert cam.stats.dropped == later.index - first.index - 1
        assert first.stamp_s <= later.stamp_s <= clock.now_s()
    finally:
        cam.disconnect()


def test_a_dds_camera_closes_under_traffic_without_hanging(
    dds_env: dict[str, str], start_peer: Callable
) -> None:
    # A smoke test, not a reproduction: a Cyclone listener callback running while
    # close() deleted the readers deadlocked its finalisers twice in tools/bench_ros2.py
    # (300 JPEG frames, faulthandler trace), never in a short run; samples are now taken
    # on the transport's own thread, and closing must still come back under traffic.
    pytest.importorskip("cyclonedds")
    import threading

    start_peer("--transport", "dds", "--camera", "--compressed", env=dds_env)
    clock = MonotonicClock()
    for _ in range(2):
        cam = open_camera(
            "ros2://image_raw/compressed?transport=dds&info=none&connect_timeout_s=5", clock
        )
        cam.connect()
        cam.read()
        closer = threading.Thread(target=cam.disconnect, daemon=True)
        closer.start()
        closer.join(5.0)
        assert not closer.is_alive(), "closing a DDS camera under traffic hung"


def test_a_camera_whose_publisher_vanishes_is_lost_then_reconnects(
    start_peer: Callable,
) -> None:
    from escort_robot.hardware import CameraLostError

    port = free_port()
    first = start_peer("--listen", f"tcp/127.0.0.1:{port}", "--camera")
    clock = MonotonicClock()
    spec = f"ros2://image_raw?connect=tcp/127.0.0.1:{port}&info=none&timeout_ms=400"
    cam = open_camera(spec, clock)
    cam.connect()
    try:
        cam.read()
        first.kill()
        with pytest.raises(CameraLostError, match=r"no image for 0\.4 s"):
            for _ in range(100):  # frames already in flight may still arrive
                cam.read()
        assert not cam.is_connected
        start_peer("--listen", f"tcp/127.0.0.1:{port}", "--camera")  # the driver restarts
        end = time.monotonic() + 10.0
        while True:  # as the runtime's camera watch does: retry connect()
            try:
                cam.connect()
                break
            except CameraLostError:
                assert time.monotonic() < end, "never reconnected"
        assert cam.read().image.shape == (120, 160, 3)
        assert cam.stats.reconnects == 1
    finally:
        cam.disconnect()
