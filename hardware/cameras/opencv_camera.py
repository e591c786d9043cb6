"""OpenCV frame sources: V4L2 devices, video files, RTSP/HTTP streams, GStreamer pipelines.

Specs (every option, with units and defaults, is in ``hardware/README.md``)::

    v4l2:///dev/video0?width=1280&height=720&fps=30&fourcc=MJPG
    v4l2://0                                  (device index)
    file://clips/walk.mp4?realtime=1&loop=0   (relative to the working directory)
    rtsp://cam.local:554/stream               (the whole spec is the URL, for FFmpeg)
    http://cam.local/video.mjpg
    gstreamer://v4l2src device=/dev/video0 ! videoconvert ! appsink

A capture thread owns the ``cv2.VideoCapture``: it grabs every frame the source
delivers, stamps it on the injected clock the moment ``grab()`` returns (V4L2: the
driver's buffer time, when it is on the same monotonic clock), and keeps only the
newest in a one-slot hand-off, so a slow reader never gets a queue of old frames and
the driver's own buffer never fills. :meth:`OpenCvCamera.read` waits for a frame newer
than the last one it returned; the gaps in ``Frame.index`` are counted as dropped and
bit-identical images as stalled (:class:`~escort_robot.hardware.cameras.camera.FrameCounter`).

Files play at their recorded rate (``realtime=1``: frame k is published at
t0 + its presentation time, frames the decoder is too late for are skipped), or as
fast as the reader takes them (``realtime=0``: the thread waits until each frame is
read, none is dropped, each is stamped when decoded). A live source that stops
delivering raises :class:`CameraLostError`; a file that ends raises
:class:`EndOfStreamError` (``loop=1`` starts it over, indices and stamps running on).
``connect()`` after a loss reopens the device.

Intrinsics are not the camera's business: they come from the robot configuration
(``robot.camera``), and the runtime refuses frames of another size.
"""

from __future__ import annotations

import contextlib
import logging
import os
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Literal, Protocol

import cv2
import numpy as np

from escort_robot.clock import Clock

from ..errors import CameraError, CameraLostError, EndOfStreamError, NotConnectedError, SpecError
from ..spec import Spec, duration_option_names, parse_spec
from .camera import Camera, CameraStats, Frame, FrameCounter

log = logging.getLogger(__name__)

SourceKind = Literal["v4l2", "file", "stream", "gstreamer"]
STREAM_SCHEMES = ("rtsp", "rtsps", "http", "https")
_MAX_BAD_RETRIEVES = 10  # consecutive undecodable frames before the source counts as lost
_JOIN_TIMEOUT_S = 2.0
_V4L2_STAMP_WINDOW_S = 0.5  # a driver buffer time this close to now is on our clock


class VideoCaptureLike(Protocol):
    """The part of ``cv2.VideoCapture`` the driver uses (tests inject fakes)."""

    def isOpened(self) -> bool: ...  # OpenCV's name
    def grab(self) -> bool: ...
    def retrieve(self) -> tuple[bool, np.ndarray | None]: ...
    def get(self, prop: int) -> float: ...
    def set(self, prop: int, value: float) -> bool: ...
    def release(self) -> None: ...


