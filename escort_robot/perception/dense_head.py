"""Dense person head on the patch tokens: what learns from scratch here (DESIGN.md).

The patch grid (stride = patch size, 16 px) is upsampled once to stride 8; each cell
predicts a person-centre heatmap (CenterNet, penalty-reduced focal loss) and the
distances (left, top, right, bottom) from the cell centre to the person's box edges,
in cells (FCOS-style, trained with GIoU). Decoding reads each cell's box and keeps
either the local maxima of the heatmap (a 3x3 max-pool standing in for NMS, CenterNet's
way) or, with ``nms_iou`` > 0, every cell's box through greedy non-maximum suppression
at that IoU. At 8 px cells two people side by side in a crowd often have their centres
in neighbouring cells, and the max-pool then keeps only one of them: on 500 dev frames
of the synthetic world, 362 of the 534 people the peaks missed had a cell whose own box
fitted them (docs/training.md).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from escort_robot.perception.box_ops import elementwise_giou

# TTFNet's Gaussian: sigma = alpha * box side / 6 (elliptical, follows the box shape).
GAUSSIAN_ALPHA = 0.54
MIN_SIGMA_CELLS = 0.5
# Cells whose own box's Gaussian exceeds this get a box-regression target.
BOX_TARGET_MIN_HEAT = 0.1
# A person from this heat (or token probability) on, where the model does not say.
DEFAULT_PERSON_SCORE = 0.3


@dataclass(frozen=True)
class DenseHeadSpec:
    in_size: int = 192  # token width of the backbone
    channels: int = 64  # width of the head's convolutions
    patch_size: int = 16  # stride of the token grid, pixels
    upsample: int = 2  # 16 px -> 8 px cells
    prior_prob: float = 0.1  # initial heatmap probability (CenterNet's bias -2.19)
    # Channels of the backbone's stride-8 stem map joined to the upsampled tokens
    # (YolosSpec.fine_channels; 0: tokens only).
    fine_channels: int = 0
    # Decoding: 0 keeps the heatmap's 3x3 local maxima; in (0, 1) every cell's box goes
    # through non-maximum suppression at this IoU (decode_maps).
    nms_iou: float = 0.0
    # The heat from which a decoded box is a person at run time (the pipeline's
    # min_person_score unless the configuration sets one): part of the model, since
    # what a score means depends on the decoding.
    person_score: float = DEFAULT_PERSON_SCORE

    def __post_init__(self) -> None:
        for name in ("in_size", "channels", "patch_size", "upsample"):
            if getattr(self, name) < 1:
                raise ValueError(f"DenseHeadSpec.{name} = {getattr(self, name)}: must be >= 1")
        if self.fine_channels < 0:
            raise ValueError(f"DenseHeadSpec.fine_channels = {self.fine_channels}: must be >= 0")
        if self.fine_channels and self.patch_size // self.upsample != 8:
            raise ValueError(
                "DenseHeadSpec.fine_channels needs 8 px cells (patch_size / upsample = "
                f"{self.patch_size}/{self.upsample}): the stem's map has stride 8"
            )
        if self.patch_size % self.upsample:
            raise ValueError(
                f"DenseHeadSpec.upsample = {self.upsample}: must divide patch_size "
                f"= {self.patch_size}"
            )
        if not 0.0 <= self.nms_iou < 1.0:
            raise ValueError(
                f"DenseHeadSpec.nms_iou = {self.nms_iou}: must be in [0, 1) (0: 3x3 peaks)"
            )
        if not 0.0 < self.person_score < 1.0:
            raise ValueError(f"DenseHeadSpec.person_score = {self.person_score}: must be in (0, 1)")
        if not 0.0 < self.prior_prob < 1.0:
            raise ValueError(f"DenseHeadSpec.prior_prob = {self.prior_prob}: must be in (0, 1)")

    @property
    def stride_px(self) -> int:
        return self.patch_size // self.upsample


@dataclass
class DenseOutput:
    heat_logits: torch.Tensor  # [B, 1, H, W] person-centre logits
    ltrb_cells: torch.Tensor  # [B, 4, H, W] >= 0: distances to the box edges, in cells
    stride_px: int


@dataclass
class DenseDetections:
    """People found in one image."""

    boxes_xyxy: torch.Tensor  # [N, 4] normalised to the input size, clamped to [0, 1]
    scores: torch.Tensor  # [N] heatmap peak value, descending


@dataclass
class DenseTargets:
    heatmap: torch.Tensor  # [B, 1, H, W] in [0, 1]; exactly 1 at each person's centre cell
    boxes_px: torch.Tensor  # [B, 4, H, W] xyxy of the box a cell regresses (input pixels)
    ltrb_cells: torch.Tensor  # [B, 4, H, W] the same box as distances from the cell centre
    box_weight: torch.Tensor  # [B, H, W]; each person's cells sum to 1, others 0
    # [B, 1, H, W] bool: cells whose heat is neither a peak nor background (their centre
    # lies in a doubtful pseudo-label's box); None: no such cell
    ignore: torch.Tensor | None = None


class DensePersonHead(nn.Module):
    def __init__(self, spec: DenseHeadSpec | None = None) -> None:
        super().__init__()
        self.spec = spec = spec or DenseHeadSpec()
        c, u = spec.channels, spec.upsample
        self.upsample = nn.ConvTranspose2d(spec.in_size, c, kernel_size=u, stride=u)
        self.neck = nn.Conv2d(c + spec.fine_channels, c, 3, padding=1)
        self.heat = nn.Sequential(nn.Conv2d(c, c, 3, padding=1), nn.ReLU(), nn.Conv2d(c, 1, 1))
        self.box = nn.Sequential(nn.Conv2d(c, c, 3, padding=1), nn.ReLU(), nn.Conv2d(c, 4, 1))
        heat_out = self.heat[-1]
        box_out = self.box[-1]
        assert isinstance(heat_out, nn.Conv2d) and isinstance(box_out, nn.Conv2d)
        assert heat_out.bias is not None and box_out.bias is not None
        nn.init.constant_(heat_out.bias, -math.log((1 - spec.prior_prob) / spec.prior_prob))
        nn.init.constant_(box_out.bias, 2.0)  # softplus(2) ~ 2 cells: a small box to start

    def forward(self, patch_tokens: torch.Tensor, fine: torch.Tensor | None = None) -> DenseOutput:
        """patch_tokens [B, h, w, d] (YolosOutput.patch_tokens) -> maps at [B, *, u*h, u*w].

        ``fine`` is YolosOutput.fine_features, required when the head was built for it
        and ignored otherwise."""
        x = F.relu(self.upsample(patch_tokens.permute(0, 3, 1, 2)))  # [B, c, u*h, u*w]
        if self.spec.fine_channels:
            if fine is None or fine.shape[1] != self.spec.fine_channels:
                got = "none" if fine is None else f"{fine.shape[1]} channels"
                raise ValueError(
                    f"dense head expects the backbone's {self.spec.fine_channels}-channel "
                    f"stem map, got {got}: load it with the backbone it was trained with"
                )
            x = torch.cat((x, fine.to(x.dtype)), dim=1)
        x = F.relu(self.neck(x))
        return DenseOutput(
            heat_logits=self.heat(x),
            ltrb_cells=F.softplus(self.box(x)),
            stride_px=self.spec.stride_px,
        )

    def with_fine_channels(self, fine_channels: int) -> DensePersonHead:
        """A copy that also reads a stem map of ``fine_channels``; the new inputs start
        with zero weight, so the copy computes exactly what this head does at first."""
        if self.spec.fine_channels:
            raise ValueError(f"the head already reads {self.spec.fine_channels} stem channels")
        head = DensePersonHead(replace(self.spec, fine_channels=fine_channels))
        state = dict(self.state_dict())
        c = self.spec.channels
        neck = torch.zeros_like(head.neck.weight)
        neck[:, :c] = state["neck.weight"]
        state["neck.weight"] = neck
        head.load_state_dict(state, strict=True)
        return head

    def decode(
        self,
        out: DenseOutput,
        input_size_hw: tuple[int, int],
        min_score: float = 0.3,
        max_people: int = 50,
    ) -> list[DenseDetections]:
        return decode_maps(
            out.heat_logits.sigmoid(),
            out.ltrb_cells,
            input_size_hw,
            out.stride_px,
            min_score=min_score,
            max_people=max_people,
            nms_iou=self.spec.nms_iou,
        )


def cell_centres_px(map_hw: tuple[int, int], stride_px: int, device: torch.device) -> torch.Tensor:
    """[2, H, W] (x, y) pixel centre of every cell."""
    ys = (torch.arange(map_hw[0], device=device, dtype=torch.float32) + 0.5) * stride_px
    xs = (torch.arange(map_hw[1], device=device, dtype=torch.float32) + 0.5) * stride_px
    yy, xx = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack((xx, yy))


def ltrb_to_boxes_px(ltrb_cells: torch.Tensor, stride_px: int) -> torch.Tensor:
    """[B, 4, H, W] distances in cells -> [B, 4, H, W] xyxy in input pixels."""
    map_hw = (int(ltrb_cells.shape[-2]), int(ltrb_cells.shape[-1]))
    centres = cell_centres_px(map_hw, stride_px, ltrb_cells.device)  # [2, H, W]
    d = ltrb_cells * stride_px
    return torch.cat((centres - d[:, :2], centres + d[:, 2:]), dim=1)


def decode_maps(
    heat_prob: torch.Tensor,
    ltrb_cells: torch.Tensor,
    input_size_hw: tuple[int, int],
    stride_px: int,
    min_score: float = 0.3,
    max_people: int = 50,
    nms_iou: float = 0.0,
) -> list[DenseDetections]:
    """heat_prob [B, 1, H, W] -> per image boxes and scores, best first: the heatmap's
    3x3 local maxima, or with ``nms_iou`` > 0 every cell's box through NMS at that IoU
    (OpenCV's, over the NMS_MAX_CANDIDATES hottest cells)."""
    if nms_iou > 0.0:
        scores = heat_prob.flatten(1)  # [B, H*W]
        k = min(NMS_MAX_CANDIDATES, scores.shape[1])
    else:
        peaks = heat_prob == F.max_pool2d(heat_prob, 3, stride=1, padding=1)  # local maxima
        scores = torch.where(peaks, heat_prob, torch.zeros_like(heat_prob)).flatten(1)
        k = min(max_people, scores.shape[1])
    boxes = ltrb_to_boxes_px(ltrb_cells, stride_px).flatten(2)  # [B, 4, H*W]
    h_px, w_px = input_size_hw
    scale = boxes.new_tensor([w_px, h_px, w_px, h_px])
    top_scores, top_idx = scores.topk(k, dim=1)  # [B, k], descending
    result = []
    for b in range(heat_prob.shape[0]):
        keep = top_scores[b] >= min_score
        found = top_scores[b][keep]
        xyxy = (boxes[b][:, top_idx[b][keep]].T / scale).clamp(0.0, 1.0)  # [N, 4]
        if nms_iou > 0.0 and xyxy.shape[0]:
            order = _nms(xyxy * scale, found, min_score, nms_iou)[:max_people]
            xyxy, found = xyxy[order], found[order]
        result.append(DenseDetections(boxes_xyxy=xyxy, scores=found))
    return result


# Cells that may enter NMS per image, best first: bounds its cost (O(n^2)) at low scores.
NMS_MAX_CANDIDATES = 400


def _nms(
    boxes_px: torch.Tensor, scores: torch.Tensor, min_score: float, iou: float
) -> torch.Tensor:
    """Indices of the boxes [N, 4] (xyxy) greedy NMS keeps, best score first."""
    px = boxes_px.detach().cpu().double()
    xywh = torch.cat((px[:, :2], px[:, 2:] - px[:, :2]), dim=1).tolist()
    # (OpenCV's top_k would cut the candidates before suppression, not after.)
    kept = cv2.dnn.NMSBoxes(xywh, scores.tolist(), min_score, iou)
    order = torch.as_tensor(np.asarray(kept, dtype=np.int64).reshape(-1))
    return order[scores[order].argsort(descending=True, stable=True)]


def encode_targets(
    boxes_xyxy: Sequence[torch.Tensor],
    input_size_hw: tuple[int, int],
    map_hw: tuple[int, int],
    stride_px: int,
    ignore_xyxy: Sequence[torch.Tensor] | None = None,
) -> DenseTargets:
    """Training targets from each image's person boxes ([N_i, 4] xyxy, normalised).

    Each person puts an elliptical Gaussian on the heatmap, peaked (exactly 1) at the
    cell holding its centre; heat is the maximum over people. A cell regresses the
    box whose Gaussian is largest there, if the cell centre lies inside that box.
    ``ignore_xyxy`` ([K_i, 4] normalised, per image): cells whose centre lies in one of
    these boxes are left out of the heatmap loss, unless they are a person's peak.
    """
    h_cells, w_cells = map_hw
    device = boxes_xyxy[0].device if boxes_xyxy else torch.device("cpu")
    centres = cell_centres_px(map_hw, stride_px, device)  # [2, H, W]
    batch = len(boxes_xyxy)
    heat = torch.zeros(batch, 1, h_cells, w_cells, device=device)
    boxes_map = torch.zeros(batch, 4, h_cells, w_cells, device=device)
    weight = torch.zeros(batch, h_cells, w_cells, device=device)
    h_px, w_px = input_size_hw
    scale = torch.tensor([w_px, h_px, w_px, h_px], dtype=torch.float32, device=device)
    for b, boxes in enumerate(boxes_xyxy):
        if boxes.numel() == 0:
            continue
        px = boxes.to(device=device, dtype=torch.float32) * scale  # [N, 4]
        gauss = _gaussians(px, centres, stride_px, map_hw)  # [N, H, W]
        heat[b, 0] = gauss.max(0).values
        # [N, H, W]; the centre cell always regresses its box
        inside = _centres_inside(px, centres) | (gauss >= 1.0)
        owned = torch.where(inside, gauss, torch.zeros_like(gauss))
        best, owner = owned.max(0)  # [H, W]
        has_box = best > BOX_TARGET_MIN_HEAT
        boxes_map[b] = px[owner].permute(2, 0, 1)  # [4, H, W]
        # Each person's cells sum to one, so big people do not outweigh small ones.
        w = torch.where(has_box, best, torch.zeros_like(best))
        per_person = torch.zeros(px.shape[0], device=device).index_add_(
            0, owner.flatten(), w.flatten()
        )
        weight[b] = w / per_person[owner].clamp(min=1e-9)
    ltrb = torch.cat((centres - boxes_map[:, :2], boxes_map[:, 2:] - centres), 1) / stride_px
    ignore = None
    if ignore_xyxy is not None and any(k.numel() for k in ignore_xyxy):
        ignore = torch.zeros(batch, 1, h_cells, w_cells, dtype=torch.bool, device=device)
        for b, boxes in enumerate(ignore_xyxy):
            if boxes.numel() == 0:
                continue
            px = boxes.to(device=device, dtype=torch.float32).reshape(-1, 4) * scale
            ignore[b, 0] = _centres_inside(px, centres).any(0) & (heat[b, 0] < 1.0)
    return DenseTargets(
        heatmap=heat, boxes_px=boxes_map, ltrb_cells=ltrb, box_weight=weight, ignore=ignore
    )


def _centres_inside(px: torch.Tensor, centres: torch.Tensor) -> torch.Tensor:
    """[N, 4] xyxy px, [2, H, W] cell centres -> [N, H, W]: the cell's centre is in the box."""
    x, y = centres[0], centres[1]
    return (
        (x >= px[:, 0, None, None])
        & (x <= px[:, 2, None, None])
        & (y >= px[:, 1, None, None])
        & (y <= px[:, 3, None, None])
    )


def _gaussians(
    px: torch.Tensor, centres: torch.Tensor, stride_px: int, map_hw: tuple[int, int]
) -> torch.Tensor:
    """[N, 4] xyxy px -> [N, H, W] Gaussians centred on each box's centre cell."""
    cx = ((px[:, 0] + px[:, 2]) * 0.5 / stride_px).floor().clamp(0, map_hw[1] - 1)
    cy = ((px[:, 1] + px[:, 3]) * 0.5 / stride_px).floor().clamp(0, map_hw[0] - 1)
    sx = (GAUSSIAN_ALPHA * (px[:, 2] - px[:, 0]) / (6 * stride_px)).clamp(min=MIN_SIGMA_CELLS)
    sy = (GAUSSIAN_ALPHA * (px[:, 3] - px[:, 1]) / (6 * stride_px)).clamp(min=MIN_SIGMA_CELLS)
    gx = centres[0] / stride_px - 0.5  # [H, W] cell index along x
    gy = centres[1] / stride_px - 0.5
    dx = (gx[None] - cx[:, None, None]) / sx[:, None, None]
    dy = (gy[None] - cy[:, None, None]) / sy[:, None, None]
    return torch.exp(-0.5 * (dx * dx + dy * dy))


def focal_heatmap_loss(
    heat_logits: torch.Tensor,
    target: torch.Tensor,
    alpha: float = 2.0,
    beta: float = 4.0,
    ignore: torch.Tensor | None = None,
) -> torch.Tensor:
    """CenterNet's penalty-reduced focal loss, summed and divided by the number of peaks.

    pos (target == 1): -(1 - p)^alpha log p;  elsewhere: -(1 - y)^beta p^alpha log(1 - p);
    cells in ``ignore`` ([B, 1, H, W] bool) add nothing.
    """
    logits = heat_logits.float()
    p = logits.sigmoid()
    log_p = F.logsigmoid(logits)
    log_not_p = F.logsigmoid(-logits)
    pos = target >= 1.0
    pos_loss = -((1 - p) ** alpha) * log_p
    neg_loss = -((1 - target) ** beta) * (p**alpha) * log_not_p
    per_cell = torch.where(pos, pos_loss, neg_loss)
    if ignore is not None:
        per_cell = torch.where(ignore & ~pos, torch.zeros_like(per_cell), per_cell)
    return per_cell.sum() / pos.sum().clamp(min=1)


def giou_box_loss(ltrb_cells: torch.Tensor, targets: DenseTargets, stride_px: int) -> torch.Tensor:
    """Sum over cells of weight * (1 - GIoU), divided by the number of people."""
    pred = ltrb_to_boxes_px(ltrb_cells.float(), stride_px).permute(0, 2, 3, 1)  # [B, H, W, 4]
    gt = targets.boxes_px.permute(0, 2, 3, 1)
    w = targets.box_weight
    mask = w > 0
    if not bool(mask.any()):
        return ltrb_cells.sum() * 0.0  # keeps the graph: a batch without people
    giou = elementwise_giou(pred[mask], gt[mask])  # [M]
    return (w[mask] * (1 - giou)).sum() / w.sum().clamp(min=1.0)


@dataclass
class DenseLoss:
    total: torch.Tensor
    heatmap: torch.Tensor
    box: torch.Tensor


def dense_loss(
    out: DenseOutput, targets: DenseTargets, box_weight: float = 5.0, heat_weight: float = 1.0
) -> DenseLoss:
    """TTFNet's weighting: heatmap 1, GIoU 5."""
    heat = focal_heatmap_loss(out.heat_logits, targets.heatmap, ignore=targets.ignore)
    box = giou_box_loss(out.ltrb_cells, targets, out.stride_px)
    return DenseLoss(total=heat_weight * heat + box_weight * box, heatmap=heat, box=box)
