"""torch Datasets over the escort format, and one that renders on the fly.

Samples (``EscortFrames`` and ``SyntheticFrames`` give the same thing):

    image   float32 [3, H, W], RGB, in [0, 1]
    target  dict:
        boxes             float32 [N, 4]  visible boxes x1, y1, x2, y2 in pixels
        identities        int64   [N]
        is_escortee       bool    [N]
        visible_fraction  float32 [N]
        distance_m        float32 [N]
        action            int64   []      escort_robot.types.Action of the escortee
        gap_m             float32 []
        escortee_index    int64   []      row of the escortee in boxes, -1 if not visible

N counts the people with at least one visible pixel (the escortee included). Batches
of frames need ``collate_frames`` (N varies). ``EscortSequences`` gives whole
sequences, or windows of them, for the action head:

    frames            float32 [T, 3, H, W]
    actions           int64   [T]
    gap_m             float32 [T]
    escortee_boxes    float32 [T, 4]   NaN where the escortee is not visible
    escortee_visible  float32 [T]      visible fraction
    targets           list of T target dicts as above
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset, IterableDataset, get_worker_info

from escort_robot.world.camera import PinholeCamera
from escort_robot.world.dataset_format import FrameRecord, load_frame, read_manifest, read_sequence
from escort_robot.world.identity import IDENTITY_SPLITS
from escort_robot.world.labels import FrameLabels
from escort_robot.world.sequences import random_spec, run_sequence

Target = dict[str, torch.Tensor]


def image_tensor(image_bgr: np.ndarray) -> torch.Tensor:
    """[H, W, 3] uint8 BGR -> [3, H, W] float32 RGB in [0, 1]."""
    rgb = np.ascontiguousarray(image_bgr[..., ::-1].transpose(2, 0, 1))
    return torch.from_numpy(rgb).float().div_(255.0)


def target_from_labels(labels: FrameLabels, robot_speed_mps: float | None = None) -> Target:
    visible = [p for p in labels.people if p.box is not None]
    boxes = [
        [p.box.x1_px, p.box.y1_px, p.box.x2_px, p.box.y2_px] for p in visible if p.box is not None
    ]
    escortee = [i for i, p in enumerate(visible) if p.is_escortee]
    return {
        "boxes": torch.tensor(boxes, dtype=torch.float32).reshape(-1, 4),
        "identities": torch.tensor([p.identity for p in visible], dtype=torch.int64),
        "is_escortee": torch.tensor([p.is_escortee for p in visible], dtype=torch.bool),
        "visible_fraction": torch.tensor(
            [p.visible_fraction for p in visible], dtype=torch.float32
        ),
        "distance_m": torch.tensor([p.distance_m for p in visible], dtype=torch.float32),
        "action": torch.tensor(int(labels.action), dtype=torch.int64),
        "gap_m": torch.tensor(labels.gap_m, dtype=torch.float32),
        "escortee_index": torch.tensor(escortee[0] if escortee else -1, dtype=torch.int64),
        # The robot's forward speed when the frame was taken; NaN where the data lacks it.
        "robot_speed_mps": torch.tensor(
            float("nan") if robot_speed_mps is None else robot_speed_mps, dtype=torch.float32
        ),
    }


def collate_frames(batch: list[tuple[torch.Tensor, Target]]) -> tuple[torch.Tensor, list[Target]]:
    """Stack images [B, 3, H, W]; keep targets as a list (their N differ)."""
    return torch.stack([b[0] for b in batch]), [b[1] for b in batch]


class EscortFrames(Dataset[tuple[torch.Tensor, Target]]):
    """Single frames of one split of a dataset on disk."""

    def __init__(self, root: str | Path, split: str, skip_doubtful: bool = False) -> None:
        self.root = Path(root)
        self.manifest = read_manifest(self.root)
        self.split = split
        self._index: list[tuple[str, FrameRecord]] = []
        for name in self.manifest.sequences_in(split):
            ann = read_sequence(self.root, name)
            self._index += [(name, f) for f in ann.frames if not (skip_doubtful and f.doubtful)]

    def __len__(self) -> int:
        return len(self._index)

    @property
    def records(self) -> list[tuple[str, FrameRecord]]:
        """(sequence name, frame record) of every item, in item order: the split's
        sequences in manifest order, each one's frames in order."""
        return self._index

    def __getitem__(self, i: int) -> tuple[torch.Tensor, Target]:
        name, frame = self._index[i]
        image = load_frame(self.root, name, frame)
        speed = frame.robot.speed_mps if frame.robot is not None else None
        target = target_from_labels(frame.to_labels(), speed)
        doubtful = [p.doubtful for p in frame.people if p.box is not None]
        if any(doubtful):
            # [N] in the order of target["boxes"]: pseudo-labelled people one teacher
            # found, neither found nor missed (training ignores the heat under them).
            target["doubtful"] = torch.tensor(doubtful, dtype=torch.bool)
        return image_tensor(image), target


