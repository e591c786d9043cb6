"""OpenCvCamera on videos the tests write (cv2.VideoWriter), over HTTP, and on fake captures."""

from __future__ import annotations

import functools
import http.server
import itertools
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest

from escort_robot.clock import MonotonicClock
from escort_robot.hardware import (
    CameraError,
    CameraLostError,
    EndOfStreamError,
    NotConnectedError,
    SpecError,
    open_camera,
)
from escort_robot.hardware import registry as registry_module
from escort_robot.hardware.cameras.opencv_camera import (
    OpenCvCamera,
    OpenCvCameraConfig,
    register,
)

W, H = 160, 120


def image_for(i: int) -> np.ndarray:
    """Frame i: two flat patches encode i (JPEG-proof), a bar moves 4 px a frame."""
    img = np.full((H, W, 3), 60, np.uint8)
    img[:24, :24] = (i % 16) * 16
    img[:24, 24:48] = (i // 16) * 16
    x = 48 + (4 * i) % (W - 52)
    img[40:, x : x + 4] = 255
    return img


def index_of(img: np.ndarray) -> int:
    lo = round(float(img[4:20, 4:20].mean()) / 16)
    hi = round(float(img[4:20, 28:44].mean()) / 16)
    return hi * 16 + lo


def write_video(path: Path, n: int, fps: float = 30.0, frozen: range = range(0)) -> Path:
    """n frames at fps; frames in ``frozen`` repeat the frame before the range exactly."""
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), fps, (W, H))
    assert writer.isOpened()
    for i in range(n):
        writer.write(image_for(frozen.start - 1 if i in frozen else i))
    writer.release()
    return path


@pytest.fixture(autouse=True)
def own_registry(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(registry_module, "_CAMERAS", dict(registry_module._CAMERAS))
    register()


@pytest.fixture
def clip(tmp_path: Path) -> Path:
    return write_video(tmp_path / "clip.avi", 12)


def read_all(cam: OpenCvCamera, limit: int = 1000) -> list[tuple[int, float, int]]:
    """(index, stamp_s, decoded index) of every frame until the stream ends."""
    out = []
    with pytest.raises(EndOfStreamError):
        for _ in range(limit):
            f = cam.read()
            out.append((f.index, f.stamp_s, index_of(f.image)))
    return out


def test_a_file_plays_at_its_recorded_rate(clip: Path) -> None:
    clock = MonotonicClock()
    cam = open_camera(f"file://{clip}?realtime=1", clock)
    assert isinstance(cam, OpenCvCamera)
    with cam:
        t0 = clock.now_s()
        frames = []
        with pytest.raises(EndOfStreamError, match="end of file after 12 frames"):
            while True:
                f = cam.read()
                assert f.stamp_s <= clock.now_s()  # published no earlier than its time
                frames.append(f)
        assert cam.info["size_px"] == f"{W}x{H}" and cam.info["fps"] == "30"
    indices = [f.index for f in frames]
    assert indices == sorted(set(indices)) and indices[-1] == 11
    assert all(index_of(f.image) == f.index for f in frames)
    assert all(f.image.shape == (H, W, 3) and f.image.dtype == np.uint8 for f in frames)
    # Stamps follow the recorded timeline, and playing it took that long.
    spans = [(b.stamp_s - a.stamp_s) / (b.index - a.index) for a, b in itertools.pairwise(frames)]
    assert spans == pytest.approx([1 / 30] * len(spans), abs=1e-6)
    assert clock.now_s() - t0 >= 11 / 30 - 0.01


def test_as_fast_as_possible_delivers_every_frame_in_order(tmp_path: Path) -> None:
    clip = write_video(tmp_path / "clip.avi", 40)
    with open_camera(f"file://{clip}?realtime=0", MonotonicClock()) as cam:
        time.sleep(0.05)  # a late reader still misses nothing
        frames = read_all(cam)
        assert cam.stats.frames == 40 and cam.stats.dropped == 0
    assert [f[0] for f in frames] == list(range(40))
    assert [f[2] for f in frames] == list(range(40))
    stamps = [f[1] for f in frames]
    assert stamps == sorted(stamps)


def test_a_slow_reader_gets_the_newest_frame_and_drops_are_counted(tmp_path: Path) -> None:
    clip = write_video(tmp_path / "clip.avi", 30)
    with open_camera(f"file://{clip}", MonotonicClock()) as cam:
        first = cam.read()
        time.sleep(0.3)  # about 9 frame periods
        late = cam.read()
        assert late.index >= first.index + 6
        assert index_of(late.image) == late.index
        assert cam.stats.dropped == late.index - first.index - 1


def test_loop_starts_over_with_indices_and_stamps_running_on(tmp_path: Path) -> None:
    clip = write_video(tmp_path / "clip.avi", 5)
    with open_camera(f"file://{clip}?realtime=0&loop=1", MonotonicClock()) as cam:
        frames = [cam.read() for _ in range(12)]
    assert [f.index for f in frames] == list(range(12))
    assert [index_of(f.image) for f in frames] == [i % 5 for i in range(12)]


def test_repeated_frames_are_counted_as_stalled(tmp_path: Path) -> None:
    clip = write_video(tmp_path / "clip.avi", 10, frozen=range(3, 7))
    with open_camera(f"file://{clip}?realtime=0", MonotonicClock()) as cam:
        frames = read_all(cam)
        assert cam.stats.stalled == 4  # frames 3..6 repeat frame 2 exactly
    assert [f[2] for f in frames] == [0, 1, 2, 2, 2, 2, 2, 7, 8, 9]


@pytest.fixture
def http_server(tmp_path: Path) -> Iterator[str]:
    class Quiet(http.server.SimpleHTTPRequestHandler):
        def log_message(self, format: str, *args: object) -> None:
            pass

    handler = functools.partial(Quiet, directory=str(tmp_path))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, args=(0.05,), daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}"
    finally:
        server.shutdown()
        thread.join(5.0)


