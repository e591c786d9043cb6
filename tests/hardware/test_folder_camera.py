"""FolderCamera: natural order, timing on the injected clock, drops, the end, bad images."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from escort_robot.clock import FakeClock
from escort_robot.hardware import (
    CameraError,
    CameraLostError,
    EndOfStreamError,
    SpecError,
    open_camera,
)
from escort_robot.hardware import registry as registry_module
from escort_robot.hardware.cameras.folder_camera import FolderCamera, FolderCameraConfig, register


@pytest.fixture(autouse=True)
def own_registry(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(registry_module, "_CAMERAS", dict(registry_module._CAMERAS))
    register()


def write_images(folder: Path, n: int) -> Path:
    """frame0.png ... frame{n-1}.png, every pixel of image i = 10 * i."""
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        cv2.imwrite(str(folder / f"frame{i}.png"), np.full((12, 16, 3), 10 * i, np.uint8))
    return folder


def value(frame_image: np.ndarray) -> int:
    return int(frame_image[0, 0, 0]) // 10


def test_images_play_in_natural_order_at_the_frame_rate(tmp_path: Path) -> None:
    folder = write_images(tmp_path / "imgs", 12)  # frame10 sorts after frame9
    (folder / "notes.txt").write_text("not an image")
    clock = FakeClock(2.0)
    cam = open_camera(f"folder://{folder}?fps=10", clock)
    assert isinstance(cam, FolderCamera)
    with cam:
        frames = [cam.read() for _ in range(12)]
        assert cam.info["images"] == "12" and cam.info["size_px"] == "16x12"
    assert [value(f.image) for f in frames] == list(range(12))
    assert [f.stamp_s for f in frames] == pytest.approx([2.0 + i / 10 for i in range(12)])
    assert clock.now_s() == pytest.approx(3.1)  # read() waited for each image's time
    assert cam.stats.dropped == 0


def test_a_slow_reader_gets_the_newest_image_and_drops_are_counted(tmp_path: Path) -> None:
    clock = FakeClock()
    with open_camera(f"folder://{write_images(tmp_path / 'i', 10)}?fps=10", clock) as cam:
        assert value(cam.read().image) == 0
        clock.advance(0.45)
        frame = cam.read()
    assert frame.index == 4 and value(frame.image) == 4
    assert cam.stats.dropped == 3


def test_the_end_of_the_folder_or_a_loop(tmp_path: Path) -> None:
    folder = write_images(tmp_path / "i", 3)
    with open_camera(f"folder://{folder}", FakeClock()) as cam:
        assert [value(cam.read().image) for _ in range(3)] == [0, 1, 2]
        with pytest.raises(EndOfStreamError, match="after 3 images"):
            cam.read()
    with open_camera(f"folder://{folder}?loop=1", FakeClock()) as cam:
        frames = [cam.read() for _ in range(7)]
    assert [value(f.image) for f in frames] == [0, 1, 2, 0, 1, 2, 0]
    assert [f.index for f in frames] == list(range(7))


def test_as_fast_as_possible_returns_every_image(tmp_path: Path) -> None:
    clock = FakeClock()
    with open_camera(f"folder://{write_images(tmp_path / 'i', 5)}?realtime=0", clock) as cam:
        clock.advance(10.0)  # however late the reader, nothing is skipped
        assert [value(cam.read().image) for _ in range(5)] == [0, 1, 2, 3, 4]
        assert cam.stats.dropped == 0


def test_a_bad_image_is_named_and_skipped(tmp_path: Path) -> None:
    folder = write_images(tmp_path / "i", 3)
    (folder / "frame1.png").write_bytes(b"not a png")
    with open_camera(f"folder://{folder}?realtime=0", FakeClock()) as cam:
        assert value(cam.read().image) == 0
        with pytest.raises(CameraError, match=r"cannot decode .*frame1\.png"):
            cam.read()
        assert value(cam.read().image) == 2


def test_a_folder_removed_mid_run_is_a_lost_camera(tmp_path: Path) -> None:
    folder = write_images(tmp_path / "i", 5)
    with open_camera(f"folder://{folder}?realtime=0", FakeClock()) as cam:
        cam.read()
        shutil.rmtree(folder)
        with pytest.raises(CameraLostError, match="gone"):
            cam.read()
        assert not cam.is_connected
        with pytest.raises(CameraError, match="no such folder"):
            cam.connect()
        write_images(folder, 2)
        cam.connect()
        assert cam.is_connected and cam.stats.reconnects == 1


def test_bad_folders_and_specs_are_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(CameraError, match="no such folder"):
        open_camera(f"folder://{tmp_path / 'missing'}", FakeClock()).connect()
    (tmp_path / "empty").mkdir()
    with pytest.raises(CameraError, match=r"no images \(.*\.png"):
        open_camera(f"folder://{tmp_path / 'empty'}", FakeClock()).connect()
    with pytest.raises(SpecError, match="did you mean 'fps'"):
        open_camera("folder://x?fsp=30", FakeClock())
    with pytest.raises(SpecError, match="fps='0'"):
        FolderCameraConfig.from_spec("folder://x?fps=0")
    with pytest.raises(SpecError, match="no folder"):
        FolderCameraConfig.from_spec("folder://")