class EscortSequences(Dataset[dict[str, object]]):
    """Whole sequences (``window`` None) or windows of ``window`` frames every ``stride``."""

    def __init__(
        self, root: str | Path, split: str, window: int | None = None, stride: int | None = None
    ) -> None:
        if window is not None and window < 1:
            raise ValueError(f"window must be >= 1, got {window}")
        self.root = Path(root)
        self.manifest = read_manifest(self.root)
        self._items: list[tuple[str, list[FrameRecord], int]] = []
        for name in self.manifest.sequences_in(split):
            ann = read_sequence(self.root, name)
            frames = list(ann.frames)
            if window is None:
                self._items.append((name, frames, ann.escortee_identity))
                continue
            step = stride or window
            for start in range(0, len(frames) - window + 1, step):
                self._items.append((name, frames[start : start + window], ann.escortee_identity))

    def __len__(self) -> int:
        return len(self._items)

    def __getitem__(self, i: int) -> dict[str, object]:
        name, frames, escortee = self._items[i]
        images = torch.stack([image_tensor(load_frame(self.root, name, f)) for f in frames])
        labels = [f.to_labels() for f in frames]
        boxes = torch.full((len(frames), 4), float("nan"))
        visible = torch.zeros(len(frames))
        for t, lab in enumerate(labels):
            e = lab.escortee
            if e is not None and e.box is not None:
                boxes[t] = torch.tensor([e.box.x1_px, e.box.y1_px, e.box.x2_px, e.box.y2_px])
                visible[t] = e.visible_fraction
        return {
            "sequence": name,
            "escortee_identity": escortee,
            "frames": images,
            "actions": torch.tensor([int(lab.action) for lab in labels], dtype=torch.int64),
            "gap_m": torch.tensor([lab.gap_m for lab in labels], dtype=torch.float32),
            "escortee_boxes": boxes,
            "escortee_visible": visible,
            "targets": [target_from_labels(lab) for lab in labels],
        }


class SyntheticFrames(IterableDataset[tuple[torch.Tensor, Target]]):
    """Frames rendered on the fly, never touching disk; same samples as EscortFrames.

    Each worker renders its own sequences: sequence k (k = worker, worker + workers,
    ...) is seeded by (seed, k), so any number of workers gives distinct, reproducible
    data. ``length`` None streams forever. ``frame_stride`` keeps every n-th frame of
    a sequence, for less correlated samples. People come from ``split``'s identities;
    venues from ``venue_pool`` seeds per kind, cached per worker (building a venue costs
    as much as rendering ~30 frames).
    """

    def __init__(
        self,
        seed: int,
        size_wh: tuple[int, int] = (320, 192),
        length: int | None = None,
        split: str = "train",
        frames_per_sequence: int = 120,
        frame_stride: int = 3,
        camera: PinholeCamera | None = None,
        venue_pool: int = 64,
    ) -> None:
        if split not in IDENTITY_SPLITS:
            raise ValueError(f"unknown split {split!r}")
        if length is not None and length < 0:
            raise ValueError(f"length must be >= 0, got {length}")
        self.seed = int(seed)
        self.camera = (camera or PinholeCamera()).scaled(*size_wh)
        self.length = length
        self.split = split
        self.frames_per_sequence = int(frames_per_sequence)
        self.frame_stride = max(1, int(frame_stride))
        self.venue_pool = int(venue_pool)  # venue seeds per kind: reused, so built once

    def __len__(self) -> int:
        if self.length is None:
            raise TypeError("an endless SyntheticFrames has no length")
        return self.length

    def __iter__(self) -> Iterator[tuple[torch.Tensor, Target]]:
        info = get_worker_info()
        worker, workers = (info.id, info.num_workers) if info is not None else (0, 1)
        quota = None
        if self.length is not None:
            quota = self.length // workers + (1 if worker < self.length % workers else 0)
        lo, hi = IDENTITY_SPLITS[self.split]
        produced = 0
        k = worker
        while quota is None or produced < quota:
            rng = np.random.default_rng(np.random.SeedSequence([self.seed, 0x5F, k]))
            escortee = int(rng.integers(lo, hi))
            spec = random_spec(
                rng, escortee, (lo, hi), self.frames_per_sequence, venue_pool=self.venue_pool
            )
            for frame in run_sequence(spec, self.camera, render_every=self.frame_stride):
                yield (
                    image_tensor(frame.image),
                    target_from_labels(frame.labels, frame.robot_speed_mps),
                )
                produced += 1
                if quota is not None and produced >= quota:
                    return
            k += workers
