"""A recorder killed with SIGKILL leaves a file that holds everything it flushed."""

from __future__ import annotations

import os
import random
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

from mcap.reader import NonSeekingReader, make_reader

from escort_robot.config import RecordingConfig
from escort_robot.recording import Recorder, read_recording, to_json
from escort_robot.recording.recover import recover
from escort_robot.recording.schema import CHANNELS
from escort_robot.records import TickRecord

# The child records a 50 Hz stream of ticks in the background mode the robot uses
# and prints how many ticks the recorder reports as flushed, each time that grows.
CHILD = r"""
import sys, time
from escort_robot.config import RecordingConfig
from escort_robot.motion.profile import MotionSample
from escort_robot.recording import Recorder
from escort_robot.records import TickRecord
from escort_robot.types import Command, Decision, Mode, Odometry, Twist

rec = Recorder(sys.argv[1], RecordingConfig(flush_interval_s=0.2))
print("started", flush=True)
last = 0
k = 0
while True:
    t = k * 0.02
    v = min(1.0, 0.1 * t)
    rec.record_tick(TickRecord(
        stamp_s=t,
        odometry=Odometry(t, 0.05 * t * t, 0.0, 0.0, v, 0.0),
        observation=None,
        accepted=None,
        estimate=None,
        decision=Decision(t, Mode.ESCORTING, 1.0, f"cruising {k}"),
        motion=MotionSample(Twist(v, 0.0), 0.1, 0.0, False),
        command=Command(t, Twist(v, 0.0), Mode.ESCORTING),
    ), reference_captured=True)
    k += 1
    if rec.stats.ticks_flushed != last:
        last = rec.stats.ticks_flushed
        print(f"flushed {last}", flush=True)
    time.sleep(0.002)
"""


def _readline(proc: subprocess.Popen[str], timeout_s: float) -> str:
    assert proc.stdout is not None
    ready, _, _ = select.select([proc.stdout], [], [], timeout_s)
    if not ready:
        raise AssertionError(f"child printed nothing in {timeout_s} s")
    return proc.stdout.readline()


def test_sigkill_leaves_every_flushed_tick_readable(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert _readline(proc, 60.0).strip() == "started", proc.stderr
        time.sleep(1.0)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    flushed = [int(line.split()[1]) for line in out.splitlines() if line.startswith("flushed")]
    assert flushed, "the child never flushed in a second (flush_interval_s = 0.2)"
    last_flushed = flushed[-1]

    # mcap's own reader opens the file and reads every complete chunk before the cut.
    ticks_seen = 0
    with open(path, "rb") as f:
        try:
            for _, channel, _ in NonSeekingReader(f).iter_messages(log_time_order=False):
                ticks_seen += channel.topic == CHANNELS["tick"].topic
        except Exception:
            pass  # the unflushed tail: no footer, maybe half a chunk
    assert ticks_seen >= last_flushed > 0

    rec = read_recording(path)
    stamps = [t.stamp_s for t in rec.ticks]
    assert len(stamps) >= last_flushed
    assert stamps == [k * 0.02 for k in range(len(stamps))], "ticks lost or reordered"
    assert [i.tick for i in rec.tick_infos] == list(range(len(stamps)))
    assert all(t.decision.reason == f"cruising {k}" for k, t in enumerate(rec.ticks))

    # mcap's indexed reader refuses the cut file (no footer); `recording recover`
    # writes one that it, and the stream reader in log-time order, read whole.
    recovered = recover(path)
    assert recovered.target == tmp_path / "killed.recovered.mcap"
    topic = CHANNELS["tick"].topic
    with open(recovered.target, "rb") as f:
        indexed = [m.log_time for _, ch, m in make_reader(f).iter_messages() if ch.topic == topic]
    with open(recovered.target, "rb") as f:
        in_order = NonSeekingReader(f).iter_messages(log_time_order=True)
        streamed = [m.log_time for _, ch, m in in_order if ch.topic == topic]
    assert len(indexed) == len(streamed) == len(stamps) >= last_flushed
    assert indexed == streamed == sorted(indexed)


def _ticks(n: int) -> list[TickRecord]:
    from escort_robot.motion.profile import MotionSample
    from escort_robot.types import Command, Decision, Mode, Twist

    return [
        TickRecord(
            stamp_s=k * 0.01,
            odometry=None,
            observation=None,
            accepted=None,
            estimate=None,
            decision=Decision(k * 0.01, Mode.ESCORTING, 1.0, f"tick {k}"),
            motion=MotionSample(Twist(0.5, 0.0), 0.0, 0.0, False),
            command=Command(k * 0.01, Twist(0.5, 0.0), Mode.ESCORTING),
        )
        for k in range(n)
    ]


def test_a_file_cut_at_any_byte_yields_every_tick_flushed_before_the_cut(tmp_path: Path) -> None:
    clock = [0.0]
    path = tmp_path / "whole.mcap"
    ticks = _ticks(400)
    boundaries: list[tuple[int, int]] = []  # (file size, ticks on disk) after each flush
    rec = Recorder(
        path,
        RecordingConfig(flush_interval_s=0.1),
        background=False,
        now_s=lambda: clock[0],
        fsync=False,
    )
    for t in ticks:
        rec.record_tick(t)
        clock[0] += 0.01
        if rec.stats.ticks_flushed and (
            not boundaries or boundaries[-1][1] != rec.stats.ticks_flushed
        ):
            boundaries.append((rec.stats.bytes_written, rec.stats.ticks_flushed))
    rec.close()
    assert len(boundaries) >= 30
    data = path.read_bytes()
    cut_path = tmp_path / "cut.mcap"
    rng = random.Random(5)
    for cut in [boundaries[0][0] - 1, *rng.sample(range(boundaries[0][0], len(data)), 25)]:
        cut_path.write_bytes(data[:cut])
        back = read_recording(cut_path)
        on_disk = max((n for size, n in boundaries if size <= cut), default=0)
        assert len(back.ticks) >= on_disk, f"cut at {cut}"
        assert [to_json(t) for t in back.ticks] == [to_json(t) for t in ticks[: len(back.ticks)]]
        assert back.truncated is not None or cut == len(data)
    whole = read_recording(path)
    assert whole.truncated is None and len(whole.ticks) == len(ticks)


def test_truncation_is_reported_not_raised(tmp_path: Path) -> None:
    path = tmp_path / "short.mcap"
    with Recorder(path, background=False) as rec:
        for t in _ticks(50):
            rec.record_tick(t)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - 40])  # the footer and a bit of the summary gone
    back = read_recording(path)
    assert len(back.ticks) == 50
    assert back.truncated is not None and "unreadable after" in back.truncated
