"""`dataset label`: teachers fused, identities along time, doubtful marks, the format."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from escort_robot.cli import main
from escort_robot.training.pseudo_label import IouTracker, LabelConfig, fuse_teachers, label_footage
from escort_robot.world.dataset_format import read_manifest, read_sequence

REAL_CLIP = Path(__file__).resolve().parents[1] / "footage" / "real_intel_one_by_one"


def test_two_teachers_agreeing_is_a_person_one_alone_is_doubtful() -> None:
    a = torch.tensor([[0.1, 0.1, 0.3, 0.9], [0.5, 0.5, 0.6, 0.7]])
    b = torch.tensor([[0.12, 0.1, 0.31, 0.88], [0.8, 0.1, 0.9, 0.5]])
    fused = fuse_teachers(
        [(a, torch.tensor([0.9, 0.5])), (b, torch.tensor([0.6, 0.8]))], LabelConfig()
    )
    sure = [(box.tolist(), score) for box, score, doubtful in fused if not doubtful]
    assert len(sure) == 1 and sure[0][1] == pytest.approx(0.9)
    assert sure[0][0] == pytest.approx([0.11, 0.1, 0.305, 0.89])  # the mean of the two
    assert sum(doubtful for _, _, doubtful in fused) == 2


def test_three_teachers_a_person_two_found_is_sure_one_alone_doubtful() -> None:
    a = torch.tensor([[0.1, 0.1, 0.3, 0.9], [0.5, 0.5, 0.6, 0.7]])
    b = torch.tensor([[0.8, 0.1, 0.9, 0.5]])
    c = torch.tensor([[0.11, 0.1, 0.32, 0.9], [0.81, 0.1, 0.9, 0.52], [0.0, 0.0, 0.05, 0.1]])
    found = [(a, torch.tensor([0.9, 0.5])), (b, torch.tensor([0.8])), (c, torch.ones(3) * 0.6)]
    fused = fuse_teachers(found, LabelConfig())
    sure = sorted((box[0].item(), score) for box, score, doubtful in fused if not doubtful)
    # a and c on the left person, b and c on the right one; a's second box and c's third
    # were each found once.
    assert sure == [
        (pytest.approx(0.105), pytest.approx(0.9)),
        (pytest.approx(0.805), pytest.approx(0.8)),
    ]
    assert sum(doubtful for _, _, doubtful in fused) == 2
    # All three must agree: only nobody here.
    strict = fuse_teachers(found, LabelConfig(agree_min=3))
    assert all(doubtful for _, _, doubtful in strict) and len(strict) == 4
    with pytest.raises(ValueError, match="agree_min"):
        LabelConfig(agree_min=0)


def test_one_teacher_is_sure_only_from_the_sure_score() -> None:
    boxes = torch.tensor([[0.1, 0.1, 0.3, 0.9], [0.5, 0.5, 0.6, 0.7]])
    fused = fuse_teachers([(boxes, torch.tensor([0.9, 0.5]))], LabelConfig(sure_score=0.7))
    assert [d for _, _, d in fused] == [False, True]


def test_tracker_keeps_identities_of_two_walkers_and_starts_a_new_one() -> None:
    tracker = IouTracker(LabelConfig())
    ids = []
    for k in range(10):  # two people walking right, 4 px a frame
        ids.append(
            tracker.step(
                k,
                [
                    np.array([10 + 4 * k, 20, 60 + 4 * k, 200.0]),
                    np.array([300 - 4 * k, 30, 350 - 4 * k, 210.0]),
                ],
            )
        )
    assert all(frame == ids[0] for frame in ids) and ids[0][0] != ids[0][1]
    # somebody new far away: a third identity
    new = tracker.step(10, [np.array([500, 20, 540, 150.0])])
    assert new[0] not in ids[0]


def _frames(n: int, moving: bool = True):
    rng = np.random.default_rng(0)
    for k in range(n):
        yield k, k / 10.0, rng.integers(0, 256, size=(120, 160, 3), dtype=np.uint8)


def test_label_footage_writes_a_readable_people_only_dataset(tmp_path: Path) -> None:
    calls = []

    def teacher(image: np.ndarray):
        calls.append(image.shape)
        k = len(calls) - 1
        # one person all the time, and a flicker in frame 3 only
        boxes = [[0.1 + 0.01 * k, 0.1, 0.3 + 0.01 * k, 0.9]]
        scores = [0.9]
        if k == 3:
            boxes.append([0.7, 0.2, 0.8, 0.5])
            scores.append(0.95)
        return torch.tensor(boxes), torch.tensor(scores)

    config = LabelConfig(sequence_frames=4, test_fraction=0.5)
    report = label_footage(_frames(8), {"fake": teacher}, tmp_path / "ds", 10.0, config)
    assert report.frames == 8 and report.sequences == 2
    manifest = read_manifest(tmp_path / "ds")
    assert manifest.splits["train"] == ["real_00000"] and manifest.splits["test"] == ["real_00001"]
    first = read_sequence(tmp_path / "ds", "real_00000")
    assert first.labels == "people" and first.labelled_by == "fake"
    walker = {p.identity for f in first.frames for p in f.people if not p.doubtful}
    assert len(walker) == 1  # the same identity in every frame
    flicker = [p for p in first.frames[3].people if p.doubtful]
    assert len(flicker) == 1 and first.frames[3].doubtful
    assert not first.frames[0].doubtful
    # the walker's box in pixels of the 160 x 120 frame
    assert first.frames[0].people[0].box == pytest.approx((16.0, 12.0, 48.0, 108.0))
    # train and test identities come from their own ranges
    test_ids = {
        p.identity for f in read_sequence(tmp_path / "ds", "real_00001").frames for p in f.people
    }
    lo, hi = manifest.identity_ranges["test"]
    assert all(lo <= i < hi for i in test_ids)
    assert json.loads((tmp_path / "ds" / "labels.json").read_text())["people"] == report.people


def test_the_teachers_label_the_pixels_the_dataset_keeps(tmp_path: Path) -> None:
    """Labels describe the stored JPEG frames that training and `eval` read, not the
    decoded video: a teacher's score at its threshold can move across it with JPEG."""
    seen: list[np.ndarray] = []

    def teacher(image: np.ndarray):
        seen.append(image.copy())
        return torch.tensor([[0.1, 0.1, 0.3, 0.9]]), torch.tensor([0.9])

    rng = np.random.default_rng(0)
    noisy = [(k, k / 10.0, rng.integers(0, 256, (120, 160, 3), dtype=np.uint8)) for k in range(3)]
    label_footage(noisy, {"fake": teacher}, tmp_path / "ds", 10.0, LabelConfig(sequence_frames=3))
    stored = sorted((tmp_path / "ds").glob("real_*/frames/*.jpg"))
    assert len(stored) == 3
    for image, path in zip(seen, stored, strict=True):
        assert np.array_equal(image, cv2.imread(str(path)))
    assert not np.array_equal(seen[0], noisy[0][2])  # JPEG changed the noise: a real test


