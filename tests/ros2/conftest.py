"""Loopback fixtures for the ROS 2 tests: a free port and a fake ROS peer process."""

from __future__ import annotations

import contextlib
import os
import socket
import struct
import subprocess
import sys
import threading
from collections.abc import Callable, Iterator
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
    """A running ros_peer.py; ``lines`` collects what it prints, ``on_command`` (if set
    before it starts) is called with each command it heard, on a thread of this
    process's; :meth:`send` writes a record to its stdin (``--world``)."""

    def __init__(
        self,
        args: list[str],
        env: dict[str, str],
        on_command: Callable[[float, float], None] | None = None,
    ) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, str(PEER), *args],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            env=env,
        )
        assert self.proc.stdout is not None
        first = self.proc.stdout.readline().decode().strip()
        assert first == "ready", f"peer did not start: {first}{self.proc.stdout.read().decode()}"
        self.lines: list[str] = []
        self.on_command = on_command
        self._stdin_lock = threading.Lock()
        threading.Thread(target=self._drain, daemon=True).start()

    def _drain(self) -> None:
        assert self.proc.stdout is not None
        for raw in self.proc.stdout:
            line = raw.decode().strip()
            parts = line.split()
            if self.on_command is not None and len(parts) == 3 and parts[0] == "cmd":
                self.on_command(float(parts[1]), float(parts[2]))
            self.lines.append(line)

    def send(self, kind: bytes, payload: bytes = b"") -> None:
        assert self.proc.stdin is not None
        with self._stdin_lock:
            self.proc.stdin.write(kind + struct.pack("<I", len(payload)) + payload)
            self.proc.stdin.flush()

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
        if self.proc.stdin is not None:
            # It may have died with bytes unread: nothing to flush then.
            with contextlib.suppress(BrokenPipeError):
                self.proc.stdin.close()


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

    def start(
        *args: str,
        env: dict[str, str] | None = None,
        on_command: Callable[[float, float], None] | None = None,
    ) -> Peer:
        peer = Peer(list(args), env or dict(os.environ), on_command)
        peers.append(peer)
        return peer

    yield start
    for p in peers:
        p.kill()
