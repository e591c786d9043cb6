"""A camera fake with fault injection, driven by the injected clock.

Frames come from a callable ``source(index, stamp_s) -> image`` (the simulator's
renderer), from a list of images, or from a built-in test pattern. Frame ``k`` is
captured at ``t0 + k / fps`` (t0 = the first connect()) and can be read ``latency_s``
later; :meth:`FakeCamera.read` returns the newest readable frame and, when none is
new, waits for the next one with ``clock.sleep_until`` (a FakeClock jumps).

Spec: ``mock://NAME?opt=value&...`` (durations take ``_s`` or ``_ms``):

=============  =======  =========================================================
option         unit     meaning (default)
=============  =======  =========================================================
width          px       test-pattern width (320)
height         px       test-pattern height (240)
fps            Hz       frame rate (30)
latency        s / ms   capture-to-readable delay; ``stamp_s`` lags the read (0)
vanish_at      frame    reading frame N or later raises CameraLostError once;
                        connect() brings the camera back (never)
freeze_at      frame    from frame N the image repeats frame N-1 exactly (never)
freeze_frames  frames   how many frames stay frozen; absent: for good
loop           bool     list sources start over at the end; 0: EndOfStreamError (1)
=============  =======  =========================================================
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from escort_robot.clock import Clock

from ..errors import CameraError, CameraLostError, EndOfStreamError, NotConnectedError, SpecError
from ..spec import Spec, duration_option_names, parse_spec
from .camera import Frame
from .clocked_camera import ClockedCamera

FrameSource = Callable[[int, float], np.ndarray]  # (index, stamp_s) -> uint8 [H, W, 3]


@dataclass(frozen=True)
class FakeCameraConfig:
    name: str = "fake-camera"
    width_px: int = 320  # test pattern only; list/callable sources set their own size
    height_px: int = 240
    fps: float = 30.0
    latency_s: float = 0.0
    vanish_at_frame: int | None = None
    freeze_at_frame: int | None = None  # >= 1: frame N repeats frame N-1
    freeze_frames: int | None = None  # None: frozen for good
    loop: bool = True

    def __post_init__(self) -> None:
        problems = []
        if not (8 <= self.width_px <= 8192 and 8 <= self.height_px <= 8192):
            problems.append(f"width_px x height_px = {self.width_px}x{self.height_px}: 8..8192")
        if not (math.isfinite(self.fps) and 0.0 < self.fps <= 1000.0):
            problems.append(f"fps={self.fps}: expected (0, 1000]")
        if not (math.isfinite(self.latency_s) and 0.0 <= self.latency_s <= 10.0):
            problems.append(f"latency_s={self.latency_s}: expected [0, 10]")
        if self.vanish_at_frame is not None and self.vanish_at_frame < 0:
            problems.append(f"vanish_at_frame={self.vanish_at_frame}: expected >= 0")
        if self.freeze_at_frame is not None and self.freeze_at_frame < 1:
            problems.append(f"freeze_at_frame={self.freeze_at_frame}: expected >= 1")
        if self.freeze_frames is not None and self.freeze_frames < 1:
            problems.append(f"freeze_frames={self.freeze_frames}: expected >= 1")
        if problems:
            raise ValueError("FakeCameraConfig: " + "; ".join(problems))

    @classmethod
    def from_spec(cls, spec: Spec | str) -> FakeCameraConfig:
        sp = parse_spec(spec) if isinstance(spec, str) else spec
        sp.check_known(
            [
                "width",
                "height",
                "fps",
                *duration_option_names("latency"),
                "vanish_at",
                "freeze_at",
                "freeze_frames",
                "loop",
            ]
        )
        d = cls()
        try:
            return cls(
                name=sp.path or d.name,
                width_px=sp.get_int("width", d.width_px, min=8, max=8192),
                height_px=sp.get_int("height", d.height_px, min=8, max=8192),
                fps=sp.get_float("fps", d.fps, min=0.01, max=1000.0),
                latency_s=sp.get_duration_s("latency", d.latency_s, min_s=0.0, max_s=10.0),
                vanish_at_frame=sp.get_int("vanish_at", None, min=0),
                freeze_at_frame=sp.get_int("freeze_at", None, min=1),
                freeze_frames=sp.get_int("freeze_frames", None, min=1),
                loop=sp.get_bool("loop", d.loop),
            )
        except ValueError as exc:
            if isinstance(exc, SpecError):
                raise
            raise SpecError(f"{sp.raw}: {exc}") from None


def pattern_source(width_px: int, height_px: int) -> FrameSource:
    """Grey ramp with a bar that moves 4 px a frame: consecutive frames always differ."""
    ramp = np.linspace(0, 200, width_px, dtype=np.uint8)[None, :, None]
    base = np.broadcast_to(ramp, (height_px, width_px, 3)).copy()

    def render(index: int, stamp_s: float) -> np.ndarray:
        img = base.copy()
        x = (4 * index) % width_px
        img[:, x : x + 4] = 255
        img[0, :8, 0] = np.frombuffer(int(index).to_bytes(8, "little"), dtype=np.uint8)
        img.flags.writeable = False
        return img

    return render


def _checked(image: np.ndarray, where: str, *, freeze: bool = False) -> np.ndarray:
    if not (isinstance(image, np.ndarray) and image.dtype == np.uint8 and image.ndim == 3):
        got = getattr(image, "shape", type(image).__name__), getattr(image, "dtype", "")
        raise CameraError(f"{where}: expected a uint8 [H, W, 3] image, got {got}")
    if image.shape[2] != 3:
        raise CameraError(f"{where}: expected 3 channels (BGR), got shape {image.shape}")
    if freeze:
        image.flags.writeable = False  # a list frame is handed out again on every loop
    return image


class FakeCamera(ClockedCamera):
    """Frames from a callable, a list or a test pattern, with vanish/freeze/latency faults."""

    def __init__(
        self,
        clock: Clock,
        source: FrameSource | Sequence[np.ndarray] | None = None,
        config: FakeCameraConfig | None = None,
    ) -> None:
        super().__init__(clock)
        self.config = config or FakeCameraConfig()
        self._list: list[np.ndarray] | None = None
        if source is None:
            self._render: FrameSource = pattern_source(self.config.width_px, self.config.height_px)
        elif callable(source):
            self._render = source
        else:
            if len(source) == 0:
                raise ValueError("FakeCamera: the frame list is empty")
            self._list = [
                _checked(np.array(img, copy=True), "FakeCamera list", freeze=True) for img in source
            ]
            self._render = self._from_list
        self._vanish_pending = self.config.vanish_at_frame is not None
        self._last_image: np.ndarray | None = None
        self._frozen_image: np.ndarray | None = None

    @property
    def info(self) -> dict[str, str]:
        h, w = self.config.height_px, self.config.width_px
        if self._last_image is not None:
            h, w = self._last_image.shape[:2]
        return {
            "source": self.config.name,
            "size_px": f"{w}x{h}",
            "fps": f"{self.config.fps:g}",
            "state": self._state,
        }

    def read(self) -> Frame:
        with self._lock:
            if not self._opened:
                raise NotConnectedError(self.config.name, "read")
            if self._lost:
                raise CameraLostError(f"{self.config.name}: camera lost; reconnect to read")
            assert self._t0_s is not None
            cfg = self.config
            # Newest frame readable now: k / fps + latency <= now - t0.
            elapsed_s = self._clock.now_s() - self._t0_s - cfg.latency_s
            k = math.floor(elapsed_s * cfg.fps + 1e-9)
            if k <= self._last_index:
                k = self._last_index + 1
                self._clock.sleep_until(self._t0_s + k / cfg.fps + cfg.latency_s)
            if self._vanish_pending and k >= (cfg.vanish_at_frame or 0):
                self._vanish_pending = False
                self._lost = True
                raise CameraLostError(f"{cfg.name}: camera vanished at frame {k}")
            stamp_s = self._t0_s + k / cfg.fps
            image = self._image(k, stamp_s)
            frame = Frame(image=image, stamp_s=stamp_s, index=k, source=cfg.name)
            self._counter.count(frame)
            self._last_index, self._last_image = k, image
            return frame

    def _frozen(self, k: int) -> bool:
        start, n = self.config.freeze_at_frame, self.config.freeze_frames
        return start is not None and k >= start and (n is None or k < start + n)

    def _image(self, k: int, stamp_s: float) -> np.ndarray:
        if not self._frozen(k):
            self._frozen_image = None
            return _checked(self._render(k, stamp_s), f"{self.config.name} frame {k}")
        if self._frozen_image is None:
            start = self.config.freeze_at_frame or 1
            if self._last_index == start - 1 and self._last_image is not None:
                self._frozen_image = self._last_image
            else:  # the reader skipped the last good frame: render it now
                last_good_s = stamp_s - (k - start + 1) / self.config.fps
                self._frozen_image = _checked(self._render(start - 1, last_good_s), "freeze")
        return self._frozen_image

    def _from_list(self, index: int, stamp_s: float) -> np.ndarray:
        assert self._list is not None
        n = len(self._list)
        if index >= n and not self.config.loop:
            self._lost = True
            raise EndOfStreamError(f"{self.config.name}: end of stream after {n} frames")
        return self._list[index % n]