def test_footage_whose_frame_size_changes_is_refused_naming_both_sizes(tmp_path) -> None:
    def teacher(image: np.ndarray):
        return torch.zeros(0, 4), torch.zeros(0)

    frames = [
        (0, 0.0, np.zeros((120, 160, 3), np.uint8)),
        (1, 0.1, np.zeros((90, 160, 3), np.uint8)),
    ]
    with pytest.raises(
        ValueError, match=r"frame 1 of the input .* is 160x90, the first was 160x120"
    ):
        label_footage(frames, {"fake": teacher}, tmp_path / "ds", 10.0, LabelConfig())


def test_label_command_refuses_without_teachers_and_on_a_used_folder(tmp_path, capsys) -> None:
    out = tmp_path / "ds"
    assert main(["dataset", "label", "--input", str(REAL_CLIP), "--out", str(out)]) == 2
    assert "models fetch" in capsys.readouterr().err
    out.mkdir()
    (out / "x").write_text("")
    assert main(["dataset", "label", "--input", str(REAL_CLIP), "--out", str(out)]) == 2
    assert "already exists" in capsys.readouterr().err


def test_real_clip_labelled_by_the_fetched_teacher(tmp_path, fetched_models) -> None:
    """End to end on real footage (Intel IoT DevKit sample-videos, CC BY 4.0)."""
    out = tmp_path / "ds"
    args = ["dataset", "label", "--input", str(REAL_CLIP), "--out", str(out), "--no-progress"]
    assert main(args) == 0
    seq = read_sequence(out, "real_00000")
    assert len(seq.frames) == 5
    assert seq.frames[0].people == []  # the empty room
    boxes = [p for f in seq.frames for p in f.people]
    assert boxes, "the teacher found nobody in four frames of one person each"
    image = cv2.imread(str(out / "real_00000" / seq.frames[0].file))
    assert image.shape == (432, 768, 3)
