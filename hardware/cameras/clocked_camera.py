"""The link book-keeping shared by cameras that play frames on the injected clock.

:class:`FakeCamera` and :class:`FolderCamera` both start their timeline (``t0``) at the
first connect(), count a connect() after a loss as a reconnect, and report the same
states; they differ only in where images come from and how frames are paced.
"""

from __future__ import annotations

import threading

from escort_robot.clock import Clock

from .camera import Camera, CameraStats, FrameCounter


class ClockedCamera(Camera):
    """A camera whose frame ``k`` is due at ``t0 + k / fps``, t0 = the first connect()."""

    def __init__(self, clock: Clock) -> None:
        self._clock = clock
        self._lock = threading.Lock()
        self._counter = FrameCounter()
        self._t0_s: float | None = None
        self._opened = False
        self._lost = False  # the source went away; connect() brings it back
        self._last_index = -1

    def _open_source(self) -> None:
        """Check the source is there (raise CameraError if not); called under the lock."""

    def connect(self) -> None:
        with self._lock:
            if self._opened and not self._lost:
                return
            self._open_source()
            if self._t0_s is None:
                self._t0_s = self._clock.now_s()
            elif self._lost:
                self._counter.reconnected()
            self._opened, self._lost = True, False

    def disconnect(self) -> None:
        with self._lock:
            self._opened = False

    @property
    def is_connected(self) -> bool:
        return self._opened and not self._lost

    @property
    def stats(self) -> CameraStats:
        return self._counter.stats

    @property
    def _state(self) -> str:
        """For ``info``: closed, lost or ok."""
        return "closed" if not self._opened else "lost" if self._lost else "ok"