@dataclass(frozen=True)
class OpenCvCameraConfig:
    kind: SourceKind
    source: str  # device path or index, file path, URL, or pipeline
    width_px: int | None = None  # v4l2: ask the device for this size
    height_px: int | None = None
    fps: float | None = None  # v4l2: ask the device for this rate
    fourcc: str | None = None  # v4l2: pixel format, e.g. MJPG or YUYV
    realtime: bool = True  # file: play at the recorded rate; False: as fast as read
    loop: bool = False  # file: start over at the end
    read_timeout_s: float = 1.0  # read() waits this long for a new frame
    open_timeout_s: float = 5.0  # streams: FFmpeg gives up opening after this
    name: str = ""

    def __post_init__(self) -> None:
        if not self.source:
            raise ValueError(f"OpenCvCameraConfig({self.kind}): empty source")
        if self.fourcc is not None and len(self.fourcc) != 4:
            raise ValueError(f"fourcc={self.fourcc!r}: expected four characters, e.g. MJPG")
        if not (0.0 < self.read_timeout_s <= 60.0 and 0.0 < self.open_timeout_s <= 60.0):
            raise ValueError("read_timeout_s and open_timeout_s must be in (0, 60] s")

    @property
    def label(self) -> str:
        return self.name or f"{self.kind}:{self.source}"

    @classmethod
    def from_spec(cls, spec: Spec | str) -> OpenCvCameraConfig:
        sp = parse_spec(spec) if isinstance(spec, str) else spec
        if sp.scheme in STREAM_SCHEMES:
            # The URL's own query belongs to the server: nothing here is ours.
            return cls(kind="stream", source=sp.raw, read_timeout_s=2.0, name=sp.raw)
        timeout = duration_option_names("timeout")
        if not sp.path:
            raise SpecError(f"{sp.raw}: no source after {sp.scheme}://")
        try:
            if sp.scheme == "v4l2":
                sp.check_known(["width", "height", "fps", "fourcc", *timeout])
                return cls(
                    kind="v4l2",
                    source=sp.path,
                    width_px=sp.get_int("width", None, min=8, max=8192),
                    height_px=sp.get_int("height", None, min=8, max=8192),
                    fps=sp.get_float("fps", None, min=0.1, max=1000.0),
                    fourcc=sp.get_str("fourcc", None),
                    read_timeout_s=sp.get_duration_s("timeout", 1.0, min_s=0.01, max_s=60.0),
                    name=sp.raw,
                )
            if sp.scheme == "file":
                sp.check_known(["realtime", "loop", *timeout])
                return cls(
                    kind="file",
                    source=sp.path,
                    realtime=sp.get_bool("realtime", True),
                    loop=sp.get_bool("loop", False),
                    read_timeout_s=sp.get_duration_s("timeout", 1.0, min_s=0.01, max_s=60.0),
                    name=sp.raw,
                )
            if sp.scheme == "gstreamer":
                sp.check_known(timeout)
                return cls(
                    kind="gstreamer",
                    source=sp.path,
                    read_timeout_s=sp.get_duration_s("timeout", 2.0, min_s=0.01, max_s=60.0),
                    name=sp.raw,
                )
        except ValueError as exc:
            if isinstance(exc, SpecError):
                raise
            raise SpecError(f"{sp.raw}: {exc}") from None
        raise SpecError(f"{sp.raw}: not an OpenCV camera scheme ({sp.scheme}://)")


@contextlib.contextmanager
def _quiet_opencv() -> Iterator[None]:
    """OpenCV logs its own warning for every source it cannot open; ours says more."""
    previous = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
    try:
        yield
    finally:
        cv2.utils.logging.setLogLevel(previous)


def open_capture(cfg: OpenCvCameraConfig) -> VideoCaptureLike:
    """A ``cv2.VideoCapture`` for the source, with the requested format set (not checked)."""
    with _quiet_opencv():
        return _open_capture(cfg)


def _open_capture(cfg: OpenCvCameraConfig) -> VideoCaptureLike:
    if cfg.kind == "v4l2":
        device: int | str = int(cfg.source) if cfg.source.isdigit() else cfg.source
        cap = cv2.VideoCapture(device, cv2.CAP_V4L2)
        if cap.isOpened():
            # FOURCC first: it decides which sizes and rates the device offers.
            if cfg.fourcc:
                cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter.fourcc(*cfg.fourcc))
            if cfg.width_px:
                cap.set(cv2.CAP_PROP_FRAME_WIDTH, cfg.width_px)
            if cfg.height_px:
                cap.set(cv2.CAP_PROP_FRAME_HEIGHT, cfg.height_px)
            if cfg.fps:
                cap.set(cv2.CAP_PROP_FPS, cfg.fps)
            cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)  # the capture thread drains it anyway
        return cap
    if cfg.kind == "file":
        return cv2.VideoCapture(cfg.source, cv2.CAP_FFMPEG)
    if cfg.kind == "gstreamer":
        return cv2.VideoCapture(cfg.source, cv2.CAP_GSTREAMER)
    params = [
        cv2.CAP_PROP_OPEN_TIMEOUT_MSEC,
        round(cfg.open_timeout_s * 1e3),
        cv2.CAP_PROP_READ_TIMEOUT_MSEC,
        round(cfg.read_timeout_s * 1e3),
    ]
    return cv2.VideoCapture(cfg.source, cv2.CAP_FFMPEG, params)


def _as_bgr(image: np.ndarray) -> np.ndarray:
    """uint8 [H, W, 3] BGR from grey, BGRA or 16-bit frames some devices deliver."""
    if image.dtype == np.uint16:
        image = (image >> 8).astype(np.uint8)
    elif image.dtype != np.uint8:
        image = cv2.convertScaleAbs(image)
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    if image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    return image


