"""Person vectors of every labelled person in a set of frames, computed once.

The ReID head (with a frozen backbone) and the action head train on person vectors of
ground-truth boxes, so the backbone runs once over the frames and the parts of
``person_vectors`` are kept apart -- pooled tokens, colour histograms, box geometry --
so that every feature choice of an ablation composes from one pass
(:meth:`PersonTable.vectors` gives exactly what ``person_vectors`` would).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields, replace
from pathlib import Path

import torch
import torch.nn.functional as F

from escort_robot.perception.box_features import (
    PersonFeatureSpec,
    colour_descriptor,
    pool_box_tokens,
)
from escort_robot.perception.box_ops import pairwise_iou, xyxy_to_cxcywh
from escort_robot.perception.dense_head import DenseOutput, DensePersonHead
from escort_robot.perception.yolos import YolosBackbone, YolosOutput, normalise_pixels
from escort_robot.training.common import autocast
from escort_robot.training.data import (
    MIN_HEIGHT_FRACTION,
    MIN_VISIBLE_FRACTION,
    FrameBatch,
    FrameDataset,
    load_batch,
)


@dataclass
class PersonTable:
    """M labelled people in F frames. Per person: the parts of its person vector."""

    tokens: torch.Tensor  # [M, d] box-pooled patch tokens (not normalised), fp16
    colour: torch.Tensor  # [M, 3 * bins^3] unit-norm colour descriptor, fp16
    boxes: torch.Tensor  # [M, 4] xyxy normalised
    frame: torch.Tensor  # [M] long, index into the per-frame fields
    identity: torch.Tensor  # [M] long
    is_escortee: torch.Tensor  # [M] bool
    visible_fraction: torch.Tensor  # [M]
    # Per frame:
    sequence: torch.Tensor  # [F] long, which sequence the frame belongs to
    time_index: torch.Tensor  # [F] long, frame number within its sequence
    action: torch.Tensor  # [F] long
    gap_m: torch.Tensor  # [F]
    # Extras beyond person_vectors (an experiment for the action head; None: not taken):
    halves: torch.Tensor | None = None  # [M, 2, d] tokens pooled over upper / lower half
    scene: torch.Tensor | None = None  # [F, d] mean of all patch tokens (camera motion)
    # Per frame, the robot's forward speed (m/s; NaN: unknown). Read from the labels, not
    # cached: see with_ego_speed.
    ego_speed: torch.Tensor | None = None
    # [M, 4] the trained detector's box matched to each labelled person (IoU >= 0.5,
    # NaN: missed); None: not taken. An action head trained on these sees the boxes the
    # robot will see (a detector's boxes are narrower and shorter than labels up close).
    detected_boxes: torch.Tensor | None = None

    @property
    def num_frames(self) -> int:
        return int(self.sequence.shape[0])

    def vectors(
        self,
        spec: PersonFeatureSpec,
        rows: torch.Tensor | None = None,
        detected: bool = False,
    ) -> torch.Tensor:
        """[M', d_person] person vectors of the given rows, in ``person_vectors``' layout.
        ``detected``: the geometry part from the detector's boxes (rows it found only)."""
        sel = slice(None) if rows is None else rows
        parts = []
        if spec.use_tokens:
            parts.append(F.normalize(self.tokens[sel].float(), dim=-1) * spec.token_weight)
        if spec.use_colour:
            parts.append(self.colour[sel].float() * spec.colour_weight)
        if spec.use_geometry:
            boxes = self.boxes
            if detected:
                if self.detected_boxes is None:
                    raise ValueError("this person table has no detector boxes (extract with one)")
                boxes = self.detected_boxes
            geometry = xyxy_to_cxcywh(boxes[sel].float())
            if not bool(torch.isfinite(geometry).all()):
                raise ValueError("rows without a detected box asked for their detected geometry")
            parts.append(geometry)
        if spec.use_ego:
            parts.append(self._ego(rows)[:, None])
        return torch.cat(parts, dim=-1)

    def _ego(self, rows: torch.Tensor | None) -> torch.Tensor:
        if self.ego_speed is None or self.ego_speed.shape[0] != self.num_frames:
            raise ValueError("the ego feature needs the robot's speed per frame (with_ego_speed)")
        frames = self.frame if rows is None else self.frame[rows]
        ego = self.ego_speed[frames].float()
        if not bool(torch.isfinite(ego).all()):
            raise ValueError(
                "the ego feature needs the robot's speed in every frame; this dataset's "
                "labels leave it out for some (robot: null)"
            )
        return ego

    def with_ego_speed(self, speeds: Sequence[float]) -> PersonTable:
        """This table with the robot's speed per frame (one per frame, in frame order)."""
        ego = torch.tensor(list(speeds), dtype=torch.float32)
        if ego.shape[0] != self.num_frames:
            raise ValueError(f"{ego.shape[0]} ego speeds for a table of {self.num_frames} frames")
        return replace(self, ego_speed=ego)

    def extra_vectors(self, extras: Sequence[str], rows: torch.Tensor) -> torch.Tensor:
        """[M', k] unit-norm extras ("halves", "scene") of the rows, concatenated."""
        parts = []
        for name in extras:
            if name == "halves" and self.halves is not None:
                parts.append(F.normalize(self.halves[rows].float(), dim=-1).flatten(1))
            elif name == "scene" and self.scene is not None:
                parts.append(F.normalize(self.scene[self.frame[rows]].float(), dim=-1))
            else:
                raise ValueError(f"feature {name!r} is not in this person table")
        return torch.cat(parts, dim=-1) if parts else torch.zeros(rows.numel(), 0)

    def seen(self) -> torch.Tensor:
        """[M] bool: people a detector is asked to find (the AP metric's non-ignored)."""
        height = self.boxes[:, 3] - self.boxes[:, 1]
        return (self.visible_fraction >= MIN_VISIBLE_FRACTION) & (height >= MIN_HEIGHT_FRACTION)

    def save(self, path: Path) -> None:
        torch.save({f.name: getattr(self, f.name) for f in fields(self)}, path)

    @classmethod
    def load(cls, path: Path) -> PersonTable:
        data = torch.load(path, map_location="cpu", weights_only=True)
        return cls(**{f.name: data.get(f.name) for f in fields(cls)})


@torch.no_grad()
def extract_people(
    backbone: YolosBackbone | None,
    dataset: FrameDataset,
    indices: Sequence[int],
    frame_keys: Sequence[tuple[int, int]],
    size_hw: tuple[int, int],
    spec: PersonFeatureSpec,
    precision: str = "fp32",
    batch_size: int = 16,
    show_progress: bool = False,
    extras: bool = False,
    dense_head: DensePersonHead | None = None,
    min_score: float = 0.3,
) -> PersonTable:
    """Person-vector parts of every labelled person in ``dataset[indices]``.

    ``frame_keys[k]`` is (sequence, time index) of ``indices[k]``. ``backbone`` None
    leaves the token part zero (colour-only runs need no network). ``extras`` also keeps
    the half-box tokens and the per-frame scene token. ``dense_head`` (with ``backbone``)
    also records the detector's box matched to each person (``detected_boxes``).
    """
    parts: dict[str, list[torch.Tensor]] = {
        k: [] for k in ("tokens", "colour", "boxes", "frame", "identity", "esc", "vis")
    }
    halves: list[torch.Tensor] = []
    scene: list[torch.Tensor] = []
    detected: list[torch.Tensor] = []
    per_frame: dict[str, list[torch.Tensor]] = {"action": [], "gap": []}
    device = torch.device("cpu")
    if backbone is not None:
        backbone.eval()
        device = next(backbone.parameters()).device
    hidden = backbone.spec.hidden_size if backbone is not None else 1
    starts = range(0, len(indices), batch_size)
    if show_progress:
        from tqdm import tqdm

        starts = tqdm(starts, desc="person vectors", unit="batch", mininterval=5.0)
    for start in starts:
        chunk = list(indices[start : start + batch_size])
        batch = load_batch(dataset, chunk, size_hw)
        boxes, batch_index = _flat_boxes(batch)
        if backbone is not None:
            with autocast(device, precision):
                out = backbone(normalise_pixels(batch.images.to(device)))
            b_dev, i_dev = boxes.to(device), batch_index.to(device)
            if boxes.shape[0]:
                tokens = pool_box_tokens(out, b_dev, i_dev).float()
            else:
                tokens = torch.zeros(0, hidden, device=device)
            if extras:
                h = _halves(out, b_dev, i_dev) if boxes.shape[0] else tokens.new_zeros(0, 2, hidden)
                halves.append(h.cpu().half())
                scene.append(out.patch_tokens.float().mean((1, 2)).cpu().half())
            if dense_head is not None:
                with autocast(device, precision):
                    dense = dense_head(out.patch_tokens, out.fine_features)
                found = dense_head.decode(
                    DenseOutput(
                        dense.heat_logits.float(), dense.ltrb_cells.float(), dense.stride_px
                    ),
                    size_hw,
                    min_score=min_score,
                )
                detected.append(_matched_boxes(batch.boxes, [f.boxes_xyxy.cpu() for f in found]))
        else:
            tokens = torch.zeros(boxes.shape[0], hidden)
        colour = colour_descriptor(
            batch.images, boxes, batch_index, spec.colour_samples_hw, spec.colour_bins
        )
        parts["tokens"].append(tokens.cpu().half())
        parts["colour"].append(colour.half())
        parts["boxes"].append(boxes)
        parts["frame"].append(batch_index + start)
        parts["identity"].append(torch.cat(batch.identities))
        parts["esc"].append(torch.cat(batch.is_escortee))
        parts["vis"].append(torch.cat(batch.visible_fraction))
        per_frame["action"].append(batch.actions)
        per_frame["gap"].append(batch.gap_m)
    keys = torch.as_tensor(list(frame_keys), dtype=torch.long).reshape(-1, 2)
    return PersonTable(
        tokens=torch.cat(parts["tokens"]) if parts["tokens"] else torch.zeros(0, hidden).half(),
        colour=torch.cat(parts["colour"]) if parts["colour"] else torch.zeros(0, 1).half(),
        boxes=_cat(parts["boxes"], (0, 4)),
        frame=_cat(parts["frame"], (0,)).long(),
        identity=_cat(parts["identity"], (0,)).long(),
        is_escortee=_cat(parts["esc"], (0,)).bool(),
        visible_fraction=_cat(parts["vis"], (0,)),
        sequence=keys[:, 0],
        time_index=keys[:, 1],
        action=_cat(per_frame["action"], (0,)).long(),
        gap_m=_cat(per_frame["gap"], (0,)),
        halves=torch.cat(halves) if halves else None,
        scene=torch.cat(scene) if scene else None,
        detected_boxes=torch.cat(detected) if detected else None,
    )


def _matched_boxes(
    truths: Sequence[torch.Tensor], found: Sequence[torch.Tensor], min_iou: float = 0.5
) -> torch.Tensor:
    """[sum N_i, 4] per labelled box, the detection overlapping it most (NaN: none >= min_iou)."""
    out = []
    for gt, det in zip(truths, found, strict=True):
        matched = torch.full((gt.shape[0], 4), float("nan"))
        if gt.shape[0] and det.shape[0]:
            iou = pairwise_iou(gt.float(), det.float())[0]  # [N, K]
            best, index = iou.max(dim=1)
            hit = best >= min_iou
            matched[hit] = det[index[hit]].float()
        out.append(matched)
    return torch.cat(out) if out else torch.zeros(0, 4)


def _halves(out: YolosOutput, boxes: torch.Tensor, batch_index: torch.Tensor) -> torch.Tensor:
    """[N, 2, d] tokens pooled over the upper and the lower half of each box."""
    mid = 0.5 * (boxes[:, 1] + boxes[:, 3])
    upper = torch.stack((boxes[:, 0], boxes[:, 1], boxes[:, 2], mid), dim=-1)
    lower = torch.stack((boxes[:, 0], mid, boxes[:, 2], boxes[:, 3]), dim=-1)
    return torch.stack(
        [pool_box_tokens(out, b, batch_index, (4, 4)).float() for b in (upper, lower)], dim=1
    )


def _cat(items: list[torch.Tensor], empty_shape: tuple[int, ...]) -> torch.Tensor:
    return torch.cat(items) if items else torch.zeros(empty_shape)


def _flat_boxes(batch: FrameBatch) -> tuple[torch.Tensor, torch.Tensor]:
    """All boxes of a batch [N, 4] and the frame each is in [N]."""
    index = [torch.full((b.shape[0],), i, dtype=torch.long) for i, b in enumerate(batch.boxes)]
    return torch.cat(batch.boxes), torch.cat(index)
