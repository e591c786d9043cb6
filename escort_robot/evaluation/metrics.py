"""Metrics the training code does not already have (AP50, ReID precision, the
confusion matrix and VOC all-point AP itself live in ``escort_robot.training.metrics``
and are used from there).

- :func:`class_average_precision`: the paper's per-frame mAP of the action output --
  each class ranked by its probability over all scored frames, VOC all-point AP, mean
  over the classes that occur;
- :func:`joint_precision`: a frame is right when the right person *and* the right
  action were reported (or "absent" when the escortee is out of view);
- :func:`inference_time_s`: the paper's inference-time equation;
- :func:`truth_index`: which ground-truth person a reported box is.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from escort_robot.perception.box_ops import pairwise_iou
from escort_robot.training.metrics import all_point_ap
from escort_robot.types import ACTION_NAMES

MATCH_IOU = 0.5  # a reported box is a ground-truth person from this IoU


def truth_index(
    box_xyxy: torch.Tensor, truth_xyxy: torch.Tensor, min_iou: float = MATCH_IOU
) -> int:
    """Index of the ground-truth box [M, 4] that the box [4] is (best IoU >= min_iou), or
    -1 when it is nobody (a false detection: never the escortee)."""
    if truth_xyxy.numel() == 0:
        return -1
    iou, _ = pairwise_iou(box_xyxy.reshape(1, 4).float(), truth_xyxy.float())
    best = int(iou[0].argmax())
    return best if float(iou[0, best]) >= min_iou else -1


def _ranking_ap(scores: np.ndarray, positive: np.ndarray) -> float:
    """VOC all-point AP of ranking ``scores`` [F] against ``positive`` [F] (NaN: none)."""
    order = np.argsort(-scores, kind="stable")
    hits = positive[order].astype(np.float64)
    n_pos = hits.sum()
    if n_pos == 0:
        return float("nan")
    tp = np.cumsum(hits)
    return all_point_ap(tp / n_pos, tp / np.arange(1, len(hits) + 1))


@dataclass(frozen=True)
class MapResult:
    per_class: dict[str, float]  # NaN for a class that never occurs
    mean: float  # over the classes that occur

    def as_dict(self) -> dict[str, object]:
        return {"map": self.mean, "ap": self.per_class}


def class_average_precision(
    probs: np.ndarray | Sequence[Sequence[float]],
    labels: np.ndarray | Sequence[int],
    class_names: tuple[str, ...] = ACTION_NAMES,
) -> MapResult:
    """probs [F, C] per frame, labels [F] -> AP of every class and their mean."""
    p = np.asarray(probs, dtype=np.float64).reshape(-1, len(class_names))
    y = np.asarray(labels, dtype=np.int64).reshape(-1)
    if p.shape[0] != y.shape[0]:
        raise ValueError(f"{p.shape[0]} probability rows for {y.shape[0]} labels")
    per_class = {name: _ranking_ap(p[:, c], y == c) for c, name in enumerate(class_names)}
    present = [v for v in per_class.values() if not np.isnan(v)]
    return MapResult(per_class=per_class, mean=float(np.mean(present)) if present else 0.0)


@dataclass(frozen=True)
class JointFrame:
    chosen: int | None  # ground-truth index of the reported subject (-1: nobody), None: absent
    escortee: int | None  # ground-truth index of the escortee, None: not in view
    predicted_action: int | None  # argmax of the reported probabilities (None: none reported)
    action: int  # the true action


def joint_precision(frames: Sequence[JointFrame]) -> dict[str, float | int]:
    """Right person and right action; "absent" when the escortee is out of view."""
    if not frames:
        return {"joint_precision": 0.0, "joint_frames": 0}
    correct = 0
    for f in frames:
        if f.escortee is None:
            correct += f.chosen is None
        else:
            correct += f.chosen == f.escortee and f.predicted_action == f.action
    return {"joint_precision": correct / len(frames), "joint_frames": len(frames)}


def inference_time_s(t_r_s: float, t_a_s: float, window: int = 60, fps: float = 30.0) -> float:
    """The paper's Eq. (inference time), as printed:

        t_i = alpha * [(w - 1) * t_r] - t_f + t_r + t_a,   alpha = 0 if t_r > t_f else 1,

    t_r the re-identification time per frame, t_a the action time per window, t_f = 1/fps.
    As written, the (w - 1) frames of the window are charged only when re-identification
    keeps up with the camera (alpha = 1); docs/evaluation.md discusses it.
    """
    if window < 1 or fps <= 0:
        raise ValueError(f"window {window} must be >= 1 and fps {fps} > 0")
    t_f = 1.0 / fps
    alpha = 0.0 if t_r_s > t_f else 1.0
    return alpha * ((window - 1) * t_r_s) - t_f + t_r_s + t_a_s
