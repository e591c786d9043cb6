"""The operator view bound off loopback: nothing of the robot without the token.

An outside probe found ``/api/frame.jpg`` (the live camera: escortees and bystanders)
and ``/api/state`` open to the LAN, also for a foreign ``Host`` (DNS rebinding), a
chunked 10 kB body accepted where 413 was documented, and ``OPTIONS`` answered 200.
"""

from __future__ import annotations

import socket
from collections.abc import Iterator

import numpy as np
import pytest

from escort_robot.config import OperatorConfig
from escort_robot.operator import LatestFrame, OperatorServer
from escort_robot.types import BoxPx, Mode, Observation, PersonDetection

from .test_operator_api import TOKEN, Rig, _assert_untouched, _rig

LAN = "0.0.0.0"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
READ_ONLY = ["/api/state", "/api/frame.jpg"]


def _lan_rig(token: str | None = TOKEN) -> Rig:
    frames = LatestFrame(width_px=320)
    rig = _rig(token=token, frames=frames)
    rig.server = OperatorServer(
        rig.stack,
        OperatorConfig(host=LAN, token=token, port=0) if token else _unchecked_lan_cfg(),
        frame_source=frames.jpeg,
        on_start=lambda: rig.starts.append(rig.clock.now_s()),
        host_names=frozenset({"robot-7", "robot-7.local"}),
    )
    rig.client = rig.server.app.test_client()
    person = PersonDetection(BoxPx(400.0, 100.0, 560.0, 700.0), 0.9)
    frames.put(
        np.full((180, 320, 3), 90, np.uint8),
        Observation(0.0, 1, person, (person,)),
        box_scale=0.25,
    )
    return rig


def _unchecked_lan_cfg() -> OperatorConfig:
    # The config loader refuses this; the server must still not serve the camera.
    return OperatorConfig.model_construct(host=LAN, token=None, port=0)


@pytest.fixture
def lan() -> Iterator[Rig]:
    yield _lan_rig()


# ---------------------------------------------------------------- the token


@pytest.mark.parametrize("path", READ_ONLY)
@pytest.mark.parametrize("method", ["GET", "HEAD"])
def test_off_loopback_the_camera_and_state_need_the_token(lan: Rig, path: str, method: str) -> None:
    host = {"Host": "192.168.1.20:8765"}
    r = lan.client.open(path, method=method, headers=host)
    assert r.status_code == 401
    assert r.headers["WWW-Authenticate"].startswith("Bearer")
    assert b"\xff\xd8" not in r.data  # no JPEG
    assert "mode" not in (r.get_json(silent=True) or {})
    wrong = lan.client.open(
        path, method=method, headers={**host, "Authorization": "Bearer not-it-at-all"}
    )
    assert wrong.status_code == 403
    ok = lan.client.open(path, method=method, headers={**host, **AUTH})
    assert ok.status_code == 200
    if method == "GET" and path.endswith(".jpg"):
        assert ok.data[:2] == b"\xff\xd8"


def test_off_loopback_the_page_itself_is_served_without_a_token(lan: Rig) -> None:
    for path in ("/", "/static/app.js", "/static/style.css"):
        assert lan.client.get(path, headers={"Host": "10.0.0.5"}).status_code == 200, path
    # ...and holds nothing of the robot's: the state comes from /api/state.
    page = lan.client.get("/", headers={"Host": "10.0.0.5"}).data
    assert b"idle" not in page.lower()


def test_off_loopback_without_a_configured_token_nothing_is_served() -> None:
    rig = _lan_rig(token=None)
    for path in READ_ONLY:
        r = rig.client.get(path, headers={"Host": "10.0.0.5", **AUTH})
        assert r.status_code == 403 and "no operator.token" in r.get_json()["error"]


def test_on_loopback_the_read_only_endpoints_stay_open() -> None:
    rig = _rig(frames=None)
    assert rig.client.get("/api/state").status_code == 200


# ------------------------------------------------------------ Host checking


@pytest.mark.parametrize(
    "host", ["evil.example", "evil.example:8765", "robot-7.evil.example", "localhost.evil"]
)
@pytest.mark.parametrize("path", [*READ_ONLY, "/"])
def test_off_loopback_a_foreign_host_is_refused_even_with_the_token(
    lan: Rig, host: str, path: str
) -> None:
    r = lan.client.get(path, headers={"Host": host, **AUTH})
    assert r.status_code == 400
    assert "not served here" in r.get_json()["error"]
    assert lan.client.post("/api/start", headers={"Host": host, **AUTH}).status_code == 400
    _assert_untouched(lan, Mode.IDLE)


