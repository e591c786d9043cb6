"""Where training frames come from: a dataset folder, or the synthetic world.

- ``--data DIR``: the on-disk escort format (``escort_robot.world.dataset_format``), split
  by identity into train / dev / test; a converted real dataset reads the same way.
- ``--synthetic``: sequences rendered on the fly by ``SyntheticFrames``, held in memory
  as uint8 at the model's size. The training pool is re-rendered with fresh sequences
  every ``refresh_steps`` steps (a pure function of the step, so a resumed run sees
  the same frames); dev and test are rendered once, from their own identities.
"""

from __future__ import annotations

import bisect
import hashlib
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from escort_robot.training.common import derived_seed
from escort_robot.training.data import FrameDataset

# Synthetic defaults per task: (sequences, frames per sequence, keep every n-th frame).
SYNTHETIC_DEFAULTS: dict[str, tuple[int, int, int]] = {
    "detector": (60, 120, 4),  # 1800 frames, decorrelated
    "reid": (60, 120, 4),
    "action": (60, 240, 1),  # whole 30 fps sequences: windows of 60 frames
}
DEV_SEQUENCES_FACTOR = 0.25  # dev / test: a quarter of the training sequences


@dataclass
class FrameSource:
    """One split: its frames, and for each frame (sequence number, frame number)."""

    frames: FrameDataset
    split: str
    description: str  # identifies the frames (part of feature-cache keys)
    keys: list[tuple[int, int]]
    ego_speed: list[float] | None = None  # per frame, the robot's speed (NaN: unknown)

    def frame_keys(self) -> list[tuple[int, int]]:
        return self.keys


def open_source(
    data_dir: Path | None,
    synthetic: bool,
    split: str,
    size_hw: tuple[int, int],
    seed: int = 0,
    sequences: int | None = None,
    task: str = "detector",
    rank: int = 0,
    refresh_steps: int = 0,
    data_dirs: list[Path] | None = None,
) -> FrameSource:
    """The frames of ``split``. A split the dataset lacks is a FileNotFoundError.

    ``data_dirs`` (detector only): several datasets, their frames of the split in turn
    (those without the split are left out; none with it is a FileNotFoundError).

    ``refresh_steps`` > 0 (synthetic training frames only): fresh sequences every that
    many steps, for detector training on any amount of data.
    """
    if data_dirs:
        if task != "detector":
            raise ValueError(f"several --data: only the detector trains on several ({task})")
        return _concatenated([Path(d) for d in data_dirs], split)
    if data_dir is not None:
        return _dataset_split(Path(data_dir), split)
    if not synthetic:
        raise ValueError("give --data DIR or --synthetic")
    n_seq, per_seq, stride = SYNTHETIC_DEFAULTS[task]
    if sequences:
        n_seq = sequences
    if split != "train":
        n_seq = max(2, math.ceil(n_seq * DEV_SEQUENCES_FACTOR))
    frames = SyntheticPool(
        seed=derived_seed(
            seed, rank if split == "train" else 0, ("train", "dev", "test").index(split)
        ),
        size_hw=size_hw,
        split=split,
        sequences=n_seq,
        frames_per_sequence=per_seq,
        frame_stride=stride,
    )
    desc = f"synthetic:{split}:{seed}:{rank}:{n_seq}x{per_seq}/{stride}:{size_hw}"
    speeds = [float(t["robot_speed_mps"]) for t in frames.targets]
    return FrameSource(frames, split, desc, frames.keys, speeds)


class ConcatFrames:
    """Several FrameDatasets as one (item i of the second follows the first's last)."""

    def __init__(self, parts: list[FrameDataset]) -> None:
        self.parts = parts
        self.starts = [0]
        for part in parts:
            self.starts.append(self.starts[-1] + len(part))

    def __len__(self) -> int:
        return self.starts[-1]

    def __getitem__(self, index: int) -> tuple[torch.Tensor, Mapping[str, Any]]:
        if not 0 <= index < len(self):
            raise IndexError(index)
        k = bisect.bisect_right(self.starts, index) - 1
        return self.parts[k][index - self.starts[k]]


