"""`escort-robot detect` on a team's footage: a folder, a video, a recording; bad input."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from escort_robot.cli import main

# One person on the left third of the frame, as the fake detector reports (y1 x1 y2 x2).
PERSON = [[0.2, 0.1, 0.9, 0.3]]


def _frames(n: int, h: int = 180, w: int = 320) -> list[np.ndarray]:
    rng = np.random.default_rng(1)
    return [rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8) for _ in range(n)]


def _folder(root: Path, n: int) -> Path:
    root.mkdir(parents=True)
    for i, image in enumerate(_frames(n)):
        cv2.imwrite(str(root / f"{i:04d}.jpg"), image)
    return root


def _detections(out: Path) -> dict:
    return json.loads((out / "detections.json").read_text())


def test_folder_gives_boxes_in_input_pixels_and_annotated_frames(tmp_path, fake_store) -> None:
    fake_store(PERSON, [0.9])
    folder = _folder(tmp_path / "in", 3)
    out = tmp_path / "out"
    code = main(["detect", "--input", str(folder), "--out", str(out), "--no-progress"])
    assert code == 0
    report = _detections(out)
    assert report["real_detector"] is True
    assert sorted(report["frames"]) == ["0", "1", "2"]
    for boxes in report["frames"].values():
        # the fake's person, in the 320 x 180 frame's pixels (the dense head may add its own)
        x1, y1, x2, y2, score = boxes[0]
        assert (x1, y1, x2, y2) == pytest.approx((32.0, 36.0, 96.0, 162.0), abs=0.2)
        assert score == pytest.approx(0.9)
    names = sorted(p.name for p in (out / "frames").iterdir())
    assert names == ["0000.jpg", "0001.jpg", "0002.jpg"]


def test_video_gives_an_annotated_video_of_every_frame(tmp_path, fake_store) -> None:
    fake_store(PERSON, [0.8])
    video = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter.fourcc(*"MJPG"), 10.0, (320, 180))
    for image in _frames(6):
        writer.write(image)
    writer.release()
    out = tmp_path / "out"
    assert main(["detect", "--input", str(video), "--out", str(out), "--no-progress"]) == 0
    assert len(_detections(out)["frames"]) == 6
    capture = cv2.VideoCapture(str(out / "annotated.mp4"))
    assert int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) == 6
    capture.release()


def test_recording_frames_are_read(tmp_path, fake_store) -> None:
    from escort_robot.config_load import load_config
    from escort_robot.recording import Recorder

    fake_store(PERSON, [0.8])
    cfg = load_config()
    path = tmp_path / "run.mcap"
    recorder = Recorder(path, cfg.recording)
    recorder.record_config(cfg, 0.0)
    kept = sum(recorder.record_frame(image, i / 30) for i, image in enumerate(_frames(8)))
    recorder.close()
    out = tmp_path / "out"
    args = ["detect", "--input", str(path), "--out", str(out), "--no-progress", "--no-video"]
    assert main(args) == 0
    assert 1 < kept == len(_detections(out)["frames"])  # the frames the recording kept


def test_without_the_real_detector_it_refuses_unless_asked(tmp_path, fake_store, capsys) -> None:
    folder = _folder(tmp_path / "in", 1)
    out = tmp_path / "out"
    assert main(["detect", "--input", str(folder), "--out", str(out), "--no-progress"]) == 2
    assert "models fetch" in capsys.readouterr().err
    args = ["detect", "--input", str(folder), "--out", str(out), "--real-detector", "off"]
    assert main([*args, "--no-progress"]) == 0
    assert _detections(out)["real_detector"] is False


def test_bad_inputs_are_one_line_and_keep_what_was_detected(tmp_path, fake_store, capsys) -> None:
    fake_store(PERSON, [0.9])
    out = tmp_path / "out"
    assert main(["detect", "--input", str(tmp_path / "nope"), "--out", str(out)]) == 2
    assert "--input" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["detect", "--input", str(tmp_path / "empty"), "--out", str(out)]) == 2
    assert "no images" in capsys.readouterr().err
    notvideo = tmp_path / "notes.mp4"
    notvideo.write_text("not a video")
    assert main(["detect", "--input", str(notvideo), "--out", str(out)]) == 2
    assert "notes.mp4" in capsys.readouterr().err
    # nothing in the folder decodes: an error naming the folder
    rotten = tmp_path / "rotten"
    rotten.mkdir()
    (rotten / "a.jpg").write_bytes(b"\xff\xd8 garbage")
    assert main(["detect", "--input", str(rotten), "--out", str(out), "--no-progress"]) == 2
    assert "none of its 1 images decodes" in capsys.readouterr().err


def test_a_corrupt_image_is_skipped_named_and_the_rest_detected(
    tmp_path, fake_store, capsys
) -> None:
    fake_store(PERSON, [0.9])
    folder = _folder(tmp_path / "broken", 4)
    (folder / "0001.jpg").write_bytes(b"\xff\xd8 garbage")
    out = tmp_path / "out"
    assert main(["detect", "--input", str(folder), "--out", str(out), "--no-progress"]) == 0
    captured = capsys.readouterr()
    assert "0001.jpg: not a decodable image; skipped" in captured.out + captured.err
    report = _detections(out)
    assert sorted(report["frames"]) == ["0", "2", "3"]  # indices stay the input's positions
    assert report["skipped"] == {"0001.jpg": "not a decodable image"}
    assert report["summary"]["skipped"] == 1
    assert sorted(p.name for p in (out / "frames").iterdir()) == [
        "0000.jpg",
        "0002.jpg",
        "0003.jpg",
    ]
