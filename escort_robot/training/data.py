"""Frames for training: batching, resizing to the model's input, box normalisation, flips.

Every frame dataset here yields what ``escort_robot.world.torch_datasets.EscortFrames``
yields: ``(image [3, H, W] float in [0, 1], target)`` with ``target`` holding
``boxes`` [N, 4] pixel xyxy, ``identities`` [N] long, ``is_escortee`` [N] bool,
``visible_fraction`` [N], ``action`` (long) and ``gap_m`` (float), and, for
pseudo-labelled footage, ``doubtful`` [N] bool. A real dataset written in the same
on-disk format trains with no change.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import torch
import torch.nn.functional as F

# People less visible than this, or shorter than this fraction of the image, are
# "ignored" by the AP metric (VOC's difficult) -- detecting them is neither rewarded
# nor punished -- and are left out of the detector's training targets.
MIN_VISIBLE_FRACTION = 0.3
MIN_HEIGHT_FRACTION = 0.08  # 15 px of a 192-px-high frame; a person ~19 m away (default camera)
# Boxes smaller than this (pixels at the model's input) are no training target at all.
MIN_TARGET_SIDE_PX = 2.0


class FrameDataset(Protocol):
    def __len__(self) -> int: ...

    def __getitem__(self, index: int) -> tuple[torch.Tensor, Mapping[str, Any]]: ...


def frames_for_step(dataset: FrameDataset, step: int) -> FrameDataset:
    """The frames to sample at ``step``: a dataset with ``frames_at(step)`` (a synthetic
    pool re-rendered now and then) chooses them; any other is the same at every step."""
    frames_at = getattr(dataset, "frames_at", None)
    return dataset if frames_at is None else frames_at(step)


@dataclass
class FrameBatch:
    """B frames at the model's input size; boxes normalised to [0, 1] (xyxy)."""

    images: torch.Tensor  # [B, 3, H, W] RGB in [0, 1]
    boxes: list[torch.Tensor]  # B x [N_i, 4]
    identities: list[torch.Tensor]  # B x [N_i] long
    is_escortee: list[torch.Tensor]  # B x [N_i] bool
    visible_fraction: list[torch.Tensor]  # B x [N_i]
    actions: torch.Tensor  # [B] long
    gap_m: torch.Tensor  # [B]
    # B x [N_i] bool: people one teacher found (pseudo-labels), neither found nor
    # missed (docs/dataset-format.md)
    doubtful: list[torch.Tensor]

    def __len__(self) -> int:
        return int(self.images.shape[0])

    def hard(self, b: int) -> torch.Tensor:
        """[N_b] bool: people too hidden or too small to ask a detector for, or doubtful."""
        boxes = self.boxes[b]
        height = boxes[:, 3] - boxes[:, 1]
        small = (self.visible_fraction[b] < MIN_VISIBLE_FRACTION) | (height < MIN_HEIGHT_FRACTION)
        return small | self.doubtful[b]

    def ignored_boxes(self, b: int) -> torch.Tensor:
        """[K, 4] boxes whose heat training leaves alone: the doubtful people's. A
        person one teacher saw may be one, so neither a peak nor background there."""
        return self.boxes[b][self.doubtful[b]]

    def training_boxes(self, b: int) -> torch.Tensor:
        """[K, 4] the boxes the detector is trained to find in frame b."""
        h, w = self.images.shape[-2:]
        boxes = self.boxes[b]
        side = torch.minimum((boxes[:, 2] - boxes[:, 0]) * w, (boxes[:, 3] - boxes[:, 1]) * h)
        return boxes[(~self.hard(b)) & (side >= MIN_TARGET_SIDE_PX)]


def _as_long(value: Any) -> torch.Tensor:
    return torch.as_tensor(value, dtype=torch.long).reshape(())


def collate_frames(
    items: Sequence[tuple[torch.Tensor, Mapping[str, Any]]], size_hw: tuple[int, int]
) -> FrameBatch:
    """Stack frames, resized (bilinear, antialiased) to ``size_hw``; boxes normalised by
    each frame's own size, so resizing needs no box arithmetic."""
    images, boxes, ids, esc, vis, actions, gaps = [], [], [], [], [], [], []
    doubtful: list[torch.Tensor] = []
    for image, target in items:
        if image.ndim != 3 or image.shape[0] != 3:
            raise ValueError(f"a frame must be [3, H, W], got {list(image.shape)}")
        h, w = int(image.shape[1]), int(image.shape[2])
        img = image.float()
        if (h, w) != tuple(size_hw):
            img = F.interpolate(
                img[None], size=size_hw, mode="bilinear", align_corners=False, antialias=True
            )[0]
        images.append(img.clamp(0.0, 1.0))
        b = torch.as_tensor(target["boxes"], dtype=torch.float32).reshape(-1, 4)
        scale = torch.tensor([w, h, w, h], dtype=torch.float32)
        boxes.append((b / scale).clamp(0.0, 1.0))
        n = b.shape[0]
        ids.append(torch.as_tensor(target.get("identities", [-1] * n), dtype=torch.long))
        esc.append(torch.as_tensor(target.get("is_escortee", [False] * n), dtype=torch.bool))
        vis.append(torch.as_tensor(target.get("visible_fraction", [1.0] * n), dtype=torch.float32))
        actions.append(_as_long(target.get("action", 0)))
        gaps.append(torch.as_tensor(float(target.get("gap_m", 0.0))))
        doubtful.append(torch.as_tensor(target.get("doubtful", [False] * n), dtype=torch.bool))
    return FrameBatch(
        images=torch.stack(images),
        boxes=boxes,
        identities=ids,
        is_escortee=esc,
        visible_fraction=vis,
        actions=torch.stack(actions),
        gap_m=torch.stack(gaps),
        doubtful=doubtful,
    )


