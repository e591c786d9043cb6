"""ROS 2 channels in a recording, so that ROS tools read it beside the project's own.

    Recorder(path, settings, extra_channels=Ros2Channels())
    escort-robot run ... --record today.mcap --record-ros2

Besides the JSON channels, the recording then carries the standard messages as ROS 2
(Jazzy) CDR with ``ros2msg`` schemas (the ``.msg`` text with its dependencies, as
``ros2 bag record`` writes them), which Foxglove and ``ros2 bag`` with the MCAP storage
plug-in read without this package:

=======================  ===============================  ===========================
topic                    type                             from
=======================  ===============================  ===========================
/cmd_vel                 geometry_msgs/msg/Twist          every tick's command
/odom                    nav_msgs/msg/Odometry            every tick's odometry
/camera/image/compressed sensor_msgs/msg/CompressedImage  each recorded frame (JPEG)
=======================  ===============================  ===========================

Log times are the tick's (the controller's clock, as on the JSON channels); header
stamps are the odometry's and the frame's own capture stamps on the same clock. Needs rosbags (the
``ros2`` extra); the Recorder calls :meth:`register` once and :meth:`encode` per record.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from escort_robot.hardware.ros2 import messages as m

if TYPE_CHECKING:
    from mcap.writer import Writer

    from escort_robot.runtime.control_stack import TickRecord

PREFIX = "ros2:"  # channel names in the Recorder's table, apart from the JSON ones
TOPICS = {
    "cmd_vel": ("/cmd_vel", m.TWIST),
    "odom": ("/odom", m.ODOMETRY),
    "image": ("/camera/image/compressed", m.COMPRESSED_IMAGE),
}
_JPEG_QUALITY = 80


def _ns(stamp_s: float) -> int:
    return max(0, round(stamp_s * 1e9))


class Ros2Channels:
    """Registers the ROS 2 channels and encodes records for them (see the module doc)."""

    def __init__(self, odom_frame: str = "odom", base_frame: str = "base_link") -> None:
        self.odom_frame = odom_frame
        self.base_frame = base_frame
        m.warm_up(*(typename for _, typename in TOPICS.values()))

    def register(self, writer: Writer) -> dict[str, int]:
        """Schemas and channels; returns {recorder channel name: MCAP channel id}."""
        ids: dict[str, int] = {}
        for name, (topic, typename) in TOPICS.items():
            text, _ = m.typestore().generate_msgdef(typename, ros_version=2)
            schema = writer.register_schema(typename, "ros2msg", text.encode())
            ids[PREFIX + name] = writer.register_channel(topic, "cdr", schema)
        return ids

    def encode(self, kind: str, payload: Any) -> list[tuple[str, int, int, bytes]]:
        """The ROS 2 messages of one Recorder record: (channel, log ns, sequence, CDR)."""
        if kind == "tick":
            record, _ = payload
            return self._tick(record)
        if kind == "frame":
            image, stamp_s = payload
            return [(PREFIX + "image", _ns(stamp_s), 0, self._image(image, stamp_s))]
        return []

    def _tick(self, record: TickRecord) -> list[tuple[str, int, int, bytes]]:
        t = _ns(record.stamp_s)
        twist = record.command.twist
        out = [
            (
                PREFIX + "cmd_vel",
                t,
                0,
                m.encode(m.twist(twist.linear_mps, twist.angular_radps), m.TWIST),
            )
        ]
        odom = record.odometry
        if odom is not None:
            out.append((PREFIX + "odom", t, 0, m.encode(self._odometry(odom), m.ODOMETRY)))
        return out

    def _odometry(self, odom: Any) -> Any:
        cls = m.msg_class
        pose = cls("geometry_msgs/msg/Pose")(
            position=cls("geometry_msgs/msg/Point")(x=odom.x_m, y=odom.y_m, z=0.0),
            orientation=m.quaternion(odom.yaw_rad),
        )
        return cls(m.ODOMETRY)(
            header=m.header(odom.stamp_s, self.odom_frame),
            child_frame_id=self.base_frame,
            pose=cls("geometry_msgs/msg/PoseWithCovariance")(
                pose=pose, covariance=np.zeros(36, np.float64)
            ),
            twist=cls("geometry_msgs/msg/TwistWithCovariance")(
                twist=m.twist(odom.linear_mps, odom.angular_radps),
                covariance=np.zeros(36, np.float64),
            ),
        )

    def _image(self, image_bgr: np.ndarray, stamp_s: float) -> bytes:
        ok, jpeg = cv2.imencode(".jpg", image_bgr, [cv2.IMWRITE_JPEG_QUALITY, _JPEG_QUALITY])
        if not ok:
            raise ValueError("JPEG encoding failed")
        msg = m.msg_class(m.COMPRESSED_IMAGE)(
            header=m.header(stamp_s, "camera"), format="jpeg", data=jpeg.reshape(-1)
        )
        return m.encode(msg, m.COMPRESSED_IMAGE)
