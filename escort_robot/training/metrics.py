"""Evaluation numbers: person-detection AP50, ReID precision, action precision.

AP50 is PASCAL VOC's (2010+) all-point interpolated average precision over the whole
evaluation set: detections of every image are ranked by score together; a detection is
a true positive when its best-overlapping ground-truth box has IoU >= 0.5 and was not
already taken by a higher-scored detection. Ground truth flagged ``ignore`` (VOC's
"difficult": people too hidden or too small to ask for) neither rewards nor punishes a
detection that lands on it, and does not count among the positives.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from escort_robot.perception.box_ops import pairwise_iou
from escort_robot.types import ACTION_NAMES


@dataclass
class ImageDetections:
    boxes_xyxy: torch.Tensor  # [N, 4], any consistent unit (pixels or normalised)
    scores: torch.Tensor  # [N]


@dataclass
class ImageTruth:
    boxes_xyxy: torch.Tensor  # [M, 4], same unit as the detections
    ignore: torch.Tensor | None = None  # [M] bool; None: nothing ignored


@dataclass
class ApResult:
    ap: float
    num_positives: int
    num_detections: int
    recall: np.ndarray = field(repr=False)  # [K] after each ranked detection
    precision: np.ndarray = field(repr=False)

    @property
    def max_recall(self) -> float:
        return float(self.recall[-1]) if self.recall.size else 0.0


def average_precision(
    detections: Sequence[ImageDetections],
    truths: Sequence[ImageTruth],
    iou_threshold: float = 0.5,
) -> ApResult:
    """VOC all-point AP over a dataset (see the module docstring)."""
    if len(detections) != len(truths):
        raise ValueError(f"{len(detections)} detection lists for {len(truths)} images")
    records: list[tuple[float, int, int]] = []  # (score, image, detection index)
    ious: list[torch.Tensor] = []
    n_pos = 0
    for i, (det, gt) in enumerate(zip(detections, truths, strict=True)):
        ignore = _ignore_mask(gt)
        n_pos += int((~ignore).sum())
        if det.boxes_xyxy.numel() and gt.boxes_xyxy.numel():
            iou, _ = pairwise_iou(det.boxes_xyxy.float(), gt.boxes_xyxy.float())  # [N, M]
        else:
            iou = torch.zeros(det.boxes_xyxy.shape[0], gt.boxes_xyxy.shape[0])
        ious.append(iou)
        records.extend((float(s), i, j) for j, s in enumerate(det.scores.tolist()))
    records.sort(key=lambda r: -r[0])  # stable: ties keep image order
    taken = [torch.zeros(gt.boxes_xyxy.shape[0], dtype=torch.bool) for gt in truths]
    tp = np.zeros(len(records))
    fp = np.zeros(len(records))
    for k, (_, i, j) in enumerate(records):
        iou = ious[i]
        if iou.shape[1] == 0:
            fp[k] = 1
            continue
        best = int(iou[j].argmax())
        if float(iou[j, best]) < iou_threshold:
            fp[k] = 1
        elif bool(_ignore_mask(truths[i])[best]):
            continue  # on an ignored person: neither kind
        elif not bool(taken[i][best]):
            tp[k] = 1
            taken[i][best] = True
        else:
            fp[k] = 1  # a duplicate
    counted = (tp + fp) > 0
    tp, fp = np.cumsum(tp[counted]), np.cumsum(fp[counted])
    recall = tp / max(n_pos, 1)
    precision = tp / np.maximum(tp + fp, 1e-12)
    return ApResult(
        ap=all_point_ap(recall, precision) if n_pos else 0.0,
        num_positives=n_pos,
        num_detections=int(counted.sum()),
        recall=recall,
        precision=precision,
    )


def _ignore_mask(gt: ImageTruth) -> torch.Tensor:
    if gt.ignore is None:
        return torch.zeros(gt.boxes_xyxy.shape[0], dtype=torch.bool)
    return gt.ignore.to(torch.bool)


def all_point_ap(recall: np.ndarray, precision: np.ndarray) -> float:
    """VOC (2010+) all-point AP: the area under the precision envelope
    p(r) = max_{r' >= r} precision(r') of a ranking's [K] recall and precision after
    each ranked item. The one implementation: detection AP50 here, the per-frame action
    mAP in :mod:`escort_robot.evaluation.metrics`."""
    r = np.concatenate(([0.0], recall, [1.0]))
    p = np.concatenate(([0.0], precision, [0.0]))
    p = np.maximum.accumulate(p[::-1])[::-1]
    steps = np.nonzero(r[1:] != r[:-1])[0]
    return float(np.sum((r[steps + 1] - r[steps]) * p[steps + 1]))


# --- re-identification ------------------------------------------------------------------------


@dataclass(frozen=True)
class ReidFrame:
    """One evaluated frame: the subject the matcher chose and the truth."""

    chosen: int | None  # index into the frame's people, None: "absent"
    escortee: int | None  # index of the escortee among them, None: not visible


@dataclass
class ReidResult:
    precision: float  # fraction of frames decided correctly (the paper's ReID "precision")
    frames: int
    present_frames: int  # frames where the escortee was visible
    correct_present: int  # ... and was the one chosen
    correct_absent: int  # frames without the escortee where "absent" was said
    wrong_person: int  # someone else chosen
    missed: int  # escortee visible, "absent" said


def reid_precision(frames: Sequence[ReidFrame]) -> ReidResult:
    """Correct when the chosen person is the escortee, or when "absent" is said and the
    escortee is not visible."""
    present = [f for f in frames if f.escortee is not None]
    absent = [f for f in frames if f.escortee is None]
    correct_present = sum(f.chosen == f.escortee for f in present)
    correct_absent = sum(f.chosen is None for f in absent)
    wrong = sum(f.chosen is not None and f.chosen != f.escortee for f in frames)
    missed = sum(f.chosen is None for f in present)
    total = len(frames)
    return ReidResult(
        precision=(correct_present + correct_absent) / total if total else 0.0,
        frames=total,
        present_frames=len(present),
        correct_present=correct_present,
        correct_absent=correct_absent,
        wrong_person=wrong,
        missed=missed,
    )


# --- actions ----------------------------------------------------------------------------------


@dataclass
class ClassificationResult:
    confusion: np.ndarray  # [C, C], rows = truth, columns = prediction
    class_names: tuple[str, ...]

    @property
    def per_class_precision(self) -> dict[str, float]:
        predicted = self.confusion.sum(0)
        return {
            name: float(self.confusion[c, c] / predicted[c]) if predicted[c] else float("nan")
            for c, name in enumerate(self.class_names)
        }

    @property
    def per_class_recall(self) -> dict[str, float]:
        actual = self.confusion.sum(1)
        return {
            name: float(self.confusion[c, c] / actual[c]) if actual[c] else float("nan")
            for c, name in enumerate(self.class_names)
        }

    @property
    def mean_precision(self) -> float:
        """Mean over the classes that were predicted at least once or occur."""
        values = [v for v in self.per_class_precision.values() if not np.isnan(v)]
        return float(np.mean(values)) if values else 0.0

    @property
    def accuracy(self) -> float:
        total = self.confusion.sum()
        return float(np.trace(self.confusion) / total) if total else 0.0

    def as_dict(self) -> dict[str, object]:
        return {
            "accuracy": self.accuracy,
            "mean_precision": self.mean_precision,
            "precision": self.per_class_precision,
            "recall": self.per_class_recall,
            "confusion": self.confusion.tolist(),
        }


def action_precision(
    predicted: Sequence[int] | torch.Tensor,
    truth: Sequence[int] | torch.Tensor,
    class_names: tuple[str, ...] = ACTION_NAMES,
) -> ClassificationResult:
    """Confusion matrix and per-class precision of window classifications."""
    pred = np.asarray(torch.as_tensor(predicted).tolist(), dtype=np.int64).reshape(-1)
    true = np.asarray(torch.as_tensor(truth).tolist(), dtype=np.int64).reshape(-1)
    if pred.shape != true.shape:
        raise ValueError(f"{pred.size} predictions for {true.size} labels")
    n = len(class_names)
    if pred.size and (pred.min() < 0 or pred.max() >= n or true.min() < 0 or true.max() >= n):
        raise ValueError(f"class indices must be in [0, {n})")
    confusion = np.zeros((n, n), dtype=np.int64)
    np.add.at(confusion, (true, pred), 1)
    return ClassificationResult(confusion=confusion, class_names=class_names)
