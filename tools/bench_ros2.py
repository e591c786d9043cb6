"""Bench: the latency ROS 2 on the wire adds between a frame's capture and the command.

    .venv/bin/python tools/bench_ros2.py --json runs/bench/ros2.json [--frames 300]

Perception and the controller are the same whatever carries frames and commands, so
what the wire adds is: the image's way from the camera driver's publish to
``Camera.read()`` (transport, CDR decode, pixel conversion) plus the command's way from
``MotorDriver.send()`` to the base driver's subscription. Each case runs that loop on
every frame: read, then send a Twist carrying the frame's index, and the far end (a
second process, ``--peer``) stamps the command's arrival against the frame's publish
time on the same host's wall clock. ``mock://`` camera and base run the same loop in
one process (capture stamp to send returned): the baseline.

Cases: zenoh (peer mode, tcp/127.0.0.1, no scouting) and DDS (Cyclone, loopback, no
multicast), each with a 640x360 bgr8 ``Image`` and a JPEG ``CompressedImage``.
"""

from __future__ import annotations

import argparse
import bisect
import datetime
import json
import math
import os
import platform
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

# The command carries its frame's capture stamp in angular.z: (stamp - epoch) * 1e-6 rad/s,
# harmless to any base, exact to well under a microsecond in a float64.
STAMP_SCALE = 1e-6
WIDTH, HEIGHT = 640, 360


class WallClock:
    """Both processes stamp on the host's wall clock, so one-way delays are comparable."""

    def now_s(self) -> float:
        return time.time()

    def sleep_until(self, t_s: float) -> None:
        while (left := t_s - time.time()) > 0:
            time.sleep(min(left, 0.001))


# ------------------------------------------------------------------------- peer side


