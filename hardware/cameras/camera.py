"""The camera interface every frame source (fake, V4L2, file, RTSP, folder) implements.

Same lifecycle as the motor driver: constructors touch no device, ``connect()`` opens,
``disconnect()`` closes and never raises, ``with camera:`` does both.

:meth:`Camera.read` returns the *newest* frame and never hands out a queue of old ones:
a reader slower than the source skips frames, and :class:`CameraStats` counts them
(``dropped``), so "frames are never queued behind a slow consumer" holds at the source.
A frame identical to the previous one (a frozen driver or stream) counts as ``stalled``.
"""

from __future__ import annotations

from abc import abstractmethod
from dataclasses import dataclass, replace

import numpy as np

from ..device import Device


@dataclass(frozen=True, eq=False)
class Frame:
    """One image and when it was captured.

    ``image`` is uint8, shape [height_px, width_px, 3], BGR (OpenCV's order).
    ``stamp_s`` is the capture time on the injected clock (earlier than the read by the
    source's latency); ``index`` counts source frames, so a gap means dropped frames.
    """

    image: np.ndarray
    stamp_s: float
    index: int
    source: str

    @property
    def height_px(self) -> int:
        return int(self.image.shape[0])

    @property
    def width_px(self) -> int:
        return int(self.image.shape[1])


@dataclass(frozen=True, slots=True)
class CameraStats:
    frames: int = 0  # frames returned by read()
    dropped: int = 0  # source frames skipped because the reader was late
    stalled: int = 0  # frames returned that repeat the previous image exactly
    reconnects: int = 0  # successful connect() after a loss


class FrameCounter:
    """Book-keeping shared by camera implementations: keeps :class:`CameraStats`."""

    def __init__(self) -> None:
        self.stats = CameraStats()
        self._last_index: int | None = None
        self._last_image: np.ndarray | None = None

    def count(self, frame: Frame) -> None:
        """Account for one frame about to be returned by read()."""
        skipped = 0
        if self._last_index is not None:
            skipped = max(0, frame.index - self._last_index - 1)
        prev = self._last_image
        stalled = (
            prev is not None
            and prev.shape == frame.image.shape
            and (prev is frame.image or np.array_equal(prev, frame.image))
        )
        s = self.stats
        self.stats = replace(
            s, frames=s.frames + 1, dropped=s.dropped + skipped, stalled=s.stalled + int(stalled)
        )
        self._last_index = frame.index
        self._last_image = frame.image

    def reconnected(self) -> None:
        self.stats = replace(self.stats, reconnects=self.stats.reconnects + 1)
        # Frames missed while the source was gone are not "dropped by a slow reader",
        # and a restarted source may legitimately repeat its last image.
        self._last_index = None
        self._last_image = None


class Camera(Device):
    """A source of timestamped frames."""

    @abstractmethod
    def connect(self) -> None:
        """Open the source. Idempotent. Raises CameraError if it cannot be opened."""

    @abstractmethod
    def disconnect(self) -> None:
        """Close the source. Never raises for an already-closed camera."""

    @abstractmethod
    def read(self) -> Frame:
        """The newest frame, waiting (on the injected clock) for one if none is new.

        Raises NotConnectedError before connect(), CameraLostError when the source is
        gone (EndOfStreamError when a recording ran out), CameraError for one bad read.
        """

    @property
    @abstractmethod
    def stats(self) -> CameraStats: ...

    @property
    @abstractmethod
    def info(self) -> dict[str, str]:
        """Source, resolution, rate and state, for ``escort-robot camera check``."""
