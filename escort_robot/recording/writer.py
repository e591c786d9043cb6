"""Record a run to MCAP: every tick's inputs and outputs, frames, config and events.

Flush guarantee: the recorder ends the MCAP chunk in progress, writes it and fsyncs
at least every ``flush_interval_s`` (and whenever ``chunk_bytes`` accumulated), so a
process killed with SIGKILL leaves a file whose every chunk up to the last flush is
complete; :func:`escort_robot.recording.reader.read_recording` opens it. A chunk
boundary never falls inside one tick's group of messages.

The control loop never waits on the disk: in the default background mode the
``record_*`` calls only enqueue the (immutable) records, and a writer thread encodes,
compresses, writes and flushes them; a bounded queue drops (and counts) records
rather than block when the disk falls behind. Any OSError while writing (a full disk:
ENOSPC) stops recording with one log line ``recording stopped: <path>: <reason>``;
the robot carries on, and everything flushed before stays readable.
"""

from __future__ import annotations

import contextlib
import datetime
import functools
import json
import logging
import os
import queue
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any, BinaryIO, Protocol, Self

import cv2
import numpy as np
from mcap.writer import Writer

from escort_robot.config import Config, RecordingConfig
from escort_robot.config_load import config_as_dict
from escort_robot.recording.frames import downscale, jpeg_message
from escort_robot.recording.layout import LIBRARY_PREFIX, compression, register_channels
from escort_robot.recording.schema import (
    FORMAT_VERSION,
    Event,
    Prompt,
    TickInfo,
    dumps,
)
from escort_robot.recording.target import RecordingError, open_target
from escort_robot.types import Fault

if TYPE_CHECKING:
    from escort_robot.records import TickRecord
    from escort_robot.runtime.control_stack import ControlStack

__all__ = [
    "Recorder",
    "RecorderStats",
    "RecordingError",
    "stamp_ns",
]

log = logging.getLogger("escort_robot.recording")

_U32 = 0xFFFFFFFF
# The mcap Writer never ends a chunk by itself: the recorder does, on tick boundaries.
_NEVER = sys.maxsize


class ExtraChannels(Protocol):
    """More channels beside the JSON ones (ros2_channels.Ros2Channels): registered at
    start, fed every record; each returns (channel name, log ns, sequence, bytes)."""

    def register(self, writer: Writer) -> dict[str, int]: ...

    def encode(self, kind: str, payload: Any) -> list[tuple[str, int, int, bytes]]: ...


def stamp_ns(stamp_s: float) -> int:
    """MCAP log time: nanoseconds on the controller's clock (clamped at 0)."""
    return max(0, round(stamp_s * 1e9))


@dataclass
class RecorderStats:
    ticks: int = 0
    ticks_offered: int = 0  # record_tick calls, also those after the recording stopped
    frames: int = 0
    frames_skipped: int = 0  # decimated by recording.frame_every_n
    messages: int = 0
    flushes: int = 0
    ticks_flushed: int = 0  # ticks on disk (flushed and synced) so far
    dropped: int = 0  # records lost because the writer fell behind
    bytes_written: int = 0


# Queue items: (kind, payload); kind "close" ends the writer thread.
_Item = tuple[str, Any]


