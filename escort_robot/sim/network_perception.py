"""`sim --perception network`: the EscortE pipeline on the rendered frames.

The reference is captured on the first frame where the escortee is visible, from
their ground-truth box (the operator pointing at the escortee at START). Boxes come
back in render pixels and are scaled to the robot camera's pixel frame, which the
tracker's intrinsics describe. Each detection is matched to the frame's labels by box
overlap only to *score* the run (identity switches); perception never sees labels
after enrolment. The matching is one-to-one and maximises the total overlap (Hungarian,
as CLEAR-MOT scoring does), pairs under IoU 0.3 left unmatched: where people overlap, a
detection is not given to a passer-by just because that box overlaps it a little more
when another detection covers the passer-by better.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

from escort_robot.perception.pipeline import EscortPerception
from escort_robot.sim.labels import FrameLabels, PersonLabel
from escort_robot.types import BoxPx, Observation, PersonDetection

CAMERA_WIDTH_PX = 1280.0  # robot camera frame the tracker works in (config default)


def _iou(a: BoxPx, b: BoxPx) -> float:
    ix = max(0.0, min(a.x2_px, b.x2_px) - max(a.x1_px, b.x1_px))
    iy = max(0.0, min(a.y2_px, b.y2_px) - max(a.y1_px, b.y1_px))
    inter = ix * iy
    union = a.width_px * a.height_px + b.width_px * b.height_px - inter
    return inter / union if union > 0 else 0.0


def _scaled(box: BoxPx, s: float) -> BoxPx:
    return BoxPx(box.x1_px * s, box.y1_px * s, box.x2_px * s, box.y2_px * s)


MIN_MATCH_IOU = 0.3


def match_identities(boxes: list[BoxPx], labelled: list[PersonLabel]) -> list[int | None]:
    """Per detected box, the identity of the labelled person assigned to it (or None)."""
    if not boxes or not labelled:
        return [None] * len(boxes)
    iou = np.array(
        [[_iou(b, p.box) if p.box is not None else 0.0 for p in labelled] for b in boxes]
    )
    rows, cols = linear_sum_assignment(-iou)
    out: list[int | None] = [None] * len(boxes)
    for r, c in zip(rows, cols, strict=True):
        if iou[r, c] >= MIN_MATCH_IOU:
            out[r] = labelled[c].identity
    return out


class NetworkFramePerception:
    def __init__(self, perception: EscortPerception, camera_width_px: float = CAMERA_WIDTH_PX):
        self.perception = perception
        self.camera_width_px = camera_width_px

    @classmethod
    def load(cls, model_dir: Path | str) -> NetworkFramePerception:
        return cls(EscortPerception.load(model_dir))

    def enrol(self, image_bgr: np.ndarray, labels: FrameLabels) -> bool:
        esc = labels.escortee
        if esc is None or esc.box is None:
            return False
        return bool(self.perception.enrol(image_bgr, esc.box))

    def observe_frame(
        self,
        image_bgr: np.ndarray,
        labels: FrameLabels,
        stamp_s: float,
        frame_index: int,
        ego_speed_mps: float = 0.0,
        predicted_box: BoxPx | None = None,
    ) -> Observation:
        scale = self.camera_width_px / image_bgr.shape[1]
        predicted = _scaled(predicted_box, 1.0 / scale) if predicted_box is not None else None
        obs = self.perception.process(
            image_bgr, stamp_s, frame_index, predicted_box=predicted, ego_speed_mps=ego_speed_mps
        )
        visible = [p for p in labels.people if p.box is not None]

        identities = match_identities([d.box for d in obs.people], visible)
        people = tuple(
            PersonDetection(_scaled(d.box, scale), d.score, d.reid_distance, identity)
            for d, identity in zip(obs.people, identities, strict=True)
        )
        subject = None
        if obs.subject is not None:
            subject = people[obs.people.index(obs.subject)]
        return Observation(
            stamp_s=obs.stamp_s,
            frame_index=obs.frame_index,
            subject=subject,
            people=people,
            subject_distance_m=obs.subject_distance_m,
            action_probs=obs.action_probs,
            latency_s=obs.latency_s,
        )