class OpenCvCamera(Camera):
    """A cv2.VideoCapture behind the Camera interface (see the module docstring)."""

    def __init__(
        self,
        config: OpenCvCameraConfig,
        clock: Clock,
        capture_factory: Callable[[OpenCvCameraConfig], VideoCaptureLike] = open_capture,
    ) -> None:
        self.config = config
        self._clock = clock
        self._factory = capture_factory
        self._cond = threading.Condition()
        self._counter = FrameCounter()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._opened = False
        self._latest: Frame | None = None
        self._published = 0  # frames put in the slot
        self._taken = 0  # value of _published at the last read()
        self._error: CameraError | None = None
        self._source_fps = 0.0
        self._size_px = (config.width_px or 0, config.height_px or 0)

    # ---------------------------------------------------------------- lifecycle

    def connect(self) -> None:
        if self.is_connected:
            return
        self.disconnect()
        cfg = self.config
        if cfg.kind == "gstreamer" and not cv2.videoio_registry.hasBackend(cv2.CAP_GSTREAMER):
            raise CameraError(
                f"{cfg.label}: this OpenCV was built without GStreamer "
                "(see cv2.getBuildInformation()); use v4l2:// or file:// instead"
            )
        if cfg.kind == "file" and not os.path.isfile(cfg.source):
            raise CameraError(f"{cfg.label}: no such video file: {os.path.abspath(cfg.source)}")
        cap = self._factory(cfg)
        if not cap.isOpened():
            cap.release()
            raise CameraError(f"{cfg.label}: cannot open the {cfg.kind} source {cfg.source!r}")
        self._source_fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        self._size_px = (w, h)
        self._check_format(w, h)
        with self._cond:
            if self._error is not None:  # back after a loss (not after a plain disconnect)
                self._counter.reconnected()
            self._opened = True
            self._error = None
            self._latest = None
            self._published = self._taken = 0
        self._stop.clear()
        self._thread = threading.Thread(
            target=self._capture, args=(cap,), name=f"capture:{cfg.label}", daemon=True
        )
        self._thread.start()

    def disconnect(self) -> None:
        self._stop.set()
        with self._cond:
            self._opened = False
            self._cond.notify_all()
        thread, self._thread = self._thread, None
        if thread is not None and thread is not threading.current_thread():
            thread.join(_JOIN_TIMEOUT_S)
            if thread.is_alive():
                # A stream stuck inside FFmpeg: the daemon thread releases it when it returns.
                log.warning("%s: capture thread still blocked after disconnect", self.config.label)

    @property
    def is_connected(self) -> bool:
        with self._cond:
            return self._opened and self._error is None

    @property
    def stats(self) -> CameraStats:
        return self._counter.stats

    @property
    def info(self) -> dict[str, str]:
        with self._cond:
            state = "closed" if not self._opened else "lost" if self._error else "ok"
            latest = self._latest
        w, h = (latest.width_px, latest.height_px) if latest is not None else self._size_px
        return {
            "source": self.config.label,
            "kind": self.config.kind,
            "size_px": f"{w}x{h}",
            "fps": f"{self._source_fps:g}",
            "state": state,
        }

    def read(self) -> Frame:
        cfg = self.config
        # The timeout is I/O pacing, not control logic: real seconds, like the driver's.
        deadline = time.monotonic() + cfg.read_timeout_s
        with self._cond:
            while True:
                if not self._opened:
                    raise NotConnectedError(cfg.label, "read")
                if self._published != self._taken and self._latest is not None:
                    break  # a frame published before a loss is still handed out
                if self._error is not None:
                    raise type(self._error)(str(self._error))
                remaining = deadline - time.monotonic()
                if remaining <= 0.0:
                    raise CameraError(f"{cfg.label}: no new frame for {cfg.read_timeout_s:g} s")
                self._cond.wait(remaining)
            frame = self._latest
            self._taken = self._published
            self._counter.count(frame)
            self._cond.notify_all()  # a lock-step file source waits for this
            return frame

    # ------------------------------------------------------------ capture thread

    def _check_format(self, width_px: int, height_px: int) -> None:
        cfg = self.config
        asked = (cfg.width_px or width_px, cfg.height_px or height_px)
        if cfg.kind == "v4l2" and asked != (width_px, height_px):
            log.warning(
                "%s: asked for %dx%d, the device delivers %dx%d",
                cfg.label,
                *asked,
                width_px,
                height_px,
            )

    def _capture(self, cap: VideoCaptureLike) -> None:
        try:
            if self.config.kind == "file":
                self._play_file(cap)
            else:
                self._grab_live(cap)
        except Exception as exc:  # a driver exception must end in a typed loss, not a dead thread
            self._fail(CameraLostError(f"{self.config.label}: capture failed: {exc}"))
        finally:
            cap.release()

    def _grab_live(self, cap: VideoCaptureLike) -> None:
        index, bad = -1, 0
        while not self._stop.is_set():
            if not cap.grab():
                self._fail(CameraLostError(f"{self.config.label}: the source stopped delivering"))
                return
            now = self._clock.now_s()
            index += 1
            ok, image = cap.retrieve()
            if not ok or image is None:
                bad += 1
                if bad >= _MAX_BAD_RETRIEVES:
                    self._fail(CameraLostError(f"{self.config.label}: {bad} undecodable frames"))
                    return
                continue
            bad = 0
            self._publish(
                Frame(_as_bgr(image), self._live_stamp(cap, now), index, self.config.label)
            )

    def _live_stamp(self, cap: VideoCaptureLike, now_s: float) -> float:
        if self.config.kind == "v4l2":
            # OpenCV's V4L2 backend reports the kernel buffer time (CLOCK_MONOTONIC, ms):
            # the moment the frame was captured, earlier than grab() returned.
            buffer_s = float(cap.get(cv2.CAP_PROP_POS_MSEC)) * 1e-3
            if 0.0 <= now_s - buffer_s <= _V4L2_STAMP_WINDOW_S:
                return buffer_s
        return now_s

    def _play_file(self, cap: VideoCaptureLike) -> None:
        cfg = self.config
        period_s = 1.0 / self._source_fps if self._source_fps > 0.0 else 1.0 / 30.0
        t0: float | None = None
        offset_frames, offset_s = 0, 0.0  # added on every loop, so index and time run on
        frames_in_file, last_pos_s = 0, 0.0
        while not self._stop.is_set():
            if not cap.grab():
                if cfg.loop and frames_in_file > 0:
                    offset_frames += frames_in_file
                    offset_s += last_pos_s + period_s
                    frames_in_file = 0
                    cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
                    continue
                total = offset_frames + frames_in_file
                self._fail(EndOfStreamError(f"{cfg.label}: end of file after {total} frames"))
                return
            frames_in_file += 1
            last_pos_s = float(cap.get(cv2.CAP_PROP_POS_MSEC)) * 1e-3
            index = offset_frames + frames_in_file - 1
            now = self._clock.now_s()
            if cfg.realtime:
                t0 = now - (offset_s + last_pos_s) if t0 is None else t0
                stamp = t0 + offset_s + last_pos_s
                if now > stamp + period_s:
                    continue  # the decoder fell behind the recorded rate: drop, as a camera would
                self._sleep_until(stamp)
            else:
                stamp = now
            ok, image = cap.retrieve()
            if not ok or image is None:
                continue
            self._publish(Frame(_as_bgr(image), stamp, index, cfg.label))
            if not cfg.realtime:
                self._wait_taken()

    def _sleep_until(self, t_s: float) -> None:
        # In slices, so that disconnect() is never kept waiting by a slow file.
        while not self._stop.is_set() and self._clock.now_s() < t_s:
            self._clock.sleep_until(min(t_s, self._clock.now_s() + 0.05))

    def _wait_taken(self) -> None:
        with self._cond:
            while self._published != self._taken and not self._stop.is_set():
                self._cond.wait(0.05)

    def _publish(self, frame: Frame) -> None:
        with self._cond:
            self._latest = frame
            self._published += 1
            self._cond.notify_all()

    def _fail(self, error: CameraError) -> None:
        with self._cond:
            if self._error is None and not self._stop.is_set():
                self._error = error
            self._cond.notify_all()


# ------------------------------------------------------------------ registration


def open_opencv_camera(spec: Spec, clock: Clock) -> Camera:
    """Registry factory for v4l2://, file://, rtsp(s)://, http(s):// and gstreamer://."""
    return OpenCvCamera(OpenCvCameraConfig.from_spec(spec), clock)


SCHEMES = ("v4l2", "file", *STREAM_SCHEMES, "gstreamer")


def register() -> None:
    """Make ``open_camera`` build this driver for its schemes (idempotent)."""
    from ..registry import register_camera_scheme

    for scheme in SCHEMES:
        register_camera_scheme(scheme, open_opencv_camera, replace=True)
