"""A full disk stops the recording with one clear log line, never the caller."""

from __future__ import annotations

import errno
import logging
import os
from pathlib import Path
from typing import Any

import pytest

from escort_robot.motion.profile import MotionSample
from escort_robot.recording import Recorder, read_recording
from escort_robot.records import TickRecord
from escort_robot.types import Command, Decision, Mode, Twist


class QuotaFile:
    """A real file on a disk that fills up after ``quota_bytes``: the write that crosses
    the quota writes what fits, then raises ENOSPC, as the kernel does."""

    def __init__(self, path: Path, quota_bytes: int) -> None:
        self._f = open(path, "wb")  # noqa: SIM115 - closed by the recorder
        self.quota_bytes = quota_bytes
        self.written = 0

    def write(self, data: bytes) -> int:
        room = self.quota_bytes - self.written
        if len(data) > room:
            self._f.write(data[: max(room, 0)])
            self.written += max(room, 0)
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.written += len(data)
        return self._f.write(data)

    def flush(self) -> None:
        self._f.flush()

    def tell(self) -> int:
        return self._f.tell()

    def fileno(self) -> int:
        return self._f.fileno()

    def close(self) -> None:
        self._f.close()


def _tick(k: int) -> TickRecord:
    t = k * 0.02
    return TickRecord(
        stamp_s=t,
        odometry=None,
        observation=None,
        accepted=None,
        estimate=None,
        decision=Decision(t, Mode.ESCORTING, 1.0, "cruising, and a reason long enough " * 4),
        motion=MotionSample(Twist(1.0, 0.0), 0.0, 0.0, False),
        command=Command(t, Twist(1.0, 0.0), Mode.ESCORTING),
    )


def _stopped_lines(caplog: pytest.LogCaptureFixture) -> list[str]:
    return [r.getMessage() for r in caplog.records if "recording stopped" in r.getMessage()]


@pytest.mark.parametrize("background", [False, True])
def test_full_disk_stops_recording_not_the_loop(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, background: bool
) -> None:
    caplog.set_level(logging.ERROR, logger="escort_robot.recording")
    path = tmp_path / "full.mcap"
    stream: Any = QuotaFile(path, quota_bytes=40_000)
    # Small chunks: flushes are driven by bytes, so both modes flush the same way.
    rec = Recorder(path, stream=stream, background=background, chunk_bytes=4096)
    for k in range(3000):  # ~1.5 MB of messages for a 40 kB disk
        assert rec.record_tick(_tick(k)) is None  # returns normally, every time
    rec.close()
    assert rec.stopped
    assert rec.error == "No space left on device"
    assert _stopped_lines(caplog) == [f"recording stopped: {path}: No space left on device"]
    # Everything flushed before the disk filled up is still there, in order.
    flushed_before_full = rec.stats.ticks_flushed  # frozen when recording stopped
    back = read_recording(path)
    assert flushed_before_full > 0
    assert len(back.ticks) >= flushed_before_full
    assert [t.stamp_s for t in back.ticks] == [k * 0.02 for k in range(len(back.ticks))]


def test_a_disk_that_is_always_full(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    # (/dev/full itself is refused as a target: a device is not a recording.)
    caplog.set_level(logging.ERROR, logger="escort_robot.recording")
    path = tmp_path / "full.mcap"
    rec = Recorder(path, stream=QuotaFile(path, quota_bytes=0), background=False)
    assert rec.stopped  # the header's write already failed
    for k in range(10):
        rec.record_tick(_tick(k))
    rec.record_event("note", "still running", 0.2)
    rec.close()
    assert rec.stopped
    assert _stopped_lines(caplog) == [f"recording stopped: {path}: No space left on device"]


def test_a_folder_that_does_not_exist_is_an_error_at_start(tmp_path: Path) -> None:
    from escort_robot.recording import RecordingError

    with pytest.raises(RecordingError, match=r"no_such_dir/x\.mcap: cannot create: No such file"):
        Recorder(tmp_path / "no_such_dir" / "x.mcap")
