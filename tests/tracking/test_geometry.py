"""Rear-camera geometry: boxes <-> floor positions, including boxes cut by the border."""

from __future__ import annotations

import math
from typing import Any

import pytest

from escort_robot.config import CameraMount
from escort_robot.tracking.geometry import GeometryError, RearCamera
from escort_robot.types import BoxPx

HEIGHT_M = 1.7


def camera(pitch_deg: float = 10.0, **kw: Any) -> RearCamera:
    return RearCamera.from_mount(CameraMount(pitch_deg=pitch_deg, **kw))


def test_intrinsics_from_fov_and_overrides() -> None:
    cam = camera(hfov_deg=90.0)
    assert cam.fx_px == pytest.approx(640.0)  # half-width 640 px subtends 45°
    assert (cam.cx_px, cam.cy_px) == (640.0, 360.0)
    cam2 = RearCamera.from_mount(CameraMount(fx_px=900.0, cx_px=600.0, cy_px=350.0))
    assert (cam2.fx_px, cam2.fy_px, cam2.cx_px, cam2.cy_px) == (900.0, 900.0, 600.0, 350.0)


@pytest.mark.parametrize("pitch_deg", [0.0, 10.0, 20.0])
@pytest.mark.parametrize("gap_m", [1.0, 1.5, 2.0, 3.0, 5.0, 8.0])
@pytest.mark.parametrize("side", [-1.0, 0.0, 1.0])
def test_round_trip_through_the_image(pitch_deg: float, gap_m: float, side: float) -> None:
    cam = camera(pitch_deg)
    y_m = side * min(0.1 * gap_m, 0.6)  # keep the person inside the 90° view
    x_m = -math.sqrt(gap_m**2 - y_m**2)
    box = cam.clip(cam.project_person(x_m, y_m, HEIGHT_M))
    assert box is not None
    x2, y2, sigma = cam.ground_position_from_box(box, HEIGHT_M)
    # Close people are cut at head and feet; their range comes from the width: looser.
    tol = 0.03 if gap_m >= 2.0 else 0.06
    assert math.hypot(x2 - x_m, y2 - y_m) < tol * gap_m
    assert 0.0 < sigma < 0.5 * gap_m


@pytest.mark.parametrize("gap_m", [1.0, 1.5, 2.0, 3.0, 5.0])
def test_a_box_of_the_near_side_is_ranged_to_the_centre(gap_m: float) -> None:
    cam, near = camera(), 0.19
    x_m, y_m = -math.sqrt(gap_m**2 - 0.09), 0.3
    box = cam.clip(cam.project_person(x_m, y_m, HEIGHT_M, near_side_m=near))
    assert box is not None
    x2, y2, _ = cam.ground_position_from_box(box, HEIGHT_M, near_side_m=near)
    tol = 0.03 if gap_m >= 2.0 else 0.06
    assert math.hypot(x2 - x_m, y2 - y_m) < tol * gap_m
    x0, y0, _ = cam.ground_position_from_box(box, HEIGHT_M)  # without: the near side
    assert math.hypot(x0, y0) == pytest.approx(math.hypot(x2, y2) - near, abs=0.02)


def test_close_person_cut_at_both_ends_uses_width() -> None:
    cam = camera()
    box = cam.project_person(-1.2, 0.0, HEIGHT_M)
    clipped = cam.clip(box)
    assert clipped is not None and clipped.y1_px == 0.0 and clipped.y2_px == cam.height_px
    assert cam.range_from_box(clipped, HEIGHT_M).method == "width"


def test_head_cut_uses_the_feet_and_is_unaffected_by_the_assumed_height() -> None:
    cam = camera(pitch_deg=30.0)  # tilted well down: a tall person's head leaves the image
    box = cam.clip(cam.project_person(-2.5, 0.3, 1.95))
    assert box is not None and box.y1_px == 0.0
    est = cam.range_from_box(box, HEIGHT_M)
    assert est.method == "floor"
    x, y, _ = cam.ground_position_from_box(box, HEIGHT_M)
    assert math.hypot(x + 2.5, y - 0.3) < 0.05


def test_feet_cut_uses_the_head_row() -> None:
    cam = camera(pitch_deg=-10.0)  # tilted up: the feet of a near person leave the image
    box = cam.clip(cam.project_person(-2.0, 0.0, HEIGHT_M))
    assert box is not None and box.y2_px == cam.height_px and box.y1_px > 0.0
    assert cam.range_from_box(box, HEIGHT_M).method == "head"
    x, y, _ = cam.ground_position_from_box(box, HEIGHT_M)
    assert math.hypot(x + 2.0, y) < 0.05


