"""A ROS-speaking fake base and camera in their own process (the far end of tests/ros2).

Over zenoh it is written against rmw_zenoh's documented key layout with raw zenoh and
rosbags, not against escort_robot's names module, so a mistake there shows up as
silence here. Over DDS it uses Cyclone with types generated from rosbags.

    python ros_peer.py --transport zenoh --listen tcp/127.0.0.1:7450 [--camera] [--base]
        [--vanish-after-s 1.5] [--freeze-stamps-after-s 1.5] [--odom-type Twist]

It prints "ready" once it publishes, then "cmd <v> <w>" for each command it gets.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time

import numpy as np
from rosbags.typesys import Stores, get_typestore

TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types
HASH = TS.hash_rihs01


def key(topic: str, typename: str) -> str:
    pkg, _, name = typename.split("/")
    return f"0/{topic}/{pkg}::msg::dds_::{name}_/{HASH(typename)}"


def stamp(t_s: float) -> object:
    sec = math.floor(t_s)
    return T["builtin_interfaces/msg/Time"](sec=sec, nanosec=int((t_s - sec) * 1e9))


def header(t_s: float, frame: str) -> object:
    return T["std_msgs/msg/Header"](stamp=stamp(t_s), frame_id=frame)


def image_msg(img: np.ndarray, t_s: float) -> object:
    """A bgr8 sensor_msgs/Image of ``img`` stamped ``t_s``."""
    h, w = img.shape[:2]
    return T["sensor_msgs/msg/Image"](
        header=header(t_s, "camera"),
        height=h,
        width=w,
        encoding="bgr8",
        is_bigendian=0,
        step=w * 3,
        data=np.ascontiguousarray(img).ravel(),
    )


def camera_info_msg(w: int, h: int, fx: float, t_s: float) -> object:
    """A plumb-bob CameraInfo of a ``w`` x ``h`` pinhole with focal length ``fx`` (px),
    the principal point at the centre."""
    kmat = np.array([fx, 0, w / 2, 0, fx, h / 2, 0, 0, 1], dtype=np.float64)
    return T["sensor_msgs/msg/CameraInfo"](
        header=header(t_s, "camera"),
        height=h,
        width=w,
        distortion_model="plumb_bob",
        d=np.zeros(5),
        k=kmat,
        r=np.eye(3).ravel(),
        p=np.zeros(12),
        binning_x=0,
        binning_y=0,
        roi=T["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        ),
    )


class Zenoh:
    def __init__(self, listen: str) -> None:
        import zenoh

        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("listen/endpoints", json.dumps([listen]))
        conf.insert_json5("connect/endpoints", "[]")
        conf.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(conf)
        zid = str(self.session.info.zid())
        self.tokens = [self.session.liveliness().declare_token(f"@ros2_lv/0/{zid}/0/0/NN/%/%/fake")]
        self.zid = zid
        self.n = 0

    def publisher(self, topic: str, typename: str):
        self.n += 1
        pkg, _, name = typename.split("/")
        self.tokens.append(
            self.session.liveliness().declare_token(
                f"@ros2_lv/0/{self.zid}/0/{self.n}/MP/%/%/fake/%{topic}/"
                f"{pkg}::msg::dds_::{name}_/{HASH(typename)}/2:2:,5:,:,:,,"
            )
        )
        pub = self.session.declare_publisher(key(topic, typename))
        return lambda msg: pub.put(bytes(TS.serialize_cdr(msg, typename)))

    def subscribe(self, topic: str, typename: str, fn) -> None:
        self.tokens.append(
            self.session.declare_subscriber(
                key(topic, typename),
                lambda s: fn(TS.deserialize_cdr(s.payload.to_bytes(), typename)),
            )
        )


class Dds:
    def __init__(self) -> None:
        from escort_robot.hardware.ros2.dds_transport import DdsTransport
        from escort_robot.hardware.ros2.names import SENSOR_QOS
        from escort_robot.hardware.ros2.transport import LinkOptions

        self.t = DdsTransport(LinkOptions(transport="dds", node="fake"))
        self.t.open()
        self.qos = SENSOR_QOS

    def publisher(self, topic: str, typename: str):
        pub = self.t.publisher(topic, typename, self.qos)
        return lambda msg: pub.put(bytes(TS.serialize_cdr(msg, typename)))

    def subscribe(self, topic: str, typename: str, fn) -> None:
        self.t.subscribe(
            topic, typename, self.qos, lambda b, _s: fn(TS.deserialize_cdr(b, typename))
        )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--transport", default="zenoh")
    ap.add_argument("--listen", default="tcp/127.0.0.1:7447")
    ap.add_argument("--base", action="store_true")
    ap.add_argument("--camera", action="store_true")
    ap.add_argument("--compressed", action="store_true")
    ap.add_argument("--size", default="160x120")
    ap.add_argument("--fx", type=float, default=80.0)
    ap.add_argument("--vanish-after-s", type=float)
    ap.add_argument("--freeze-stamps-after-s", type=float)
    ap.add_argument("--odom-type", default="nav_msgs/msg/Odometry")
    ap.add_argument("--run-s", type=float, default=30.0)
    args = ap.parse_args()
    net = Zenoh(args.listen) if args.transport == "zenoh" else Dds()
    lock = threading.Lock()
    cmd = [0.0, 0.0]

    def on_cmd(msg: object) -> None:
        with lock:
            cmd[0], cmd[1] = msg.linear.x, msg.angular.z  # type: ignore[attr-defined]
        print(f"cmd {cmd[0]:.4f} {cmd[1]:.4f}", flush=True)

    pubs = {}
    if args.base:
        net.subscribe("cmd_vel", "geometry_msgs/msg/Twist", on_cmd)
        pubs["odom"] = net.publisher("odom", args.odom_type)
    w, h = (int(v) for v in args.size.split("x"))
    if args.camera:
        image_type = (
            "sensor_msgs/msg/CompressedImage" if args.compressed else "sensor_msgs/msg/Image"
        )
        topic = "image_raw/compressed" if args.compressed else "image_raw"
        pubs["image"] = net.publisher(topic, image_type)
        pubs["info"] = net.publisher("camera_info", "sensor_msgs/msg/CameraInfo")
    print("ready", flush=True)
    x = y = yaw = 0.0
    t0 = time.time()
    last = t0
    k = 0
    frozen: float | None = None
    next_frame = t0
    ramp = np.linspace(0, 200, w, dtype=np.uint8)[None, :, None]
    base_img = np.broadcast_to(ramp, (h, w, 3)).copy()
    while True:
        now = time.time()
        if now - t0 > args.run_s:
            return
        if args.vanish_after_s is not None and now - t0 > args.vanish_after_s:
            print("vanishing", flush=True)
            sys.stdout.flush()
            import os

            os._exit(0)  # as a crash: no goodbye
        if args.freeze_stamps_after_s is not None and now - t0 > args.freeze_stamps_after_s:
            frozen = frozen or now
        stamp_s = frozen or now
        dt = now - last
        last = now
        with lock:
            v, om = cmd
        x += v * math.cos(yaw) * dt
        y += v * math.sin(yaw) * dt
        yaw += om * dt
        if "odom" in pubs:
            if args.odom_type == "nav_msgs/msg/Odometry":
                odom = TS.types["nav_msgs/msg/Odometry"](
                    header=header(stamp_s, "odom"),
                    child_frame_id="base_link",
                    pose=T["geometry_msgs/msg/PoseWithCovariance"](
                        pose=T["geometry_msgs/msg/Pose"](
                            position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
                            orientation=T["geometry_msgs/msg/Quaternion"](
                                x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)
                            ),
                        ),
                        covariance=np.zeros(36),
                    ),
                    twist=T["geometry_msgs/msg/TwistWithCovariance"](
                        twist=T["geometry_msgs/msg/Twist"](
                            linear=T["geometry_msgs/msg/Vector3"](x=v, y=0.0, z=0.0),
                            angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=om),
                        ),
                        covariance=np.zeros(36),
                    ),
                )
            else:
                odom = T["geometry_msgs/msg/Twist"](
                    linear=T["geometry_msgs/msg/Vector3"](x=v, y=0.0, z=0.0),
                    angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=om),
                )
            pubs["odom"](odom)
        if "image" in pubs and now >= next_frame:
            next_frame += 1 / 30
            img = base_img.copy()
            img[:, (4 * k) % w : (4 * k) % w + 4] = 255
            k += 1
            if args.compressed:
                import cv2

                _ok, jpg = cv2.imencode(".jpg", img)
                msg = T["sensor_msgs/msg/CompressedImage"](
                    header=header(stamp_s, "camera"), format="jpeg", data=jpg.ravel()
                )
            else:
                msg = image_msg(img, stamp_s)
            pubs["image"](msg)
            pubs["info"](camera_info_msg(w, h, args.fx, stamp_s))
        time.sleep(0.02)


if __name__ == "__main__":
    main()