@pytest.mark.parametrize(
    "host",
    ["192.168.1.20:8765", "10.0.0.5", "[fe80::1]:8765", "localhost", "robot-7", "ROBOT-7.local."],
)
def test_off_loopback_addresses_and_the_robots_own_names_are_served(lan: Rig, host: str) -> None:
    assert lan.client.get("/api/state", headers={"Host": host, **AUTH}).status_code == 200


def test_host_rules() -> None:
    from escort_robot.operator.guard import host_allowed, own_host_names

    names = frozenset({"robot-7"})
    assert host_allowed("127.0.0.1:80", "127.0.0.1", names)
    assert not host_allowed("10.0.0.5", "127.0.0.1", names)  # loopback: loopback only
    assert not host_allowed("robot-7", "127.0.0.1", names)
    assert host_allowed("10.0.0.5", "0.0.0.0", names)
    assert host_allowed("robot.venue.lan", "robot.venue.lan", names)  # the bound name
    assert not host_allowed("evil.example", "0.0.0.0", names)
    assert not host_allowed("", "0.0.0.0", names)
    assert all(n == n.lower() for n in own_host_names())


# ------------------------------------------------------------ bodies, OPTIONS


@pytest.mark.parametrize("path", ["/api/auth", "/api/state", "/api/frame.jpg", "/api/start", "/"])
def test_options_is_not_served(lan: Rig, path: str) -> None:
    loop = _rig()
    for rig in (lan, loop):
        r = rig.client.open(path, method="OPTIONS", headers={"Host": "127.0.0.1", **AUTH})
        assert r.status_code == 405, (path, r.status_code)
        assert "Access-Control-Allow-Origin" not in r.headers
    _assert_untouched(loop, Mode.IDLE)


def _raw_request(port: int, head: str, body: bytes) -> tuple[int, bytes]:
    with socket.create_connection(("127.0.0.1", port), timeout=10) as sock:
        sock.sendall(head.encode() + body)
        data = b""
        while b"\r\n\r\n" not in data:
            part = sock.recv(65536)
            if not part:
                break
            data += part
    status = int(data.split(b" ", 2)[1])
    return status, data


def _chunked(payload: bytes, chunk_bytes: int = 1000) -> bytes:
    out = b""
    for i in range(0, len(payload), chunk_bytes):
        part = payload[i : i + chunk_bytes]
        out += f"{len(part):x}\r\n".encode() + part + b"\r\n"
    return out + b"0\r\n\r\n"


@pytest.mark.parametrize("endpoint", ["cancel", "start", "auth"])
def test_a_chunked_body_over_the_limit_is_refused_on_a_real_socket(
    endpoint: str,
) -> None:
    rig = _rig()
    server = OperatorServer(rig.stack, OperatorConfig(token=TOKEN, port=0)).start()
    try:
        head = (
            f"POST /api/{endpoint} HTTP/1.1\r\nHost: 127.0.0.1\r\n"
            f"Authorization: Bearer {TOKEN}\r\nTransfer-Encoding: chunked\r\n"
            "Connection: close\r\n\r\n"
        )
        status, _ = _raw_request(server.port, head, _chunked(b"x" * 10_000))
        assert status == 413
        _assert_untouched(rig, Mode.IDLE)
        small, _ = _raw_request(server.port, head, _chunked(b"{}"))
        assert small == (204 if endpoint == "auth" else 202)
    finally:
        server.stop()


def test_a_malformed_chunked_body_is_a_400_not_a_crash(caplog: pytest.LogCaptureFixture) -> None:
    rig = _rig()
    server = OperatorServer(rig.stack, OperatorConfig(token=TOKEN, port=0)).start()
    try:
        head = (
            "POST /api/cancel HTTP/1.1\r\nHost: 127.0.0.1\r\n"
            f"Authorization: Bearer {TOKEN}\r\nTransfer-Encoding: chunked\r\n"
            "Connection: close\r\n\r\n"
        )
        status, _ = _raw_request(server.port, head, b"zz\r\nnot hex\r\n0\r\n\r\n")
        assert status == 400
        _assert_untouched(rig, Mode.IDLE)
        assert "Traceback" not in caplog.text
    finally:
        server.stop()