def peer(transport: str, listen: str, compressed: bool, frames: int, epoch: float) -> None:
    import cv2

    from escort_robot.hardware.ros2 import messages as m
    from escort_robot.hardware.ros2.link import open_transport
    from escort_robot.hardware.ros2.names import COMMAND_QOS, SENSOR_QOS
    from escort_robot.hardware.ros2.transport import LinkOptions

    t = open_transport(
        LinkOptions(transport=transport, connect=(), listen=(listen,), node="bench_peer")  # type: ignore[arg-type]
    )
    image_type = m.COMPRESSED_IMAGE if compressed else m.IMAGE
    topic = "image_raw/compressed" if compressed else "image_raw"
    img_pub = t.publisher(topic, image_type, SENSOR_QOS)
    odom_pub = t.publisher("odom", m.ODOMETRY, SENSOR_QOS)
    sent: list[float] = []  # publish stamps, rising
    got: list[float] = []
    done: set[float] = set()
    lock = threading.Lock()

    def on_cmd(data: bytes, _ns: float) -> None:
        now = time.time()
        msg = m.decode(data, m.TWIST)
        if msg.angular.z == 0.0:
            return  # a stop
        # The bench's frame stamp is the header's plus the transport's least delay
        # (StampMap), so the frame is the newest published at or before it.
        seen = epoch + msg.angular.z / STAMP_SCALE
        with lock:
            i = bisect.bisect_right(sent, seen + 1e-9) - 1
            if i >= 0 and sent[i] not in done:
                done.add(sent[i])
                got.append(now - sent[i])

    t.subscribe("cmd_vel", m.TWIST, COMMAND_QOS, on_cmd)
    m.warm_up(image_type, m.ODOMETRY, m.TWIST)
    print("ready", flush=True)
    # A smooth scene with some texture (a coarse random image enlarged): JPEG sizes and
    # decode times like a camera's (~30 kB), unlike pure noise.
    coarse = np.random.default_rng(0).integers(0, 255, (HEIGHT // 8, WIDTH // 8, 3), np.uint8)
    base = cv2.resize(coarse, (WIDTH, HEIGHT), interpolation=cv2.INTER_LINEAR)
    next_s = time.time() + 1.0  # let the bench subscribe
    odom = m.default(m.ODOMETRY)
    k = 0
    next_odom_s = time.time()
    while k < frames + 30:
        now = time.time()
        if now >= next_odom_s:  # 50 Hz, as a diff_drive_controller publishes
            next_odom_s += 0.02
            odom.header = m.header(now, "odom")
            odom_pub.put(m.encode(odom, m.ODOMETRY))
        if now >= next_s:
            next_s += 1 / 30
            img = base.copy()
            img[:, (8 * k) % WIDTH : (8 * k) % WIDTH + 8] = 255
            if compressed:
                _ok, jpeg = cv2.imencode(".jpg", img)
                msg = m.msg_class(m.COMPRESSED_IMAGE)(header=None, format="jpeg", data=jpeg.ravel())
            else:
                msg = m.msg_class(m.IMAGE)(
                    header=None, height=HEIGHT, width=WIDTH, encoding="bgr8",
                    is_bigendian=0, step=WIDTH * 3, data=img.ravel(),
                )  # fmt: skip
            k += 1
            stamp = time.time()
            msg.header = m.header(stamp, "camera")
            data = m.encode(msg, image_type)
            with lock:
                sent.append(stamp)
            img_pub.put(data)
        time.sleep(max(0.0, min(next_s, next_odom_s) - time.time()))
    time.sleep(0.5)
    with lock:
        print(json.dumps(got), flush=True)
    t.close()


# ------------------------------------------------------------------------ bench side


def pct_ms(values: list[float], q: float) -> float:
    return round(float(np.percentile(np.asarray(values) * 1e3, q)), 3)


def summary(values: list[float], frames: int) -> dict[str, float | int]:
    return {
        "p50_ms": pct_ms(values, 50),
        "p99_ms": pct_ms(values, 99),
        "max_ms": pct_ms(values, 100),
        "measured": len(values),
        "frames_published": frames + 30,  # the peer runs on 1 s past the bench
    }


def run_mock(frames: int, epoch: float) -> dict[str, float | int]:
    from escort_robot.clock import MonotonicClock
    from escort_robot.hardware import open_base, open_camera
    from escort_robot.types import Twist

    clock = MonotonicClock()
    camera = open_camera(f"mock://?fps=30&width={WIDTH}&height={HEIGHT}", clock)
    base = open_base("mock://", clock)
    values = []
    with camera, base:
        for _ in range(frames):
            frame = camera.read()
            base.send(Twist(0.0, (frame.stamp_s - epoch) * STAMP_SCALE))
            values.append(clock.now_s() - frame.stamp_s)
    return summary(values, frames)


def run_wire(transport: str, compressed: bool, frames: int, epoch: float) -> dict[str, float | int]:
    from escort_robot.hardware import DriverError, open_base, open_camera
    from escort_robot.types import Twist

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    endpoint = f"tcp/127.0.0.1:{port}"
    proc = subprocess.Popen(
        [
            sys.executable,
            __file__,
            "--peer",
            transport,
            endpoint,
            str(int(compressed)),
            str(frames),
            repr(epoch),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None
    assert proc.stdout.readline().strip() == "ready"
    clock = WallClock()
    link = f"transport={transport}&connect={endpoint}&connect_timeout_s=5"
    topic = "image_raw/compressed" if compressed else "image_raw"
    camera = open_camera(f"ros2://{topic}?{link}&info=none", clock)
    base = open_base(f"ros2://cmd_vel?{link}&odom_timeout_ms=500", clock)
    faults = 0
    try:
        with base, camera:
            end = time.time() + frames / 30 + 5
            while time.time() < end:
                try:
                    frame = camera.read()
                except Exception:
                    break  # the peer has finished
                try:
                    base.send(Twist(0.0, (frame.stamp_s - epoch) * STAMP_SCALE))
                except DriverError:
                    faults += 1  # stale odometry: the controller would have faulted
        out = proc.stdout.read().strip().splitlines()
        values = json.loads(out[-1])
    finally:
        proc.kill()
        proc.wait(5)
    result = summary(values, frames)
    result["dropped_at_camera"] = camera.stats.dropped
    result["stale_odometry_sends"] = faults
    return result


def cpu_model() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return platform.processor() or "unknown"
    for line in out.splitlines():
        if line.startswith("Model name:"):
            return line.split(":", 1)[1].strip()
    return "unknown"


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == "--peer":
        _, _, transport, listen, compressed, frames, epoch = sys.argv
        peer(transport, listen, compressed == "1", int(frames), float(epoch))
        return 0
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", type=Path, required=True, help="write the figures here")
    ap.add_argument("--frames", type=int, default=300, help="frames per case (30 per second)")
    ap.add_argument("--cases", default="mock,zenoh,zenoh-jpeg,dds,dds-jpeg")
    args = ap.parse_args()
    if args.frames < 10:
        print("bench_ros2: --frames must be at least 10", file=sys.stderr)
        return 2
    if "CYCLONEDDS_URI" not in os.environ:  # loopback only, no multicast
        xml = Path(tempfile.mkdtemp()) / "cyclonedds.xml"
        xml.write_text(
            '<CycloneDDS><Domain Id="any"><General><Interfaces><NetworkInterface '
            'address="127.0.0.1"/></Interfaces><AllowMulticast>false</AllowMulticast>'
            "</General><Discovery><ParticipantIndex>auto</ParticipantIndex><Peers><Peer "
            'Address="127.0.0.1"/></Peers></Discovery></Domain></CycloneDDS>'
        )
        os.environ["CYCLONEDDS_URI"] = xml.as_uri()
    load_before = round(os.getloadavg()[0], 2)
    cases = {}
    epoch = float(math.floor(time.time()))
    for case in args.cases.split(","):
        if case == "mock":
            cases[case] = run_mock(args.frames, time.monotonic() - 1.0)
        elif case in ("zenoh", "zenoh-jpeg", "dds", "dds-jpeg"):
            transport = "dds" if case.startswith("dds") else "zenoh"
            cases[case] = run_wire(transport, case.endswith("-jpeg"), args.frames, epoch)
        else:
            print(f"bench_ros2: unknown case {case!r}", file=sys.stderr)
            return 2
        print(case, cases[case], flush=True)
    base = cases.get("mock")
    if base is not None:
        for name, c in cases.items():
            if name != "mock":
                c["extra_p50_ms"] = round(c["p50_ms"] - base["p50_ms"], 3)
                c["extra_p99_ms"] = round(c["p99_ms"] - base["p99_ms"], 3)
    report = {
        "what": "capture-to-command latency: camera read + base send, one frame each",
        "image": f"{WIDTH}x{HEIGHT}",
        "machine": cpu_model(),
        "cpus": os.cpu_count(),
        # The bench host is shared: the load it ran under, before and after.
        "load_average_1min_before_after": [load_before, round(os.getloadavg()[0], 2)],
        "date_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "cases": cases,
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