def _concatenated(roots: list[Path], split: str) -> FrameSource:
    sources = []
    for root in roots:
        try:
            sources.append(_dataset_split(root, split))
        except FileNotFoundError:
            continue  # e.g. pseudo-labelled footage with a train split only
    if not sources:
        names = ", ".join(str(r) for r in roots)
        raise FileNotFoundError(f"--data {names}: none has a {split!r} split")
    keys: list[tuple[int, int]] = []
    speeds: list[float] = []
    offset = 0
    for source in sources:
        keys.extend((offset + s, f) for s, f in source.keys)
        offset += 1 + max((s for s, _ in source.keys), default=0)
        speeds.extend(source.ego_speed or [float("nan")] * len(source.keys))
    desc = "+".join(source.description for source in sources)
    return FrameSource(ConcatFrames([s.frames for s in sources]), split, desc, keys, speeds)


def _dataset_split(root: Path, split: str) -> FrameSource:
    from escort_robot.world.dataset_format import DatasetFormatError, FrameRecord
    from escort_robot.world.torch_datasets import EscortFrames

    if not (root / "manifest.json").is_file():
        raise FileNotFoundError(f"--data {root}: no manifest.json (not a dataset folder)")
    try:
        # Reads the manifest and every annotation once. A doubtful pseudo-label
        # (docs/dataset-format.md) is neither a person nor background: training leaves
        # the heat under its box alone, so the crowd frames that hold one still train.
        frames = EscortFrames(root, split)
    except DatasetFormatError as exc:
        raise ValueError(str(exc)) from exc
    names = frames.manifest.sequences_in(split)
    if not names:
        raise FileNotFoundError(f"--data {root}: the {split!r} split has no sequences")
    keys: list[tuple[int, int]] = []
    speeds: list[float] = []
    # What the frames are, not where: a folder rendered again with other sequences (say a
    # different --max-per-split) must not reuse the person vectors cached for the old ones,
    # and two renders of the same sequences may share them.
    content = hashlib.sha256()
    content.update(
        frames.manifest.model_dump_json(
            include={"generator", "seed", "fps", "width_px", "height_px", "camera"}
        ).encode()
    )
    by_sequence: dict[str, list[FrameRecord]] = {}
    for name, record in frames.records:
        by_sequence.setdefault(name, []).append(record)
    # EscortFrames indexes the split's sequences in manifest order, frames in order.
    for s, name in enumerate(names):
        content.update(name.encode() + b"\0")
        content.update((root / name / "annotations.json").read_bytes())
        for f in by_sequence.get(name, []):
            keys.append((s, f.index))
            speeds.append(f.robot.speed_mps if f.robot is not None else float("nan"))
            image = root / name / f.file
            content.update(f"{f.file}:{image.stat().st_size if image.is_file() else -1};".encode())
    return FrameSource(frames, split, f"data:{content.hexdigest()[:24]}:{split}", keys, speeds)


class SyntheticPool:
    """``sequences`` rendered sequences, every ``frame_stride``-th frame, in memory."""

    def __init__(
        self,
        seed: int,
        size_hw: tuple[int, int],
        split: str,
        sequences: int,
        frames_per_sequence: int,
        frame_stride: int,
    ) -> None:
        from escort_robot.world.torch_datasets import SyntheticFrames

        per_seq = math.ceil(frames_per_sequence / frame_stride)
        stream = SyntheticFrames(
            seed=seed,
            size_wh=(size_hw[1], size_hw[0]),
            length=sequences * per_seq,
            split=split,
            frames_per_sequence=frames_per_sequence,
            frame_stride=frame_stride,
        )
        self.images: list[torch.Tensor] = []
        self.targets: list[Mapping[str, Any]] = []
        for image, target in stream:
            self.images.append((image * 255).round().to(torch.uint8))  # 4x less memory
            self.targets.append(target)
        # SyntheticFrames renders sequence after sequence, each per_seq frames long.
        self.keys = [(n // per_seq, (n % per_seq) * frame_stride) for n in range(len(self.images))]

    def __len__(self) -> int:
        return len(self.images)

    def __getitem__(self, index: int) -> tuple[torch.Tensor, Mapping[str, Any]]:
        return self.images[index].float() / 255.0, self.targets[index]


class RefreshingPool:
    """A SyntheticPool replaced by the next generation every ``refresh_steps`` steps."""

    def __init__(self, make: Callable[[int], SyntheticPool], refresh_steps: int) -> None:
        self.make = make
        self.refresh_steps = refresh_steps
        self.generation = 0
        self.current = make(0)

    def frames_at(self, step: int) -> SyntheticPool:
        generation = step // self.refresh_steps
        if generation != self.generation:
            self.current = self.make(generation)
            self.generation = generation
        return self.current

    def __len__(self) -> int:
        return len(self.current)

    def __getitem__(self, index: int) -> tuple[torch.Tensor, Mapping[str, Any]]:
        return self.current[index]
