"""Recordings ROS tools can read: ROS 2 channels (CDR, ros2msg schemas) beside the JSON
ones, read back with mcap and decoded with types parsed from the file's own schemas."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("rosbags")

from mcap.reader import make_reader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from escort_robot import cli
from escort_robot.recording import read_recording

ROBOT_YAML = "name: test\ncamera:\n  width_px: 160\n  height_px: 120\n"


def test_a_run_recorded_with_ros2_channels_reads_in_ros_tools_and_in_ours(tmp_path: Path) -> None:
    robot = tmp_path / "robot.yaml"
    robot.write_text(ROBOT_YAML)
    out = tmp_path / "run.mcap"
    args = ["run", "--robot", str(robot), "--camera", "mock://?fps=30&width=160&height=120"]
    args += ["--base", "mock://", "--perception", "scripted", "--max-frames", "30"]
    assert cli.main([*args, "--record", str(out), "--record-ros2"]) == 0

    store = get_typestore(Stores.EMPTY)  # knows nothing but what the file says
    decoded: dict[str, list] = {}
    with out.open("rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            if channel.message_encoding != "cdr":
                continue
            assert schema is not None and schema.encoding == "ros2msg"
            store.register(get_types_from_msg(schema.data.decode(), schema.name))
            msg = store.deserialize_cdr(message.data, schema.name)
            decoded.setdefault(channel.topic, []).append((message.log_time, msg))
    assert set(decoded) == {"/cmd_vel", "/odom", "/camera/image/compressed"}
    ours = read_recording(out)
    assert len(decoded["/cmd_vel"]) == len(ours.ticks) > 10
    assert all(m.linear.x == 0.0 for _, m in decoded["/cmd_vel"])  # scripted: sees nobody
    t_ns, odom = decoded["/odom"][-1]
    assert odom.header.frame_id == "odom" and odom.child_frame_id == "base_link"
    assert odom.header.stamp.sec * 10**9 + odom.header.stamp.nanosec == pytest.approx(t_ns, abs=5e6)
    image = decoded["/camera/image/compressed"][0][1]
    assert image.format == "jpeg" and bytes(image.data[:2]) == b"\xff\xd8"
    assert len(decoded["/camera/image/compressed"]) == len(ours.frames)


def test_ros2_channels_need_a_recording(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    args = ["run", "--camera", "mock://", "--base", "mock://", "--perception", "scripted"]
    assert cli.main([*args, "--record-ros2"]) == 2
    assert "--record-ros2 needs --record FILE" in capsys.readouterr().err