def test_an_http_stream_is_read_and_its_end_is_a_loss(tmp_path: Path, http_server: str) -> None:
    write_video(tmp_path / "clip.avi", 8)
    url = f"{http_server}/clip.avi"
    cam = open_camera(url, MonotonicClock())
    assert isinstance(cam, OpenCvCamera) and cam.config.kind == "stream"
    with cam:
        decoded = []
        with pytest.raises(CameraLostError, match="stopped delivering"):
            for _ in range(100):
                decoded.append(index_of(cam.read().image))
        assert not cam.is_connected
    assert decoded == sorted(decoded) and decoded[-1] == 7


def test_spec_options_and_errors(tmp_path: Path) -> None:
    cfg = OpenCvCameraConfig.from_spec("v4l2:///dev/video2?width=640&height=480&fps=15&fourcc=MJPG")
    assert (cfg.kind, cfg.source, cfg.width_px, cfg.height_px, cfg.fps, cfg.fourcc) == (
        "v4l2",
        "/dev/video2",
        640,
        480,
        15.0,
        "MJPG",
    )
    assert OpenCvCameraConfig.from_spec("v4l2://0").source == "0"
    f = OpenCvCameraConfig.from_spec("file://clips/a%20b.mp4?realtime=0&loop=1&timeout_ms=500")
    assert (f.source, f.realtime, f.loop, f.read_timeout_s) == ("clips/a b.mp4", False, True, 0.5)
    # A stream's query belongs to its server: the URL goes to FFmpeg unchanged.
    url = "rtsp://cam.local:554/live?channel=1&token=abc"
    assert OpenCvCameraConfig.from_spec(url).source == url
    with pytest.raises(SpecError, match="did you mean 'width'"):
        OpenCvCameraConfig.from_spec("v4l2:///dev/video0?widht=640")
    with pytest.raises(SpecError, match="four characters"):
        OpenCvCameraConfig.from_spec("v4l2:///dev/video0?fourcc=MJPEG")
    with pytest.raises(SpecError, match="realtime='maybe'"):
        OpenCvCameraConfig.from_spec("file://a.mp4?realtime=maybe")
    with pytest.raises(SpecError, match="no source"):
        OpenCvCameraConfig.from_spec("file://")
    missing = tmp_path / "nope.mp4"
    cam = open_camera(f"file://{missing}", MonotonicClock())
    with pytest.raises(CameraError, match=r"no such video file.*nope\.mp4"):
        cam.connect()
    with pytest.raises(NotConnectedError):
        cam.read()


def test_a_device_that_is_not_there_cannot_be_opened() -> None:
    cam = open_camera("v4l2:///dev/video97", MonotonicClock())
    with pytest.raises(CameraError, match="cannot open the v4l2 source '/dev/video97'"):
        cam.connect()


def test_gstreamer_without_the_backend_is_a_clear_error() -> None:
    if cv2.videoio_registry.hasBackend(cv2.CAP_GSTREAMER):
        pytest.skip("this OpenCV has GStreamer")
    cam = open_camera("gstreamer://videotestsrc ! videoconvert ! appsink", MonotonicClock())
    with pytest.raises(CameraError, match="built without GStreamer"):
        cam.connect()


