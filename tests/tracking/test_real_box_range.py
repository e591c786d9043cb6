"""The tracker ranges the escortee by the real-image detector's box of them where it and
the kept box both show the feet (docs/tracking.md, "The real detector's box for range")."""

from __future__ import annotations

import math

import pytest
import torch

from escort_robot.config_load import load_config
from escort_robot.perception.real_detector import RealDetectorSpec, fuse_boxes
from escort_robot.tracking.calibration import BoxCalibration
from escort_robot.tracking.geometry import RearCamera
from escort_robot.tracking.tracker import SubjectTracker
from escort_robot.types import BoxPx, Observation, Odometry, PersonDetection

POSE = Odometry(stamp_s=0.0, x_m=0.0, y_m=0.0, yaw_rad=0.0, linear_mps=0.0, angular_radps=0.0)
CALIBRATED = BoxCalibration(0.05, 0.05, 0.47, "test")  # the dense head's boxes stop short


def _tracked_gap(box: BoxPx, real: BoxPx | None) -> float:
    cfg = load_config()
    tracker = SubjectTracker(
        cfg.tracking, cfg.robot.camera, cfg.control.max_perception_age_s, CALIBRATED
    )
    subject = PersonDetection(box=box, score=0.9, reid_distance=0.4, real_box=real)
    obs = Observation(stamp_s=0.0, frame_index=1, subject=subject, people=(subject,))
    tracker.observe(obs, POSE)
    return tracker.estimate(0.0, POSE).gap_m


def _boxes(gap_m: float, loose_px: float) -> tuple[BoxPx, BoxPx]:
    """(a dense-head box reaching ``loose_px`` below the feet, the real detector's tight
    box) of a person of the configured height ``gap_m`` behind the robot."""
    cfg = load_config()
    tight = RearCamera.from_mount(cfg.robot.camera)
    near = cfg.tracking.range_offset_m  # the box shows the near side
    real = tight.clip(tight.project_person(-gap_m, 0.0, cfg.tracking.person_height_m, near))
    assert real is not None
    dense = BoxPx(real.x1_px - 4, real.y1_px + 10, real.x2_px + 4, real.y2_px + loose_px)
    return dense, real


@pytest.mark.parametrize("gap_m", [2.5, 3.5, 4.5])
def test_a_loose_dense_box_is_ranged_by_the_real_detectors_box(gap_m: float) -> None:
    dense, real = _boxes(gap_m, loose_px=30.0)
    alone = _tracked_gap(dense, None)
    with_real = _tracked_gap(dense, real)
    assert alone < gap_m - 0.2  # feet read too low: the person seems near
    assert with_real == pytest.approx(gap_m, abs=0.1)


def test_a_box_cut_at_the_feet_is_ranged_as_the_kept_box_draws_it() -> None:
    cfg = load_config()
    dense, real = _boxes(3.0, loose_px=0.0)
    h = cfg.robot.camera.height_px
    cut = BoxPx(dense.x1_px, dense.y1_px, dense.x2_px, float(h))  # feet below the border
    assert _tracked_gap(cut, real) == _tracked_gap(cut, None)


def test_fusion_pairs_each_box_with_the_real_detectors_box_of_that_person() -> None:
    spec = RealDetectorSpec(merge_iou=0.5)
    real = torch.tensor([[0.10, 0.10, 0.30, 0.90], [0.51, 0.22, 0.61, 0.83]])
    dense = torch.tensor([[0.50, 0.20, 0.60, 0.80], [0.80, 0.30, 0.90, 0.70]])
    boxes, _, from_real, _, real_of = fuse_boxes(
        real, torch.tensor([0.9, 0.8]), dense, torch.tensor([0.95, 0.7]), spec, 0.3, 10, "dense"
    )
    rows = zip(boxes, from_real, real_of, strict=True)
    by_box = {tuple(b.tolist()): (bool(r), o) for b, r, o in rows}
    first_real = by_box[tuple(real[0].tolist())]
    assert first_real[0] and torch.equal(first_real[1], real[0])  # its own box
    dense_paired = by_box[tuple(dense[0].tolist())]
    assert torch.equal(dense_paired[1], real[1])  # the overlapping real box
    alone = by_box[tuple(dense[1].tolist())]
    assert all(math.isnan(float(v)) for v in alone[1])  # nobody the real detector found
    _, _, _, _, none = fuse_boxes(
        torch.zeros(0, 4), torch.zeros(0), dense, torch.tensor([0.95, 0.7]), spec, 0.3, 10
    )
    assert none.shape == (2, 4) and bool(torch.isnan(none).all())