def test_side_cut_box_keeps_the_bearing() -> None:
    cam = camera()
    x_m, y_m = -3.0, 2.9  # at the edge of the 90° view: partly out on the image's right
    full = cam.project_person(x_m, y_m, HEIGHT_M)
    box = cam.clip(full)
    assert box is not None and box.x2_px == cam.width_px and full.x2_px > cam.width_px
    x, y, _ = cam.ground_position_from_box(box, HEIGHT_M)
    naive_y = (box.centre_x_px - cam.cx_px) / cam.fx_px * (cam.offset_x_m - x)
    assert abs(y - y_m) < 0.05
    assert abs(y - y_m) < abs(naive_y - y_m)  # the correction does better than the centre


def test_right_of_image_is_robot_left() -> None:
    cam = camera()
    box = cam.project_person(-3.0, 0.5, HEIGHT_M)  # +y: the robot's left
    assert box.centre_x_px > cam.cx_px


def test_shorter_person_biases_less_than_height_alone() -> None:
    cam = camera()
    box = cam.project_person(-4.0, 0.0, 1.5)  # a 1.5 m person, 1.7 m assumed
    x, _, _ = cam.ground_position_from_box(box, HEIGHT_M)
    height_only = HEIGHT_M / 1.5 * (4.0 + cam.offset_x_m)  # range the height alone gives
    assert abs(x + 4.0) < abs(height_only - (4.0 + cam.offset_x_m))


@pytest.mark.parametrize("gap_m", [1.0, 2.5, 6.0])
def test_position_from_distance_is_the_base_centre_distance(gap_m: float) -> None:
    cam = camera()
    x_m, y_m = -gap_m * math.cos(0.2), gap_m * math.sin(0.2)
    box = cam.project_person(x_m, y_m, HEIGHT_M)
    x, y = cam.position_from_distance(box, gap_m)
    assert math.hypot(x, y) == pytest.approx(gap_m, abs=1e-9)
    assert math.hypot(x - x_m, y - y_m) < 1e-6


def test_unusable_boxes_raise_a_clear_error() -> None:
    cam = camera()
    with pytest.raises(GeometryError, match="non-finite"):
        cam.ground_position_from_box(BoxPx(0.0, math.nan, 10.0, 20.0), HEIGHT_M)
    with pytest.raises(GeometryError, match="empty"):
        cam.ground_position_from_box(BoxPx(10.0, 10.0, 10.0, 20.0), HEIGHT_M)
    with pytest.raises(GeometryError, match="both sides"):
        cam.ground_position_from_box(BoxPx(0.0, 0.0, 1280.0, 720.0), HEIGHT_M)
    with pytest.raises(GeometryError, match="behind the camera"):
        cam.project_person(1.0, 0.0, HEIGHT_M)
    with pytest.raises(GeometryError, match="distance_m"):
        cam.position_from_distance(BoxPx(600.0, 100.0, 680.0, 400.0), -1.0)


def test_jittered_edge_near_the_border_still_counts_as_cut() -> None:
    cam = camera()
    box = cam.clip(cam.project_person(-1.5, 0.3, HEIGHT_M))  # cut at head and feet
    assert box is not None
    jittered = BoxPx(box.x1_px, box.y1_px + 3.0, box.x2_px, box.y2_px - 3.0)  # detector jitter
    assert cam.range_from_box(jittered, HEIGHT_M).method == "width"
    x, y, _ = cam.ground_position_from_box(jittered, HEIGHT_M)
    assert math.hypot(x + 1.5, y - 0.3) < 0.05


def test_a_close_person_beside_the_view_gets_a_loose_far_bound_not_none() -> None:
    """Cut at top, bottom and a side (close behind, half beside the frame): the visible
    width bounds the depth from above; a loose measurement lets the tracker re-find them."""
    cam = camera()
    x_m, y_m = -1.3, 0.9
    box = cam.clip(cam.project_person(x_m, y_m, HEIGHT_M))
    assert box is not None and box.x2_px == 1280.0 and box.y1_px == 0.0
    rng = cam.range_from_box(box, HEIGHT_M)
    assert rng.method == "width-cut"
    _, y, sigma = cam.ground_position_from_box(box, HEIGHT_M)
    true_depth = cam.offset_x_m - x_m
    assert true_depth - 0.05 < rng.depth_m < 2.0 * true_depth
    assert sigma >= 0.5 * rng.depth_m - 1e-9
    assert y > 0.3  # on the side it is cut at
