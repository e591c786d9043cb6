"""Frames from a folder of images: ``folder://DIR?fps=30&realtime=1&loop=0``.

The images (``.png .jpg .jpeg .bmp .tif .tiff .webp .ppm .pgm``) play in natural
order (``frame2.png`` before ``frame10.png``), listed once at ``connect()``. Image k is
captured at t0 + k / fps on the injected clock (t0 = the first connect), exactly like
:class:`~escort_robot.hardware.cameras.fake_camera.FakeCamera`: :meth:`FolderCamera.read`
returns the newest image due by now and waits for the next one when none is new, so
a slow reader skips images (counted as dropped) and a FakeClock test runs instantly.
With ``realtime=0`` every image is returned in turn, stamped when it is read.

There is no capture thread: only the image a reader asks for is decoded, on the
reader's thread (the runtime's camera thread), so nothing is decoded to be dropped.

=========  ======  ==================================================================
option     unit    meaning (default)
=========  ======  ==================================================================
fps        Hz      playback rate (30)
realtime   bool    play at ``fps``; 0: every image, as fast as the reader takes them (1)
loop       bool    start over after the last image; 0: EndOfStreamError (0)
=========  ======  ==================================================================

An image that cannot be decoded raises :class:`CameraError` naming the file (the next
read goes on with the image after it); a folder that disappears raises
:class:`CameraLostError`.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import cv2

from escort_robot.clock import Clock

from ..errors import CameraError, CameraLostError, EndOfStreamError, NotConnectedError, SpecError
from ..spec import Spec, parse_spec
from .camera import Camera, Frame
from .clocked_camera import ClockedCamera

IMAGE_SUFFIXES = frozenset(
    {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm"}
)


@dataclass(frozen=True)
class FolderCameraConfig:
    folder: str
    fps: float = 30.0
    realtime: bool = True
    loop: bool = False

    def __post_init__(self) -> None:
        if not self.folder:
            raise ValueError("FolderCameraConfig.folder is empty")
        if not (math.isfinite(self.fps) and 0.0 < self.fps <= 1000.0):
            raise ValueError(f"FolderCameraConfig.fps={self.fps}: expected (0, 1000]")

    @classmethod
    def from_spec(cls, spec: Spec | str) -> FolderCameraConfig:
        sp = parse_spec(spec) if isinstance(spec, str) else spec
        if not sp.path:
            raise SpecError(f"{sp.raw}: no folder; expected folder://DIR?fps=30")
        sp.check_known(["fps", "realtime", "loop"])
        return cls(
            folder=sp.path,
            fps=sp.get_float("fps", 30.0, min=0.01, max=1000.0),
            realtime=sp.get_bool("realtime", True),
            loop=sp.get_bool("loop", False),
        )


def _natural_key(path: Path) -> list[int | str]:
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", path.name)]


def list_images(folder: Path) -> list[Path]:
    """The image files in ``folder``, in natural order."""
    files = [p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES]
    return sorted(files, key=_natural_key)


class FolderCamera(ClockedCamera):
    """Images of a folder as a camera (see the module docstring)."""

    def __init__(self, config: FolderCameraConfig, clock: Clock) -> None:
        super().__init__(clock)
        self.config = config
        self._files: list[Path] = []
        self._size_px = (0, 0)

    @property
    def name(self) -> str:
        return f"folder://{self.config.folder}"

    def _open_source(self) -> None:
        folder = Path(self.config.folder)
        if not folder.is_dir():
            raise CameraError(f"{self.name}: no such folder: {folder.resolve()}")
        files = list_images(folder)
        if not files:
            suffixes = " ".join(sorted(IMAGE_SUFFIXES))
            raise CameraError(f"{self.name}: no images ({suffixes}) in {folder.resolve()}")
        self._files = files

    @property
    def info(self) -> dict[str, str]:
        return {
            "source": self.name,
            "images": str(len(self._files)),
            "size_px": f"{self._size_px[0]}x{self._size_px[1]}",
            "fps": f"{self.config.fps:g}",
            "state": self._state,
        }

    def read(self) -> Frame:
        with self._lock:
            if not self._opened:
                raise NotConnectedError(self.name, "read")
            if self._lost:
                raise CameraLostError(f"{self.name}: folder lost; reconnect to read")
            assert self._t0_s is not None
            cfg = self.config
            k = self._last_index + 1
            if cfg.realtime:
                # Newest image due now: t0 + k / fps <= now; else wait for the next one.
                due = math.floor((self._clock.now_s() - self._t0_s) * cfg.fps + 1e-9)
                k = max(k, due)
                self._clock.sleep_until(self._t0_s + k / cfg.fps)
            n = len(self._files)
            if k >= n and not cfg.loop:
                raise EndOfStreamError(f"{self.name}: end of the folder after {n} images")
            path = self._files[k % n]
            self._last_index = k  # a bad image is skipped, not retried forever
            image = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if image is None:
                if not path.parent.is_dir() or not path.exists():
                    self._lost = True
                    raise CameraLostError(f"{self.name}: {path} is gone (folder removed?)")
                raise CameraError(f"{self.name}: cannot decode {path}")
            stamp_s = self._t0_s + k / cfg.fps if cfg.realtime else self._clock.now_s()
            frame = Frame(image=image, stamp_s=stamp_s, index=k, source=self.name)
            self._size_px = (frame.width_px, frame.height_px)
            self._counter.count(frame)
            return frame


def open_folder_camera(spec: Spec, clock: Clock) -> Camera:
    """Registry factory for ``folder://``."""
    try:
        return FolderCamera(FolderCameraConfig.from_spec(spec), clock)
    except ValueError as exc:
        if isinstance(exc, SpecError):
            raise
        raise SpecError(f"{spec.raw}: {exc}") from None


def register() -> None:
    """Make ``open_camera("folder://...")`` build this camera (idempotent)."""
    from ..registry import register_camera_scheme

    register_camera_scheme("folder", open_folder_camera, replace=True)