class Recorder:
    """Writes one MCAP file. Build it, ``attach(stack)``, and ``close()`` at the end.

    ``stream``: write there instead of opening ``path`` (tests inject failing
    streams; ``path`` still names the recording in log lines). ``background=False``
    writes on the caller's thread (deterministic; what the tests of flushing use).
    ``now_s``: the clock that paces flushes (I/O timing, not control logic).
    """

    def __init__(
        self,
        path: str | Path,
        settings: RecordingConfig | None = None,
        *,
        stream: BinaryIO | None = None,
        background: bool = True,
        now_s: Callable[[], float] = time.monotonic,
        chunk_bytes: int = 1 << 20,
        fsync: bool = True,
        max_pending: int = 4096,
        run_info: dict[str, str] | None = None,
        overwrite: bool = False,
        extra_channels: ExtraChannels | None = None,
    ) -> None:
        self.path = Path(path)
        self._extra = extra_channels  # e.g. ros2_channels.Ros2Channels
        self.settings = settings or RecordingConfig()
        self.stats = RecorderStats()
        self.error: str | None = None
        self._now_s = now_s
        self._chunk_bytes = chunk_bytes
        self._fsync = fsync
        self._lock = threading.Lock()
        self._stopped = False
        self._closed = False
        self._tick_index = 0
        self._frame_offers = 0
        self._unflushed_bytes = 0
        self._warned_drop = False
        self._warned_encode: set[str] = set()
        self._stack: ControlStack | None = None
        if stream is None:
            # Refuses an existing file (unless ``overwrite``), a FIFO, a device: see target.
            stream = open_target(self.path, overwrite=overwrite)
        self._file: BinaryIO = stream
        self._writer = Writer(stream, chunk_size=_NEVER, compression=compression())
        self._channel_ids: dict[str, int] = {}
        self._next_flush_s = self._now_s() + self.settings.flush_interval_s
        self._guard(lambda: self._start(run_info or {}))
        self._queue: queue.Queue[_Item] | None = None
        self._thread: threading.Thread | None = None
        if background:
            self._queue = queue.Queue(maxsize=max_pending)
            self._thread = threading.Thread(
                target=self._run, name=f"recorder:{self.path.name}", daemon=True
            )
            self._thread.start()

    # ------------------------------------------------------------- public API

    @property
    def stopped(self) -> bool:
        """True once recording stopped on a write error (see :attr:`error`)."""
        return self._stopped

    def attach(self, stack: ControlStack) -> None:
        """Record every tick of ``stack`` (and its reference-captured flag)."""
        self._stack = stack
        stack.listeners.append(self.on_tick)

    def on_tick(self, record: TickRecord) -> None:
        """A ControlStack listener: ``stack.listeners.append(recorder.on_tick)``."""
        ref = getattr(record, "reference_captured", None)
        if ref is None and self._stack is not None:
            ref = self._stack.reference_captured
        self.record_tick(record, reference_captured=ref)

    def record_tick(self, record: TickRecord, reference_captured: bool | None = None) -> None:
        self.stats.ticks_offered += 1
        self._submit(("tick", (record, reference_captured)))

    def record_frame(self, image_bgr: np.ndarray, stamp_s: float) -> bool:
        """Record every ``frame_every_n``-th frame offered; True when this one was kept.

        Downscaling happens here (it also copies the camera's buffer); JPEG encoding
        happens on the writer thread.
        """
        if self._stopped or self._closed:
            return False
        self._frame_offers += 1
        if (self._frame_offers - 1) % self.settings.frame_every_n:
            self.stats.frames_skipped += 1
            return False
        try:
            small = downscale(image_bgr, self.settings.frame_jpeg_width_px)
        except (cv2.error, AttributeError, TypeError, ValueError) as exc:
            if "frame" not in self._warned_encode:
                self._warned_encode.add("frame")
                log.error("recording %s: cannot record a frame: %s", self.path, exc)
            return False
        self._submit(("frame", (small, stamp_s)))
        return True

    def record_config(self, cfg: Config, stamp_s: float) -> None:
        """The run's configuration; ``stamp_s``: now on the controller's clock (so that
        Foxglove's timeline starts with the run, not at time 0)."""
        self._submit(("config", (config_as_dict(cfg), stamp_s)))

    def record_event(self, kind: str, text: str, stamp_s: float) -> None:
        self._submit(("event", Event(stamp_s, kind, text)))

    def record_reported_fault(self, fault: Fault) -> None:
        """A fault handed to ``ControlStack.report_fault`` (replay re-injects these)."""
        self._submit(("reported_fault", fault))

    def close(self) -> None:
        """Write what is pending, the summary and the footer; close the file."""
        if self._closed:
            return
        self._closed = True
        if self._thread is not None and self._queue is not None:
            # The writer drains the queue before it sees "close"; a writer that stopped
            # on an error is not there to take it.
            while self._thread.is_alive():
                try:
                    self._queue.put(("close", None), timeout=0.1)
                    break
                except queue.Full:
                    continue
            self._thread.join()
        with self._lock:
            if not self._stopped and self._guard(self._writer.finish) and self._guard(self._sync):
                self.stats.ticks_flushed = self._tick_index
            try:
                self._file.close()
            except OSError as exc:
                self._stop(exc)
        if self._stack is not None and self.on_tick in self._stack.listeners:
            self._stack.listeners.remove(self.on_tick)

    def outcome(self) -> str:
        """One line for a run's final summary: what was recorded, or why it stopped."""
        st = self.stats
        if not self._stopped:
            dropped = f", {st.dropped} records dropped (disk too slow)" if st.dropped else ""
            return (
                f"recording {self.path}: {st.ticks} ticks, {st.frames} frames, "
                f"{st.bytes_written} bytes{dropped}"
            )
        return (
            f"recording {self.path} STOPPED early: {self.error}; {st.ticks_flushed} of "
            f"{st.ticks_offered} ticks are on disk and readable"
        )

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -------------------------------------------------------------- internals

    def _start(self, run_info: dict[str, str]) -> None:
        from escort_robot import __version__

        self._writer.start(profile="", library=f"{LIBRARY_PREFIX}{__version__}")
        self._channel_ids.update(register_channels(self._writer))
        meta = {
            "format_version": FORMAT_VERSION,
            "created_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            **run_info,
        }
        if self._extra is not None:
            self._channel_ids.update(self._extra.register(self._writer))
        self._writer.add_metadata("escort_robot", meta)
        self._sync()

    def _submit(self, item: _Item) -> None:
        if self._stopped or self._closed:
            return
        if self._queue is None:
            with self._lock:
                self._write_item(item)
                self._maybe_flush()
            return
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self.stats.dropped += 1
            if not self._warned_drop:
                self._warned_drop = True
                log.warning("recording %s is falling behind: dropping records", self.path)

    def _run(self) -> None:
        assert self._queue is not None
        while True:
            timeout = max(0.0, self._next_flush_s - self._now_s())
            try:
                item: _Item | None = self._queue.get(timeout=timeout)
            except queue.Empty:
                item = None
            if item is not None and item[0] == "close":
                return
            with self._lock:
                if item is not None:
                    self._write_item(item)
                self._maybe_flush()
                if self._stopped:
                    return  # nothing more will be written; record_* calls are no-ops now

    def _write_item(self, item: _Item) -> None:
        if self._stopped:
            return
        kind, payload = item
        try:
            messages = self._encode(kind, payload)
            if self._extra is not None:
                messages = messages + self._extra.encode(kind, payload)
        except Exception as exc:  # a bad record must not stop the recording or the robot
            if kind not in self._warned_encode:
                self._warned_encode.add(kind)
                log.error("recording %s: cannot encode a %s record: %s", self.path, kind, exc)
            return
        for channel, log_time, sequence, data in messages:
            add = functools.partial(
                self._writer.add_message,
                self._channel_ids[channel],
                log_time,
                data,
                publish_time=log_time,
                sequence=sequence & _U32,
            )
            if not self._guard(add):
                return
            self.stats.messages += 1
            self._unflushed_bytes += len(data)

    def _encode(self, kind: str, payload: Any) -> list[tuple[str, int, int, bytes]]:
        if kind == "tick":
            record, ref = payload
            return self._encode_tick(record, ref)
        if kind == "frame":
            image, stamp_s = payload
            self.stats.frames += 1
            return [
                (
                    "frame",
                    stamp_ns(stamp_s),
                    self.stats.frames,
                    jpeg_message(image, stamp_ns(stamp_s)),
                )
            ]
        if kind == "config":
            data, stamp_s = payload
            return [("config", stamp_ns(stamp_s), 0, json.dumps(data, allow_nan=False).encode())]
        if kind in ("event", "reported_fault"):
            return [(kind, stamp_ns(payload.stamp_s), 0, dumps(payload))]
        raise ValueError(f"unknown record kind {kind!r}")

    def _encode_tick(
        self, record: TickRecord, reference_captured: bool | None
    ) -> list[tuple[str, int, int, bytes]]:
        tick = self._tick_index
        t = stamp_ns(record.stamp_s)
        out: list[tuple[str, int, int, bytes]] = []
        if record.observation is not None:
            out.append(("observation", t, tick, dumps(record.observation)))
        if record.odometry is not None:
            out.append(("odometry", t, tick, dumps(record.odometry)))
        if record.estimate is not None:
            out.append(("estimate", t, tick, dumps(record.estimate)))
        decision = record.decision
        out.append(("decision", t, tick, dumps(decision)))
        out.append(("command", t, tick, dumps(record.command)))
        if decision.transition is not None:
            out.append(("transition", t, tick, dumps(decision.transition)))
        if decision.prompt:
            out.append(("prompt", t, tick, dumps(Prompt(record.stamp_s, decision.prompt))))
        out.extend(("fault", t, tick, dumps(f)) for f in record.faults)
        target = getattr(record, "target", None)
        if getattr(record, "reference_captured", None) is not None:
            reference_captured = record.reference_captured
        info = TickInfo(
            stamp_s=record.stamp_s,
            tick=tick,
            accepted=record.accepted,
            operator=record.operator,
            reference_captured=reference_captured,
            motion=record.motion,
            at_goal=getattr(record, "at_goal", None),
            target_angular_radps=None if target is None else target.angular_radps,
            target_linear_mps=None if target is None else target.linear_mps,
            last_ack_s=getattr(record, "last_ack_s", None),
        )
        # Last: a reader that sees the tick message has seen all of the tick's parts.
        out.append(("tick", t, tick, dumps(info)))
        self._tick_index += 1
        self.stats.ticks += 1
        return out

    def _maybe_flush(self) -> None:
        if self._stopped:
            return
        now = self._now_s()
        if now >= self._next_flush_s or self._unflushed_bytes >= self._chunk_bytes:
            self._next_flush_s = now + self.settings.flush_interval_s
            if (
                self._unflushed_bytes
                and self._guard(self._writer.flush)
                and self._guard(self._sync)
            ):
                self.stats.flushes += 1
                self.stats.ticks_flushed = self._tick_index
                self._unflushed_bytes = 0

    def _sync(self) -> None:
        self._file.flush()
        with contextlib.suppress(OSError, ValueError):  # a pipe has no position
            self.stats.bytes_written = self._file.tell()
        if self._fsync:
            try:
                fd = self._file.fileno()
            except (AttributeError, OSError, ValueError):
                return  # an in-memory stream has nothing to sync
            os.fsync(fd)

    def _guard(self, action: Callable[[], object]) -> bool:
        """Run a write; any error stops the recording, and never reaches the caller."""
        if self._stopped:
            return False
        try:
            action()
        except Exception as exc:  # OSError (a full disk) above all; never the control loop
            self._stop(exc)
            return False
        return True

    def _stop(self, exc: Exception) -> None:
        if self._stopped:
            return
        self._stopped = True
        if isinstance(exc, OSError):
            self.error = exc.strerror or str(exc)
        else:
            self.error = f"{type(exc).__name__}: {exc}"
        log.error("recording stopped: %s: %s", self.path, self.error)
        # The buffered tail that could not be written is lost, by design.
        with contextlib.suppress(OSError):
            self._file.close()
