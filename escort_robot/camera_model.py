"""The rear camera: one pinhole model for the simulator's renderer and the tracker.

The sim renders through :class:`PinholeCamera`; the tracker's
:class:`~escort_robot.tracking.geometry.RearCamera` takes its intrinsics and mount from
the same object (``RearCamera.from_camera``), and both are built from a robot's
``robot.camera`` section with :meth:`PinholeCamera.from_mount`, so a calibrated
``fx_px`` / ``cx_px`` means the same pixels to both.

Frames. Robot frame: x forward, y left, z up, origin on the floor under the base centre
(escort_robot/types.py). The camera sits at (offset_x_m, 0, height_m) and looks along
-x, tilted down by ``pitch_deg``. Camera frame (OpenCV): X right, Y down, Z along the
optical axis. Looking back, image right is the robot's left (+y).

With c = cos(pitch), s = sin(pitch), the rows of R (robot -> camera) are

    X (right)   = ( 0, 1,  0)
    Y (down)    = ( s, 0, -c)
    Z (forward) = (-c, 0, -s)

and p_cam = R (p_robot - C), u = cx + fx X / Z, v = cy + fy Y / Z.

Intrinsics. Derived from the field of view unless calibrated (:class:`Intrinsics`):
fx = (W/2) / tan(hfov/2), fy = fx (square pixels), principal point at the image centre
(W/2, H/2). A calibrated value is given at width_px x height_px and scales with the
image in :meth:`PinholeCamera.scaled`; a derived one is derived again at the new size.

Pixels. Continuous image coordinates: pixel (i, j) covers [i, i+1) x [j, j+1), so the
image centre is (W/2, H/2) and a box (x1, y1, x2, y2) of the pixels i1..i2, j1..j2 is
(i1, j1, i2 + 1, j2 + 1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from escort_robot.config import CameraMount


@dataclass(frozen=True, slots=True)
class Intrinsics:
    """Calibrated intrinsics at the camera's own image size; None: derived (module
    docstring). The same optional keys as ``robot.camera`` (config.CameraMount)."""

    fx_px: float | None = None
    fy_px: float | None = None
    cx_px: float | None = None
    cy_px: float | None = None

    def __post_init__(self) -> None:
        for name in ("fx_px", "fy_px"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")
        for name in ("cx_px", "cy_px"):
            value = getattr(self, name)
            if value is not None and not math.isfinite(value):
                raise ValueError(f"{name} must be finite, got {value}")

    def scaled(self, sx: float, sy: float) -> Intrinsics:
        """The same lens on an image resized by (sx, sy)."""

        def by(value: float | None, s: float) -> float | None:
            return None if value is None else value * s

        return Intrinsics(
            by(self.fx_px, sx), by(self.fy_px, sy), by(self.cx_px, sx), by(self.cy_px, sy)
        )


@dataclass(frozen=True, slots=True)
class PinholeCamera:
    width_px: int = 1280
    height_px: int = 720
    hfov_deg: float = 90.0  # horizontal field of view (unless calibration gives fx_px)
    height_m: float = 1.1  # optical centre above the floor
    pitch_deg: float = 10.0  # downward tilt of the optical axis
    offset_x_m: float = -0.25  # optical centre along the robot's x (negative: behind centre)
    near_m: float = 0.05  # nothing closer than this along the axis is drawn
    calibration: Intrinsics = Intrinsics()  # calibrated intrinsics; none: from hfov_deg
    # The resolved intrinsics, computed once (the renderer and the tracker read them
    # per point): [fx, fy, cx, cy] in pixels.
    _k: tuple[float, float, float, float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.width_px < 8 or self.height_px < 8:
            raise ValueError(
                f"camera size must be at least 8x8, got {self.width_px}x{self.height_px}"
            )
        if not 10.0 <= self.hfov_deg < 179.0:  # what robot.camera allows
            raise ValueError(f"hfov_deg must be in [10, 179), got {self.hfov_deg}")
        if not 0.1 <= self.height_m <= 5.0:
            raise ValueError(f"height_m must be in [0.1, 5], got {self.height_m}")
        if not -60.0 <= self.pitch_deg <= 60.0:
            raise ValueError(f"pitch_deg must be in [-60, 60], got {self.pitch_deg}")
        if self.near_m <= 0:
            raise ValueError(f"near_m must be positive, got {self.near_m}")
        cal = self.calibration
        fx = cal.fx_px or 0.5 * self.width_px / math.tan(math.radians(self.hfov_deg) / 2)
        fy = cal.fy_px or fx  # square pixels unless calibrated
        cx = 0.5 * self.width_px if cal.cx_px is None else cal.cx_px
        cy = 0.5 * self.height_px if cal.cy_px is None else cal.cy_px
        object.__setattr__(self, "_k", (fx, fy, cx, cy))

    @classmethod
    def from_mount(cls, mount: CameraMount) -> PinholeCamera:
        """The camera a robot's ``robot.camera`` section describes."""
        return cls(
            width_px=mount.width_px,
            height_px=mount.height_px,
            hfov_deg=mount.hfov_deg,
            height_m=mount.height_m,
            pitch_deg=mount.pitch_deg,
            offset_x_m=mount.offset_x_m,
            calibration=Intrinsics(mount.fx_px, mount.fy_px, mount.cx_px, mount.cy_px),
        )

    # Intrinsics -----------------------------------------------------------------------
    @property
    def fx_px(self) -> float:
        return self._k[0]

    @property
    def fy_px(self) -> float:
        return self._k[1]

    @property
    def cx_px(self) -> float:
        return self._k[2]

    @property
    def cy_px(self) -> float:
        return self._k[3]

    @property
    def pitch_rad(self) -> float:
        return math.radians(self.pitch_deg)

    @property
    def vfov_deg(self) -> float:
        return math.degrees(2 * math.atan(0.5 * self.height_px / self.fy_px))

    @property
    def K(self) -> np.ndarray:
        """[3, 3] intrinsic matrix."""
        return np.array(
            [[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0.0, 0.0, 1.0]]
        )

    @property
    def horizon_v_px(self) -> float:
        """Image row of the horizon (points at infinity on the floor plane)."""
        return self.cy_px - self.fy_px * math.tan(math.radians(self.pitch_deg))

    def scaled(self, width_px: int, height_px: int) -> PinholeCamera:
        """The same camera rendered at another size (field of view and lens kept)."""
        sx, sy = width_px / self.width_px, height_px / self.height_px
        return replace(
            self,
            width_px=int(width_px),
            height_px=int(height_px),
            calibration=self.calibration.scaled(sx, sy),
        )

    # Extrinsics -----------------------------------------------------------------------
    @property
    def R_robot_to_cam(self) -> np.ndarray:
        p = math.radians(self.pitch_deg)
        c, s = math.cos(p), math.sin(p)
        return np.array([[0.0, 1.0, 0.0], [s, 0.0, -c], [-c, 0.0, -s]])

    @property
    def centre_robot(self) -> np.ndarray:
        return np.array([self.offset_x_m, 0.0, self.height_m])

    def world_to_cam(self, robot_pose: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
        """(R [3,3], t [3]) with p_cam = R p_world + t for a robot at (x_m, y_m, yaw_rad)."""
        x, y, yaw = robot_pose
        cy, sy = math.cos(yaw), math.sin(yaw)
        r_world_to_robot = np.array([[cy, sy, 0.0], [-sy, cy, 0.0], [0.0, 0.0, 1.0]])
        r = self.R_robot_to_cam @ r_world_to_robot
        t = -self.R_robot_to_cam @ (r_world_to_robot @ np.array([x, y, 0.0]) + self.centre_robot)
        return r, t

    def plane_homography(
        self, robot_pose: tuple[float, float, float], z_m: float = 0.0
    ) -> np.ndarray:
        """[3, 3] H mapping world (x, y, 1) on the horizontal plane z = z_m to pixels."""
        r, t = self.world_to_cam(robot_pose)
        m = np.column_stack([r[:, 0], r[:, 1], r[:, 2] * z_m + t])
        return self.K @ m

    # Projection -----------------------------------------------------------------------
    def project_points(self, points_robot_xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project robot-frame points [N, 3] to pixels.

        Returns (uv [N, 2], depth_m [N]); depth is along the optical axis, and points
        at or behind ``near_m`` get uv = NaN.
        """
        pts = np.asarray(points_robot_xyz, dtype=float).reshape(-1, 3)
        cam = (pts - self.centre_robot) @ self.R_robot_to_cam.T
        depth = cam[:, 2]
        ok = depth > self.near_m
        safe = np.where(ok, depth, 1.0)
        u = self.cx_px + self.fx_px * cam[:, 0] / safe
        v = self.cy_px + self.fy_px * cam[:, 1] / safe
        uv = np.stack([u, v], axis=1)
        uv[~ok] = np.nan
        return uv, depth

    def ground_point_from_pixel(self, u_px: float, v_px: float) -> tuple[float, float]:
        """Where the ray through pixel (u, v) meets the floor, as robot-frame (x_m, y_m).

        Raises ValueError for pixels at or above the horizon.
        """
        ray_cam = np.array(
            [(u_px - self.cx_px) / self.fx_px, (v_px - self.cy_px) / self.fy_px, 1.0]
        )
        ray = self.R_robot_to_cam.T @ ray_cam  # robot frame
        if ray[2] >= -1e-9:
            raise ValueError(f"pixel ({u_px:.1f}, {v_px:.1f}) is at or above the horizon")
        lam = -self.height_m / ray[2]
        c = self.centre_robot
        return float(c[0] + lam * ray[0]), float(c[1] + lam * ray[1])
