"""A ROS-speaking fake base and camera in their own process (the far end of tests/ros2).

Over zenoh it is written against rmw_zenoh's documented key layout with raw zenoh and
rosbags, not against escort_robot's names module, so a mistake there shows up as
silence here. Over DDS it uses Cyclone with types generated from rosbags.

    python ros_peer.py --transport zenoh --listen tcp/127.0.0.1:7450 [--camera] [--base]
        [--vanish-after-s 1.5] [--freeze-stamps-after-s 1.5] [--odom-type Twist]
    python ros_peer.py --transport dds --world

It prints "ready" once it publishes, then "cmd <v> <w>" for each command it gets.

With ``--world`` it is the simulated world's base and camera (tests/ros2/
test_sim_on_the_wire.py): it publishes what the test's simulator sends on stdin, as
records of one kind byte, a little-endian uint32 length and the payload:

    b"O" <6d: stamp_s x_m y_m yaw_rad linear_mps angular_radps>  -> /odom (Odometry)
    b"I" <2d2I: stamp_s fx_px width height> + bgr8 pixels        -> /image_raw, /camera_info
    b"F" (empty): odometry stamps freeze from now on (a base whose clock stopped)

and republishes the newest of each every few tens of milliseconds, as a base and a
camera driver publish whether anyone listens (and so a best-effort sample lost on the
way is followed by another). The commands it prints carry every digit (``repr``).
"""

from __future__ import annotations

import argparse
import json
import math
import struct
import sys
import threading
import time
from collections.abc import Callable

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


def odometry_msg(
    x_m: float, y_m: float, yaw_rad: float, v_mps: float, w_radps: float, t_s: float
) -> object:
    """A nav_msgs/Odometry in ``odom`` of a planar pose and velocity, stamped ``t_s``."""
    vec, cov = T["geometry_msgs/msg/Vector3"], np.zeros(36)
    return T["nav_msgs/msg/Odometry"](
        header=header(t_s, "odom"),
        child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](
            pose=T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=x_m, y=y_m, z=0.0),
                orientation=T["geometry_msgs/msg/Quaternion"](
                    x=0.0, y=0.0, z=math.sin(yaw_rad / 2), w=math.cos(yaw_rad / 2)
                ),
            ),
            covariance=cov,
        ),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](
                linear=vec(x=v_mps, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=w_radps)
            ),
            covariance=cov,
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

    def publisher(self, topic: str, typename: str, block: bool = False):
        """Publish messages of ``typename`` on ``topic``. ``block``: wait rather than drop
        when the link is busy (zenoh drops by default)."""
        put = self.raw_publisher(topic, typename, block)
        return lambda msg: put(bytes(TS.serialize_cdr(msg, typename)))

    def raw_publisher(self, topic: str, typename: str, block: bool = False) -> Callable:
        import zenoh

        self.n += 1
        pkg, _, name = typename.split("/")
        self.tokens.append(
            self.session.liveliness().declare_token(
                f"@ros2_lv/0/{self.zid}/0/{self.n}/MP/%/%/fake/%{topic}/"
                f"{pkg}::msg::dds_::{name}_/{HASH(typename)}/2:2:,5:,:,:,,"
            )
        )
        congestion = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        pub = self.session.declare_publisher(key(topic, typename), congestion_control=congestion)
        self.tokens.append(pub)
        return pub.put

    def subscribe(self, topic: str, typename: str, fn, reliable: bool = False) -> None:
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

    def publisher(self, topic: str, typename: str, block: bool = False):
        put = self.raw_publisher(topic, typename)
        return lambda msg: put(bytes(TS.serialize_cdr(msg, typename)))

    def raw_publisher(self, topic: str, typename: str, block: bool = False) -> Callable:
        return self.t.publisher(topic, typename, self.qos).put

    def subscribe(self, topic: str, typename: str, fn, reliable: bool = False) -> None:
        """``reliable``: as a base's command subscription (diff_drive_controller's), so
        no command is lost; else best effort, as for sensor data."""
        from escort_robot.hardware.ros2.names import COMMAND_QOS

        self.t.subscribe(
            topic,
            typename,
            COMMAND_QOS if reliable else self.qos,
            lambda b, _s: fn(TS.deserialize_cdr(b, typename)),
        )


ODOM, IMAGE, INFO = "nav_msgs/msg/Odometry", "sensor_msgs/msg/Image", "sensor_msgs/msg/CameraInfo"
REPEAT_S = {"odom": 0.02, "image": 0.1}  # how often the newest is sent again


def serve_world(net: Zenoh | Dds) -> None:
    """``--world``: publish what arrives on stdin (see the module docstring) until it
    closes; print each command."""
    lock = threading.Lock()
    puts = {
        "odom": [net.raw_publisher("odom", ODOM, block=True)],
        "image": [
            net.raw_publisher("image_raw", IMAGE, block=True),
            net.raw_publisher("camera_info", INFO, block=True),
        ],
    }
    newest: dict[str, list[bytes]] = {}  # topic group -> its newest CDR, as sent
    stamp_s = [0.0]  # the newest odometry's stamp
    frozen = threading.Event()

    def send(group: str, *data: bytes) -> None:
        with lock:  # a repeat never overtakes what replaced it
            newest[group] = list(data)
            for put, cdr in zip(puts[group], data, strict=True):
                put(cdr)

    def repeat(group: str) -> None:
        while True:
            time.sleep(REPEAT_S[group])
            with lock:
                for put, cdr in zip(puts[group], newest.get(group, []), strict=False):
                    put(cdr)

    def on_cmd(msg: object) -> None:
        print(f"cmd {msg.linear.x!r} {msg.angular.z!r}", flush=True)  # type: ignore[attr-defined]

    net.subscribe("cmd_vel", "geometry_msgs/msg/Twist", on_cmd, reliable=True)
    for group in puts:
        threading.Thread(target=repeat, args=(group,), daemon=True).start()
    print("ready", flush=True)
    stdin = sys.stdin.buffer
    while len(head := stdin.read(5)) == 5:
        kind, (n,) = head[:1], struct.unpack("<I", head[1:])
        body = stdin.read(n)
        if kind == b"O":
            t_s, x, y, yaw, v, w = struct.unpack("<6d", body)
            stamp_s[0] = stamp_s[0] if frozen.is_set() else t_s
            t_s = stamp_s[0]
            send("odom", bytes(TS.serialize_cdr(odometry_msg(x, y, yaw, v, w, t_s), ODOM)))
        elif kind == b"I":
            t_s, fx, width, height = struct.unpack_from("<2d2I", body)
            pixels = np.frombuffer(body, np.uint8, offset=24).reshape(height, width, 3)
            send(
                "image",
                bytes(TS.serialize_cdr(image_msg(pixels, t_s), IMAGE)),
                bytes(TS.serialize_cdr(camera_info_msg(width, height, fx, t_s), INFO)),
            )
        elif kind == b"F":
            frozen.set()
        else:
            raise SystemExit(f"unknown record {kind!r}")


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
    ap.add_argument("--world", action="store_true", help="the sim's base and camera, from stdin")
    args = ap.parse_args()
    net = Zenoh(args.listen) if args.transport == "zenoh" else Dds()
    if args.world:
        serve_world(net)
        return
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
                odom = odometry_msg(x, y, yaw, v, om, stamp_s)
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
