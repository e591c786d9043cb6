"""The detector trains on several datasets: venue footage beside synthetic data."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from escort_robot.cli import main
from escort_robot.training.pseudo_label import LabelConfig, label_footage
from escort_robot.training.sources import open_source


def _labelled(root: Path, split: str, size_hw: tuple[int, int], flicker_at: int | None) -> Path:
    rng = np.random.default_rng(len(str(root)))
    h, w = size_hw
    frames = [(k, k / 10, rng.integers(0, 256, (h, w, 3), dtype=np.uint8)) for k in range(6)]
    calls = []

    def teacher(image):
        calls.append(1)
        boxes, scores = [[0.1, 0.1, 0.4, 0.9]], [0.95]
        if len(calls) - 1 == flicker_at:  # one frame with a one-frame track: doubtful
            boxes.append([0.6, 0.1, 0.9, 0.5])
            scores.append(0.9)
        return torch.tensor(boxes), torch.tensor(scores)

    label_footage(frames, {"t": teacher}, root, 10.0, LabelConfig(split=split))
    return root


def test_frames_of_several_datasets_in_turn_doubtful_people_marked(tmp_path: Path) -> None:
    a = _labelled(tmp_path / "a", "train", (90, 160), flicker_at=2)
    b = _labelled(tmp_path / "b", "train", (120, 120), flicker_at=None)
    source = open_source(None, False, "train", (64, 96), data_dirs=[a, b])
    assert len(source.frames) == 6 + 6  # a doubtful frame trains, its flicker ignored
    assert len(set(source.keys)) == 12
    _, flicker = source.frames[2]
    assert flicker["doubtful"].tolist() == [False, True]
    assert "doubtful" not in source.frames[1][1]  # a frame of sure people only
    image, target = source.frames[6]  # b's first frame
    assert image.shape[-2:] == (120, 120) and target["boxes"].shape == (1, 4)
    with pytest.raises(FileNotFoundError, match="none has a 'dev' split"):
        open_source(None, False, "dev", (64, 96), data_dirs=[a, b])
    with pytest.raises(ValueError, match="only the detector"):
        open_source(None, False, "train", (64, 96), task="reid", data_dirs=[a, b])


def test_train_detector_on_two_datasets(tmp_path: Path) -> None:
    a = _labelled(tmp_path / "a", "train", (90, 160), flicker_at=None)
    b = _labelled(tmp_path / "b", "dev", (90, 160), flicker_at=None)
    out = tmp_path / "run"
    args = [
        "train",
        "detector",
        "--data",
        str(a),
        "--data",
        str(b),
        "--out",
        str(out),
        "--steps",
        "2",
        "--batch-size",
        "2",
        "--eval-every",
        "2",
        "--eval-frames",
        "2",
        "--hidden",
        "32",
        "--heads",
        "2",
        "--mlp",
        "64",
        "--depth",
        "1",
        "--size",
        "96x64",
        "--threads",
        "1",
        "--precision",
        "fp32",
        "--device",
        "cpu",
    ]
    assert main(args) == 0
    assert (out / "best" / "backbone.safetensors").is_file()


def test_a_doubtful_person_is_neither_peak_nor_background_for_the_heatmap() -> None:
    from escort_robot.perception.dense_head import encode_targets, focal_heatmap_loss

    sure = torch.tensor([[0.1, 0.1, 0.3, 0.9]])
    doubtful = torch.tensor([[0.6, 0.1, 0.9, 0.9]])
    targets = encode_targets([sure], (64, 96), (8, 12), 8, [doubtful])
    assert targets.ignore is not None
    # the doubtful box's cells are ignored, the sure person's peak never is
    assert targets.ignore[0, 0, 4, 9] and not targets.ignore[0, 0, 4, 2]
    assert int((targets.heatmap >= 1).sum()) == 1
    # heat on the doubtful person costs nothing; the same heat on bare floor does
    logits = torch.full((1, 1, 8, 12), -6.0)
    base = focal_heatmap_loss(logits, targets.heatmap, ignore=targets.ignore)
    hot_doubtful = logits.clone()
    hot_doubtful[0, 0, 2:7, 8:11] = 3.0
    hot_floor = logits.clone()
    hot_floor[0, 0, 0:1, 4:7] = 3.0
    assert torch.isclose(
        focal_heatmap_loss(hot_doubtful, targets.heatmap, ignore=targets.ignore), base
    )
    assert focal_heatmap_loss(hot_floor, targets.heatmap, ignore=targets.ignore) > base + 1
    # without the ignore map the doubtful person would be trained as background
    assert focal_heatmap_loss(hot_doubtful, targets.heatmap) > base + 1


def _tiny_args(data: Path, out: Path, *extra: str) -> list[str]:
    dev = data.parent / "dev"
    if not dev.exists():
        _labelled(dev, "dev", (90, 160), flicker_at=None)
    return [
        "train", "detector", "--data", str(data), "--data", str(dev), "--out", str(out),
        "--steps", "3",
        "--batch-size", "2", "--eval-every", "0", "--size", "96x64", "--threads", "1",
        "--precision", "fp32", "--device", "cpu", *extra,
    ]  # fmt: skip


def test_a_frozen_backbone_trains_the_dense_head_alone(tmp_path: Path) -> None:
    from safetensors.torch import load_file

    data = _labelled(tmp_path / "a", "train", (90, 160), flicker_at=2)
    init = tmp_path / "init"
    small = ["--hidden", "32", "--heads", "2", "--mlp", "64", "--depth", "1"]
    assert main(_tiny_args(data, init, *small)) == 0
    frozen = tmp_path / "frozen"
    assert main(_tiny_args(data, frozen, "--init", str(init / "last"), "--freeze-backbone")) == 0
    before = load_file(init / "last" / "backbone.safetensors")
    after = load_file(frozen / "last" / "backbone.safetensors")
    assert before.keys() == after.keys()
    assert all(torch.equal(before[k], after[k]) for k in before)  # the ReID head still fits
    head_before = load_file(init / "last" / "dense_head.safetensors")
    head_after = load_file(frozen / "last" / "dense_head.safetensors")
    assert any(not torch.equal(head_before[k], head_after[k]) for k in head_before)


def test_a_frozen_backbone_needs_an_init_it_keeps_whole(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = _labelled(tmp_path / "a", "train", (90, 160), flicker_at=None)
    small = ["--hidden", "32", "--heads", "2", "--mlp", "64", "--depth", "2"]
    assert main(_tiny_args(data, tmp_path / "x", *small, "--freeze-backbone")) != 0
    assert "--freeze-backbone needs --init" in capsys.readouterr().err
    init = tmp_path / "init"
    assert main(_tiny_args(data, init, *small)) == 0
    capsys.readouterr()
    args = _tiny_args(data, tmp_path / "y", "--init", str(init / "last"), "--depth", "1")
    assert main([*args, "--freeze-backbone"]) != 0
    assert "keeps" in capsys.readouterr().err