def load_batch(
    dataset: FrameDataset, indices: Sequence[int], size_hw: tuple[int, int]
) -> FrameBatch:
    return collate_frames([dataset[int(i)] for i in indices], size_hw)


def augment(batch: FrameBatch, generator: torch.Generator, strength: float = 1.0) -> FrameBatch:
    """Horizontal flips and per-frame brightness/contrast/colour jitter (in place).

    Lighting jitter only: the colours people wear are what ReID must keep telling
    apart, so hue is never shifted.
    """
    if strength <= 0:
        return batch
    b = len(batch)
    flip = torch.rand(b, generator=generator) < 0.5
    gain = 1 + strength * 0.25 * (2 * torch.rand(b, 1, 1, 1, generator=generator) - 1)
    channel = 1 + strength * 0.05 * (2 * torch.rand(b, 3, 1, 1, generator=generator) - 1)
    offset = strength * 0.06 * (2 * torch.rand(b, 1, 1, 1, generator=generator) - 1)
    images = batch.images
    images = torch.where(flip[:, None, None, None], images.flip(-1), images)
    mean = images.mean(dim=(1, 2, 3), keepdim=True)
    batch.images = ((images - mean) * gain * channel + mean + offset).clamp(0.0, 1.0)
    for i in range(b):
        if bool(flip[i]) and batch.boxes[i].numel():
            x1, y1, x2, y2 = batch.boxes[i].unbind(-1)
            batch.boxes[i] = torch.stack((1 - x2, y1, 1 - x1, y2), dim=-1)
    return batch


def random_zoom(batch: FrameBatch, generator: torch.Generator, amount: float) -> FrameBatch:
    """Scale jitter: each frame zoomed by s in [1 / (1 + amount), 1 + amount] (in place).

    s > 1 crops a random window of 1/s of the frame and enlarges it; s < 1 shrinks the
    frame into a random place of the canvas, the rest filled with the frame's mean
    colour. Boxes follow; a box cut by the window is clipped and its visible fraction
    scaled by the part kept, so the hard/ignore rule sees what is left of the person.
    """
    if amount <= 0:
        return batch
    b = len(batch)
    log_s = (2 * torch.rand(b, generator=generator) - 1) * torch.log1p(torch.tensor(amount))
    s = log_s.exp()  # [B], log-uniform: zooming in and out equally likely
    lo = torch.minimum(torch.zeros(b), 1 - 1 / s)
    hi = torch.maximum(torch.zeros(b), 1 - 1 / s)
    x0 = lo + (hi - lo) * torch.rand(b, generator=generator)  # window's left, normalised
    y0 = lo + (hi - lo) * torch.rand(b, generator=generator)
    # Output u in [-1, 1] samples input x = (1/s) u + (2 x0 + 1/s - 1) (grid_sample coords).
    theta = torch.zeros(b, 2, 3)
    theta[:, 0, 0] = theta[:, 1, 1] = 1 / s
    theta[:, 0, 2] = 2 * x0 + 1 / s - 1
    theta[:, 1, 2] = 2 * y0 + 1 / s - 1
    images = batch.images
    grid = F.affine_grid(theta, list(images.shape), align_corners=False)
    warped = F.grid_sample(images, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    inside = F.grid_sample(
        torch.ones_like(images[:, :1]),
        grid,
        mode="bilinear",
        padding_mode="zeros",
        align_corners=False,
    )
    mean = images.mean(dim=(2, 3), keepdim=True)
    batch.images = warped + (1 - inside) * mean
    for i in range(b):
        boxes = batch.boxes[i]
        if boxes.numel() == 0:
            continue
        shift = torch.stack((x0[i], y0[i], x0[i], y0[i]))
        moved = (boxes - shift) * s[i]
        clipped = moved.clamp(0.0, 1.0)
        area = (moved[:, 2:] - moved[:, :2]).clamp(min=0).prod(-1)
        kept = (clipped[:, 2:] - clipped[:, :2]).clamp(min=0).prod(-1)
        batch.boxes[i] = clipped
        batch.visible_fraction[i] = batch.visible_fraction[i] * (kept / area.clamp(min=1e-12))
    return batch
