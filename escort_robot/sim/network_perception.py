"""`sim --perception network`: the EscortE pipeline on the rendered frames.

The reference is captured on the first frame where the escortee is visible, from
their ground-truth box (the operator pointing at the escortee at START). Boxes come
back in render pixels and are scaled to the robot camera's pixel frame, which the
tracker's intrinsics describe. Each detection is matched to the frame's labels by box
overlap only to *score* the run (identity switches); perception never sees labels
after enrolment.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from escort_robot.perception.pipeline import EscortPerception
from escort_robot.sim.labels import FrameLabels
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

        def identify(d: PersonDetection) -> PersonDetection:
            best = max(visible, key=lambda p: _iou(d.box, p.box), default=None)  # type: ignore[arg-type]
            identity = None
            if best is not None and best.box is not None and _iou(d.box, best.box) >= 0.3:
                identity = best.identity
            return PersonDetection(_scaled(d.box, scale), d.score, d.reid_distance, identity)

        people = tuple(identify(d) for d in obs.people)
        subject = identify(obs.subject) if obs.subject is not None else None
        return Observation(
            stamp_s=obs.stamp_s,
            frame_index=obs.frame_index,
            subject=subject,
            people=people,
            subject_distance_m=obs.subject_distance_m,
            action_probs=obs.action_probs,
            latency_s=obs.latency_s,
        )