# ----------------------------------------------------- a fake VideoCapture (the "bus")


class FakeCapture:
    """A live device: a frame every 10 ms; ``frames`` grabs, then it is unplugged."""

    def __init__(
        self,
        frames: int | None = None,
        *,
        grey: bool = False,
        quiet: threading.Event | None = None,
        buffer_age_s: float | None = None,
    ) -> None:
        self.frames, self.grey, self.quiet = frames, grey, quiet
        self.buffer_age_s = buffer_age_s
        self.grabbed = 0
        self.released = False

    def isOpened(self) -> bool:
        return True

    def grab(self) -> bool:
        if self.quiet is not None:
            self.quiet.wait(5.0)
        time.sleep(0.01)
        if self.frames is not None and self.grabbed >= self.frames:
            return False
        self.grabbed += 1
        return True

    def retrieve(self) -> tuple[bool, np.ndarray | None]:
        img = image_for(self.grabbed - 1)
        return True, (img[:, :, 0].copy() if self.grey else img)

    def get(self, prop: int) -> float:
        if prop == cv2.CAP_PROP_POS_MSEC and self.buffer_age_s is not None:
            return (time.monotonic() - self.buffer_age_s) * 1e3
        return {
            cv2.CAP_PROP_FRAME_WIDTH: W,
            cv2.CAP_PROP_FRAME_HEIGHT: H,
            cv2.CAP_PROP_FPS: 100,
        }.get(prop, 0.0)

    def set(self, prop: int, value: float) -> bool:
        return True

    def release(self) -> None:
        self.released = True


def live(factory: object, **options: object) -> OpenCvCamera:
    cfg = OpenCvCameraConfig(kind="v4l2", source="/dev/video0", **options)  # type: ignore[arg-type]
    return OpenCvCamera(cfg, MonotonicClock(), capture_factory=factory)  # type: ignore[arg-type]


def test_an_unplugged_device_is_lost_until_reconnected() -> None:
    captures: list[FakeCapture] = []

    def factory(cfg: OpenCvCameraConfig) -> FakeCapture:
        captures.append(FakeCapture(frames=5))
        return captures[-1]

    cam = live(factory)
    cam.connect()
    seen = []
    with pytest.raises(CameraLostError, match="stopped delivering"):
        for _ in range(50):
            seen.append(index_of(cam.read().image))
    assert seen[-1] == 4 and not cam.is_connected and cam.info["state"] == "lost"
    with pytest.raises(CameraLostError):
        cam.read()  # stays lost
    cam.connect()  # plugged back in: a fresh capture
    assert cam.is_connected and cam.stats.reconnects == 1 and len(captures) == 2
    assert index_of(cam.read().image) <= 4
    cam.disconnect()
    assert captures[0].released and captures[1].released


def test_a_quiet_source_times_out_each_read() -> None:
    quiet = threading.Event()
    cam = live(lambda cfg: FakeCapture(quiet=quiet), read_timeout_s=0.1)
    cam.connect()
    try:
        with pytest.raises(CameraError, match=r"no new frame for 0\.1 s"):
            cam.read()
        quiet.set()
        assert cam.read().image.shape == (H, W, 3)
    finally:
        quiet.set()
        cam.disconnect()


def test_grey_frames_are_handed_out_as_bgr() -> None:
    with live(lambda cfg: FakeCapture(grey=True)) as cam:
        frame = cam.read()
    assert frame.image.shape == (H, W, 3)
    assert np.array_equal(frame.image[:, :, 0], frame.image[:, :, 2])


def test_v4l2_frames_carry_the_driver_buffer_time() -> None:
    clock = MonotonicClock()
    cfg = OpenCvCameraConfig(kind="v4l2", source="/dev/video0")
    cam = OpenCvCamera(cfg, clock, capture_factory=lambda c: FakeCapture(buffer_age_s=0.04))
    with cam:
        frame = cam.read()
        read_s = clock.now_s()
    # Captured 40 ms before grab() returned: the stamp says so (not the read time).
    assert read_s - frame.stamp_s >= 0.04
    far = OpenCvCamera(cfg, clock, capture_factory=lambda c: FakeCapture(buffer_age_s=100.0))
    with far:
        frame = far.read()
    assert clock.now_s() - frame.stamp_s < 1.0  # another clock's buffer time is ignored
