"""What the robot tells the ROS graph during an escort: its tokens (what `ros2 topic
list` reads over rmw_zenoh), /diagnostics at 1 Hz, the escortee in odom, the mode."""

from __future__ import annotations

import dataclasses
import itertools
import json
import threading
import time

import pytest

zenoh = pytest.importorskip("zenoh")
pytest.importorskip("rosbags")

from escort_robot.clock import MonotonicClock  # noqa: E402
from escort_robot.config_load import load_config  # noqa: E402
from escort_robot.hardware import MockBase, MockBaseConfig, RecordingPrompter, open_camera  # noqa: E402
from escort_robot.hardware.ros2 import messages as m  # noqa: E402
from escort_robot.hardware.ros2.link import open_transport  # noqa: E402
from escort_robot.hardware.ros2.transport import LinkOptions  # noqa: E402
from escort_robot.motion import ExternalHeading  # noqa: E402
from escort_robot.runtime.bench_runtime import StandInPerception  # noqa: E402
from escort_robot.runtime.control_stack import ControlStack  # noqa: E402
from escort_robot.runtime.realtime import Runtime, RuntimeOptions  # noqa: E402
from escort_robot.runtime.ros2_graph import RosGraphPublisher  # noqa: E402

from .conftest import free_port  # noqa: E402

SMALL = {
    "robot": {"camera": {"width_px": 160, "height_px": 120}},
    "venue": {"limits": {"normal": {"linear": {"acceleration": 0.8, "jerk": 2.0}}}},
}


