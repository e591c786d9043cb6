"""The rear pinhole camera: intrinsics, projection, and its inverse on the floor."""

from __future__ import annotations

import math

import numpy as np
import pytest

from escort_robot.world.camera import PinholeCamera


def test_intrinsics_follow_the_field_of_view() -> None:
    cam = PinholeCamera(1280, 720, hfov_deg=90.0)
    assert cam.fx_px == pytest.approx(640.0) and cam.fy_px == pytest.approx(640.0)
    assert (cam.cx_px, cam.cy_px) == (640.0, 360.0)
    small = cam.scaled(320, 180)
    assert small.fx_px == pytest.approx(160.0) and small.hfov_deg == cam.hfov_deg


def test_the_camera_looks_back_and_down() -> None:
    cam = PinholeCamera(640, 360, pitch_deg=10.0, height_m=1.1, offset_x_m=-0.25)
    p = math.radians(10.0)
    # A point on the optical axis, 3 m out from the lens, lands on the image centre.
    on_axis = np.array([[-0.25 - 3 * math.cos(p), 0.0, 1.1 - 3 * math.sin(p)]])
    uv, depth = cam.project_points(on_axis)
    assert uv[0] == pytest.approx([320.0, 180.0]) and depth[0] == pytest.approx(3.0)
    # The robot's left (+y) is the image's right; up is up.
    uv, _ = cam.project_points(np.array([[-3.0, 0.5, 1.1], [-3.0, 0.0, 1.6]]))
    assert uv[0, 0] > 320.0 and uv[1, 1] < uv[0, 1]
    # Points in front of the robot are behind the camera.
    uv, depth = cam.project_points(np.array([[2.0, 0.0, 1.0]]))
    assert depth[0] < 0 and np.isnan(uv).all()


@pytest.mark.parametrize(("x", "y"), [(-1.5, 0.0), (-3.0, 0.8), (-6.0, -2.0)])
def test_ground_point_inverts_projection(x: float, y: float) -> None:
    cam = PinholeCamera(640, 360)
    uv, _ = cam.project_points(np.array([[x, y, 0.0]]))
    gx, gy = cam.ground_point_from_pixel(*uv[0])
    assert (gx, gy) == pytest.approx((x, y), abs=1e-9)


def test_no_floor_above_the_horizon() -> None:
    cam = PinholeCamera(640, 360)
    with pytest.raises(ValueError, match="horizon"):
        cam.ground_point_from_pixel(320.0, cam.horizon_v_px - 1.0)


def test_bad_cameras_are_rejected() -> None:
    with pytest.raises(ValueError, match="hfov_deg"):
        PinholeCamera(hfov_deg=200.0)
    with pytest.raises(ValueError, match="size"):
        PinholeCamera(4, 4)
