"""`open_footage`: a corrupt frame stops `dataset label` naming it, and `detect` skips it."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from escort_robot.recording.footage import FootageError, open_footage


def _folder(root: Path, n: int, bad: tuple[int, ...] = ()) -> Path:
    root.mkdir()
    for i in range(n):
        path = root / f"{i:03d}.png"
        if i in bad:
            path.write_bytes(b"\x89PNG not really")
        else:
            cv2.imwrite(str(path), np.full((24, 32, 3), 10 * i, np.uint8))
    return root


def test_a_corrupt_image_stops_reading_and_names_the_file(tmp_path) -> None:
    footage = open_footage(_folder(tmp_path / "f", 3, bad=(1,)))
    with pytest.raises(FootageError, match=r"001\.png: not a decodable image"):
        list(footage)


def test_skip_bad_leaves_the_image_out_and_keeps_positions(tmp_path) -> None:
    footage = open_footage(_folder(tmp_path / "f", 4, bad=(0, 2)), skip_bad=True)
    frames = list(footage)
    assert [f.index for f in frames] == [1, 3]
    assert [f.name for f in frames] == ["001.png", "003.png"]
    assert int(frames[1].image_bgr[0, 0, 0]) == 30  # the right file's pixels
    assert footage.skipped == {
        "000.png": "not a decodable image",
        "002.png": "not a decodable image",
    }


def test_skip_bad_still_refuses_a_folder_where_nothing_decodes(tmp_path) -> None:
    footage = open_footage(_folder(tmp_path / "f", 2, bad=(0, 1)), skip_bad=True)
    with pytest.raises(FootageError, match="none of its 2 images decodes"):
        list(footage)


def _video(path: Path, n: int) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 10.0, (64, 48))
    rng = np.random.default_rng(0)
    for _ in range(n):
        writer.write(rng.integers(0, 256, size=(48, 64, 3), dtype=np.uint8))
    writer.release()
    return path


def test_a_video_cut_off_says_where_it_stopped_and_a_whole_one_does_not(tmp_path) -> None:
    whole = open_footage(_video(tmp_path / "v.avi", 30))
    assert len(list(whole)) == 30 and whole.ended_early is None
    data = (tmp_path / "v.avi").read_bytes()
    (tmp_path / "cut.avi").write_bytes(data[: len(data) // 2])
    cut = open_footage(tmp_path / "cut.avi")
    read = len(list(cut))
    assert 0 < read < 30
    assert cut.ended_early is not None
    assert f"after frame {read - 1} of the 30" in cut.ended_early
    # stopping at --max-frames is not a cut-off video
    short = open_footage(tmp_path / "v.avi", max_frames=5)
    assert len(list(short)) == 5 and short.ended_early is None
