"""Loopback fixtures for the ROS 2 tests: a free port and a fake ROS peer process."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

PEER = Path(__file__).with_name("ros_peer.py")
DDS_XML = """<CycloneDDS><Domain Id="any"><General>
<Interfaces><NetworkInterface address="127.0.0.1"/></Interfaces>
<AllowMulticast>false</AllowMulticast></General>
<Discovery><ParticipantIndex>auto</ParticipantIndex><MaxAutoParticipantIndex>50</MaxAutoParticipantIndex>
<Peers><Peer Address="127.0.0.1"/></Peers></Discovery></Domain></CycloneDDS>"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Peer:
    """A running ros_peer.py; ``lines`` collects what it prints."""

    def __init__(self, args: list[str], env: dict[str, str]) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, str(PEER), *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=env,
        )
        assert self.proc.stdout is not None
        first = self.proc.stdout.readline().strip()
        assert first == "ready", f"peer did not start: {first}{self.proc.stdout.read()}"
        self.lines: list[str] = []
        threading.Thread(target=self._drain, daemon=True).start()

    def _drain(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.strip())

    def commands(self) -> list[tuple[float, float]]:
        return [
            (float(p[1]), float(p[2]))
            for p in (ln.split() for ln in list(self.lines))
            if len(p) == 3 and p[0] == "cmd"
        ]

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(5)


@pytest.fixture
def dds_env(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> dict[str, str]:
    """Cyclone on loopback only, multicast off, for this process and its peers."""
    xml = tmp_path / "cyclonedds.xml"
    xml.write_text(DDS_XML)
    monkeypatch.setenv("CYCLONEDDS_URI", xml.as_uri())
    return dict(os.environ)


@pytest.fixture
def start_peer() -> Iterator:
    peers: list[Peer] = []

    def start(*args: str, env: dict[str, str] | None = None) -> Peer:
        peer = Peer(list(args), env or dict(os.environ))
        peers.append(peer)
        return peer

    yield start
    for p in peers:
        p.kill()
