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


def test_frames_of_several_datasets_in_turn_without_doubtful_ones(tmp_path: Path) -> None:
    a = _labelled(tmp_path / "a", "train", (90, 160), flicker_at=2)
    b = _labelled(tmp_path / "b", "train", (120, 120), flicker_at=None)
    source = open_source(None, False, "train", (64, 96), data_dirs=[a, b])
    assert len(source.frames) == 5 + 6  # a's doubtful frame left out
    assert len(set(source.keys)) == 11
    image, target = source.frames[5]  # b's first frame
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