def listener(port: int) -> tuple[object, dict[str, list], list[str]]:
    """A plain zenoh session (the ROS side) collecting samples and tokens."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)
    got: dict[str, list] = {
        "diagnostics": [],
        "escort/escortee": [],
        "escort/mode": [],
        "escort/prompt": [],
    }
    tokens: list[str] = []
    lock = threading.Lock()

    def on(sample: object) -> None:
        key = str(sample.key_expr)  # type: ignore[attr-defined]
        with lock:
            for topic in got:
                if key.startswith(f"0/{topic}/"):
                    got[topic].append((time.monotonic(), key, sample.payload.to_bytes()))  # type: ignore[attr-defined]

    session.declare_subscriber("0/**", on)
    session.liveliness().declare_subscriber(
        "@ros2_lv/0/**", lambda s: tokens.append(str(s.key_expr)), history=True
    )
    return session, got, tokens


def test_an_escort_publishes_diagnostics_the_escortee_and_the_mode() -> None:
    port = free_port()
    transport = open_transport(
        LinkOptions(connect=(), listen=(f"tcp/127.0.0.1:{port}",), node="escort_robot")
    )
    session, got, tokens = listener(port)
    cfg = load_config(overrides=SMALL)
    clock = MonotonicClock()
    base = MockBase(MockBaseConfig.from_robot(cfg.robot), clock)
    camera = open_camera("mock://?fps=30&width=160&height=120", clock)
    stack = ControlStack(cfg, base, clock, ExternalHeading(), RecordingPrompter())
    graph = RosGraphPublisher(
        transport, robot_name="test", camera=camera, base=base, now_s=clock.now_s
    )
    stack.listeners.append(graph.on_tick)
    ticks: list = []
    stack.listeners.append(ticks.append)
    runtime = Runtime(
        stack, camera, StandInPerception(cfg.robot.camera), options=RuntimeOptions(camera_stall_s=2)
    )
    try:
        runtime.start()
        time.sleep(2.6)
        # A prompt as the behaviours say one (a record the tick hands over, with it).
        said = dataclasses.replace(ticks[-1].decision, prompt="please stay close")
        graph.on_tick(dataclasses.replace(ticks[-1], decision=said))
        end = time.monotonic() + 2.0
        while not got["escort/prompt"] and time.monotonic() < end:
            time.sleep(0.01)
    finally:
        runtime.close()
        graph.close()
        transport.close()
        session.close()  # type: ignore[attr-defined]

    # Discovery: a node and a publisher token per topic, with rmw_zenoh's layout.
    pubs = [t for t in tokens if "/MP/" in t]
    assert any(t.endswith("/escort_robot") and "/NN/" in t for t in tokens)
    for topic, typename in (
        ("%diagnostics", m.DIAGNOSTIC_ARRAY),
        ("%escort%escortee", m.POINT_STAMPED),
    ):
        assert any(f"/escort_robot/{topic}/" in t and m.type_hash(typename) in t for t in pubs)

    diags = got["diagnostics"]
    gaps = [b[0] - a[0] for a, b in itertools.pairwise(diags[:-1])]
    assert len(diags) >= 3 and all(0.8 < g < 1.3 for g in gaps)  # 1 Hz (+ one at close)
    arrays = [m.decode(d[2], m.DIAGNOSTIC_ARRAY) for d in diags]
    statuses = [{s.name: s for s in a.status} for a in arrays]

    def mode(by_name: dict) -> str:
        return {kv.key: kv.value for kv in by_name["escort_robot: controller"].values}["mode"]

    escorting = [b for b in statuses if mode(b) == "escorting"]
    assert escorting, [mode(b) for b in statuses]
    by_name = escorting[-1]
    assert by_name["escort_robot: camera"].level == 0  # OK
    assert {kv.key for kv in by_name["escort_robot: camera"].values} >= {"dropped", "frames"}
    assert by_name["escort_robot: base"].message == "ok"

    points = [m.decode(p, m.POINT_STAMPED) for _, _, p in got["escort/escortee"]]
    assert len(points) > 10
    last = points[-1]
    assert last.header.frame_id == "odom"
    # The escortee in odom: the robot's odometry pose plus the estimate (robot frame,
    # about 1.75 m behind) of the same tick; the robot drove forward along x.
    in_odom = [
        t.odometry.x_m + t.estimate.x_m
        for t in ticks
        if t.estimate and t.estimate.seen and t.odometry
    ]
    assert min(abs(last.point.x - x) for x in in_odom) < 0.02
    assert points[-1].point.x > points[0].point.x + 0.2  # it walked along with the robot
    assert abs(m.stamp_of(last.header) - time.time()) < 5.0  # a wall-clock stamp

    modes = [m.decode(p, m.STRING).data for _, _, p in got["escort/mode"]]
    assert "escorting" in modes
    prompts = [m.decode(p, m.STRING).data for _, _, p in got["escort/prompt"]]
    assert prompts == ["please stay close"]


ROBOT_YAML = "name: test\ncamera:\n  width_px: 160\n  height_px: 120\n"


@pytest.fixture
def robot(tmp_path: object) -> str:
    from pathlib import Path

    path = Path(str(tmp_path)) / "robot.yaml"
    path.write_text(ROBOT_YAML)
    return str(path)


def test_run_with_ros2_publishes_and_refuses_an_unreachable_graph(
    robot: str, caplog: pytest.LogCaptureFixture
) -> None:
    from escort_robot import cli

    caplog.set_level("INFO")
    base = ["run", "--robot", robot, "--camera", "mock://?fps=30&width=160&height=120"]
    base += ["--base", "mock://", "--perception", "scripted", "--max-frames", "45"]
    port = free_port()
    session, got, _ = listener_that_listens(port)
    try:
        assert cli.main([*base, "--ros2", f"ros2://?connect=tcp/127.0.0.1:{port}"]) == 0
    finally:
        session.close()  # type: ignore[attr-defined]
    assert got["diagnostics"] and got["escort/mode"]
    # The run closed its session: no thread of it is left to keep the process alive
    # (a zenoh callback thread did, and `run --ros2` never exited after SIGTERM).
    # (A callback thread of a closed zenoh session may take a moment to end under load;
    # one of a session left open never does, and hung pytest at exit.)
    others = [t for t in threading.enumerate() if not t.daemon and t is not threading.main_thread()]
    for t in others:
        t.join(timeout=2.0)
    lingering = [t.name for t in others if t.is_alive()]
    assert lingering == []
    nobody = free_port()
    code = cli.main(
        [*base, "--ros2", f"ros2://?connect=tcp/127.0.0.1:{nobody}&connect_timeout_ms=200"]
    )
    assert code == 4
    lines = [r.getMessage() for r in caplog.records if r.levelname == "ERROR"]
    assert lines == [
        f"refusing to start: --ros2: no zenoh router or peer at tcp/127.0.0.1:{nobody} "
        "within 0.2 s (is rmw_zenohd running? set connect=)"
    ]
    assert cli.main([*base, "--ros2", "ros2://?domian=3"]) == 2  # a typo: usage


def listener_that_listens(port: int) -> tuple[object, dict[str, list], list[str]]:
    """As :func:`listener`, but this side listens and the robot connects (as to a router)."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    conf.insert_json5("connect/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)
    got: dict[str, list] = {"diagnostics": [], "escort/mode": []}

    def on(sample: object) -> None:
        key = str(sample.key_expr)  # type: ignore[attr-defined]
        for topic in got:
            if key.startswith(f"0/{topic}/"):
                got[topic].append(sample.payload.to_bytes())  # type: ignore[attr-defined]

    session.declare_subscriber("0/**", on)
    return session, got, []
