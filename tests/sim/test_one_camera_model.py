"""The sim and the tracker see through one camera: the pixels the sim renders a person
at are the pixels the tracker ranges back to that person, with the field-of-view
intrinsics and with calibrated ones (robot.camera fx_px / fy_px / cx_px / cy_px)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from escort_robot.camera_model import Intrinsics, PinholeCamera
from escort_robot.config import CameraMount
from escort_robot.config_load import load_config
from escort_robot.sim.closed_loop import mount_camera
from escort_robot.tracking.geometry import RearCamera
from escort_robot.types import BoxPx
from escort_robot.world.dataset_format import CameraRecord

DERIVED: dict[str, float] = {}
CALIBRATED = {"fx_px": 700.0, "fy_px": 690.0, "cx_px": 600.0, "cy_px": 380.0}
MOUNTS = {"derived": DERIVED, "calibrated": CALIBRATED}


def _mount(intrinsics: dict[str, float]) -> CameraMount:
    return CameraMount(width_px=1280, height_px=720, **intrinsics)


def _sim_box(cam: PinholeCamera, x_m: float, y_m: float, height_m: float) -> BoxPx:
    """The ideal box of a person at (x, y): head and feet rows, centred on the
    mid-height point's column, 0.47 m wide at its depth (as RearCamera.project_person)."""
    uv, depth = cam.project_points(
        np.array([[x_m, y_m, height_m], [x_m, y_m, 0.0], [x_m, y_m, 0.5 * height_m]])
    )
    half_w = 0.5 * cam.fx_px * 0.47 / depth[2]
    return BoxPx(uv[2, 0] - half_w, uv[0, 1], uv[2, 0] + half_w, uv[1, 1])


@pytest.mark.parametrize("kind", MOUNTS)
def test_a_person_the_sim_projects_is_ranged_back_to_where_they_stand(kind: str) -> None:
    mount = _mount(MOUNTS[kind])
    sim_cam = PinholeCamera.from_mount(mount)
    tracker_cam = RearCamera.from_mount(mount)
    rng = np.random.default_rng(3)
    for _ in range(50):
        x, y = -rng.uniform(3.0, 7.0), rng.uniform(-1.0, 1.0)
        box = _sim_box(sim_cam, x, y, 1.7)
        gx, gy, _ = tracker_cam.ground_position_from_box(box, 1.7)
        assert (gx, gy) == pytest.approx((x, y), abs=1e-6)


@pytest.mark.parametrize("kind", MOUNTS)
def test_sim_and_tracker_project_every_point_to_the_same_pixel(kind: str) -> None:
    mount = _mount(MOUNTS[kind])
    sim_cam = PinholeCamera.from_mount(mount)
    tracker_cam = RearCamera.from_mount(mount)
    rng = np.random.default_rng(4)
    points = np.column_stack(
        [-rng.uniform(1.0, 8.0, 40), rng.uniform(-2.0, 2.0, 40), rng.uniform(0.0, 2.0, 40)]
    )
    uv, _ = sim_cam.project_points(points)
    for p, (u, v) in zip(points, uv, strict=True):
        assert tracker_cam.project_point(*p) == pytest.approx((u, v), abs=1e-9)
    # The floor point under a pixel, through the sim's inverse, is the same point.
    for p in points:
        u, v = tracker_cam.project_point(p[0], p[1], 0.0)
        assert sim_cam.ground_point_from_pixel(u, v) == pytest.approx((p[0], p[1]), abs=1e-9)


@pytest.mark.parametrize("kind", MOUNTS)
def test_the_sim_renders_a_calibrated_camera_at_its_own_size(kind: str) -> None:
    """The closed loop renders at 640x360 and scales the boxes up to the mount's pixels:
    a calibrated principal point and focal length scale with the image."""
    cfg = load_config(overrides={"robot": {"camera": MOUNTS[kind]}})
    camera = mount_camera(cfg)
    render = camera.scaled(640, 360)
    tracker_cam = RearCamera.from_mount(cfg.robot.camera)
    points = np.array([[-3.0, 0.6, 1.7], [-5.0, -1.0, 0.0], [-2.0, 0.0, 0.85]])
    uv, _ = render.project_points(points)
    for p, (u, v) in zip(points, uv, strict=True):
        assert tracker_cam.project_point(*p) == pytest.approx((2.0 * u, 2.0 * v), abs=1e-9)


def test_field_of_view_intrinsics_are_unchanged() -> None:
    """Where the two models agreed (no calibration), the numbers are the old ones."""
    cam = PinholeCamera.from_mount(_mount(DERIVED))
    assert cam == PinholeCamera()  # the sim's default camera is the default mount
    fx = 640.0 / math.tan(math.radians(45.0))
    assert (cam.fx_px, cam.fy_px, cam.cx_px, cam.cy_px) == (fx, fx, 640.0, 360.0)
    tracker_cam = RearCamera.from_mount(_mount(DERIVED))
    assert (tracker_cam.fx_px, tracker_cam.cx_px, tracker_cam.cy_px) == (fx, 640.0, 360.0)


def test_a_dataset_keeps_its_calibrated_camera() -> None:
    cam = PinholeCamera.from_mount(_mount(CALIBRATED)).scaled(640, 360)
    assert cam.calibration == Intrinsics(350.0, 345.0, 300.0, 190.0)
    assert CameraRecord.of(cam).to_camera() == cam
    derived = PinholeCamera().scaled(320, 192)
    assert CameraRecord.of(derived).to_camera() == derived


def test_bad_calibration_is_refused() -> None:
    with pytest.raises(ValueError, match="fx_px"):
        PinholeCamera(calibration=Intrinsics(fx_px=-1.0))
    with pytest.raises(ValueError, match="cx_px"):
        PinholeCamera(calibration=Intrinsics(cx_px=math.nan))
