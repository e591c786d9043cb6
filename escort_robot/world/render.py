"""Render the robot's rear-camera view of the world, with exact labels.

One frame, back to front:

1. floor and ceiling: perspective warps of tiled textures (mip level per row band),
   times the floor light map; rows past FLOOR_MAX_DEPTH_M fade to the venue's haze;
2. walls, shop fronts and pillars, far to near (painter's algorithm), as palette
   indices into ``wall_buf`` (uint16);
3. people, far to near, into ``person_buf``; after each person, the walls and pillars
   in front of them are drawn into ``person_buf`` as zeros, so a wall hides whoever
   stands behind it and nobody else;
4. contact shadows darken the floor under everyone's feet;
5. palette -> colours, people over walls over floor; vignette, motion blur, noise.

Labels come from the same index buffers as the pixels: a person's visible box bounds
the pixels that show their palette entries, so an occluded escortee is occluded in the
labels exactly as in the image.
"""

from __future__ import annotations

import math
from typing import Protocol

import cv2
import numpy as np

from escort_robot.types import BoxPx
from escort_robot.world.camera import PinholeCamera
from escort_robot.world.labels import FrameLabels, PersonLabel, action_for
from escort_robot.world.palette import SHIFT, Palette
from escort_robot.world.people import PersonState
from escort_robot.world.render_people import N_COLOURS, Op, PersonDraw, build_people
from escort_robot.world.render_scene import WallScene
from escort_robot.world.render_textures import (
    LIGHT_UNIT,
    LIGHTMAP_RES_M,
    PeriodicTexture,
    ceiling_texture,
    floor_lightmap,
    floor_texture,
)
from escort_robot.world.venue import Venue


class WorldView(Protocol):
    """What the renderer reads from a world (world.world.World is one)."""

    @property
    def t_s(self) -> float: ...

    @property
    def people(self) -> tuple[PersonState, ...]: ...

    @property
    def escortee(self) -> PersonState: ...


FLOOR_MAX_DEPTH_M = 28.0
EXPOSURE_S = 1.0 / 60.0  # for motion blur
NOISE_SIGMA = 3.0  # sensor noise, grey levels


class Renderer:
    """Draws one venue through one camera; keeps no per-frame state (so it can be shared).

    ``noise`` adds sensor noise (a window of a fixed noise bank chosen by ``rng``);
    ``blur`` adds lens softness and motion blur from the robot's speed and yaw rate.
    The textures, light map and wall geometry are built once, here.
    """

    def __init__(
        self, camera: PinholeCamera, venue: Venue, noise: bool = True, blur: bool = True
    ) -> None:
        self.camera = camera
        self.venue = venue
        self.noise = noise
        self.blur = blur
        self._floor = floor_texture(venue.style)
        self._ceiling = ceiling_texture(venue.style)
        self._light = floor_lightmap(venue)
        self._scene = WallScene(venue)
        self._fog = np.asarray(venue.style.fog_bgr, float)
        self._floor_bands, self._floor_v0 = _row_bands(camera, self._floor, 0.0, FLOOR_MAX_DEPTH_M)
        self._ceiling_bands, self._ceiling_v1 = _row_bands(
            camera, self._ceiling, venue.ceiling_height_m, FLOOR_MAX_DEPTH_M
        )
        w, h = camera.width_px, camera.height_px
        # A fixed bank of sensor noise; each frame takes a random window of it (cheap).
        bank_rng = np.random.default_rng(np.random.SeedSequence([w, h, 0x401]))
        bank = bank_rng.normal(0.0, NOISE_SIGMA, size=(h + 32, w + 32, 3))
        self._noise_pos = np.clip(bank, 0, 255).astype(np.uint8)
        self._noise_neg = np.clip(-bank, 0, 255).astype(np.uint8)
        yy, xx = np.mgrid[0:h, 0:w]
        r2 = ((xx - w / 2) / (w / 2)) ** 2 + ((yy - h / 2) / (h / 2)) ** 2
        self._vignette = np.repeat((255 * (1.0 - 0.12 * r2))[..., None], 3, axis=2).astype(np.uint8)

    def render(
        self,
        world: WorldView,
        robot_pose: tuple[float, float, float],
        robot_speed_mps: float,
        rng: np.random.Generator,
        robot_yaw_rate_radps: float = 0.0,
    ) -> tuple[np.ndarray, FrameLabels]:
        """The camera image ([H, W, 3] uint8 BGR) and its labels for the world as it is now."""
        cam = self.camera
        w, h = cam.width_px, cam.height_px
        rot, trans = cam.world_to_cam(robot_pose)
        rx, ry, yaw = robot_pose
        cam_xy = (rx + cam.offset_x_m * math.cos(yaw), ry + cam.offset_x_m * math.sin(yaw))
        gain = self.venue.light_at(*cam_xy)
        img = self._background(robot_pose, cam_xy, gain)
        palette = Palette()
        wall_buf = np.zeros((h, w), np.uint16)
        occluders = self._scene.draw(wall_buf, palette, cam, rot, trans, cam_xy, self._fog * gain)
        people = world.people
        lights = self.venue.light_at(
            np.array([p.x_m for p in people]), np.array([p.y_m for p in people])
        )
        draws = build_people(people, cam, rot, trans, cam_xy, lights, self._fog * gain, palette)
        draws.sort(key=lambda d: -d.depth_m)
        person_buf = np.zeros((h, w), np.uint16)
        unoccluded = [0] * len(draws)
        for k, d in enumerate(draws):
            for op in d.ops:
                _draw(person_buf, op)
            unoccluded[k] = _count(person_buf, d)
            for j in occluders.hiding(d.bbox_px, d.xy).tolist():
                cv2.fillConvexPoly(person_buf, occluders.polys[j], 0, cv2.LINE_8, SHIFT)
        _contact_shadows(img, cam, rot, trans, [people[d.index] for d in draws])
        img = self._composite(img, wall_buf, person_buf, palette)
        img = self._post(img, robot_speed_mps, robot_yaw_rate_radps, rng)
        labels = self._labels(world, people, draws, unoccluded, person_buf, robot_pose)
        return img, labels

    # Stages -----------------------------------------------------------------------------
    def _background(
        self, pose: tuple[float, float, float], cam_xy: tuple[float, float], gain: np.ndarray
    ) -> np.ndarray:
        cam = self.camera
        w, h = cam.width_px, cam.height_px
        img = np.empty((h, w, 3), np.uint8)
        img[:] = np.clip(self._fog * gain, 0, 255).astype(np.uint8)
        v0 = self._floor_v0
        if v0 < h:
            hw = cam.plane_homography(pose, 0.0)
            _warp_bands(img, self._floor, self._floor_bands, hw, cam_xy)
            x0, y0 = self.venue.origin_xy_m
            a = np.array([[LIGHTMAP_RES_M, 0, x0], [0, LIGHTMAP_RES_M, y0], [0, 0, 1.0]])
            m = _dst_shift(v0) @ hw @ a
            light = cv2.warpPerspective(
                self._light, m, (w, h - v0), flags=cv2.INTER_LINEAR, borderValue=(90, 90, 90)
            )
            cv2.multiply(img[v0:], light, dst=img[v0:], scale=1.0 / LIGHT_UNIT)
        if self._ceiling_v1 > 0:
            hc = cam.plane_homography(pose, self.venue.ceiling_height_m)
            _warp_bands(img, self._ceiling, self._ceiling_bands, hc, cam_xy)
            top = img[: self._ceiling_v1]
            cv2.multiply(top, (*(0.95 * gain).tolist(), 0.0), dst=top)
        return img

    def _composite(
        self, img: np.ndarray, wall_buf: np.ndarray, person_buf: np.ndarray, palette: Palette
    ) -> np.ndarray:
        people = np.greater(person_buf, 0).view(np.uint8)
        cv2.copyTo(person_buf, people, wall_buf)  # wall_buf becomes the merged index image
        colours = np.take(palette.to_array(), wall_buf, axis=0)
        cv2.copyTo(colours, np.greater(wall_buf, 0).view(np.uint8), img)
        return img

    def _post(
        self, img: np.ndarray, speed: float, yaw_rate: float, rng: np.random.Generator
    ) -> np.ndarray:
        cam = self.camera
        img = cv2.multiply(img, self._vignette, scale=1.0 / 255.0)
        if self.blur:
            # Motion during the exposure: yaw smears sideways; driving, mostly up-down
            # for the near floor and people (a rough stand-in for the radial blur).
            kx = 1 + round(EXPOSURE_S * abs(yaw_rate) * cam.fx_px)
            ky = 1 + round(EXPOSURE_S * abs(speed) * cam.fy_px / 3.0)
            img = cv2.GaussianBlur(img, (3, 3), 0.55)  # lens softness: no razor edges
            if kx > 1 or ky > 1:
                img = cv2.blur(img, (kx, ky))
        if self.noise:
            h, w = img.shape[:2]
            ox, oy = (int(v) for v in rng.integers(0, 32, size=2))
            px, py = (int(v) for v in rng.integers(0, 32, size=2))
            cv2.add(img, self._noise_pos[oy : oy + h, ox : ox + w], dst=img)
            cv2.subtract(img, self._noise_neg[py : py + h, px : px + w], dst=img)
        return img

    def _labels(
        self,
        world: WorldView,
        people: tuple[PersonState, ...],
        draws: list[PersonDraw],
        unoccluded: list[int],
        person_buf: np.ndarray,
        robot_pose: tuple[float, float, float],
    ) -> FrameLabels:
        rx, ry, _ = robot_pose
        w, h = self.camera.width_px, self.camera.height_px
        labels: list[PersonLabel] = []
        drawn: list[PersonDraw] = []  # the draw of each label
        escortee_label = None
        for k, d in enumerate(draws):
            p = people[d.index]
            x0, y0, x1, y1 = d.bbox_px
            full = BoxPx(x0, y0, x1, y1)
            box, visible = _visible_box(person_buf, d)
            area = max((x1 - x0) * (y1 - y0), 1e-9)
            inside = max(0.0, min(x1, w) - max(x0, 0)) * max(0.0, min(y1, h) - max(y0, 0))
            clip = inside / area
            total = unoccluded[k] / clip if clip > 0 and unoccluded[k] > 0 else 0.0
            fraction = min(1.0, visible / total) if total > 0 else 0.0
            if total <= 0 and inside <= 0:
                continue
            label = PersonLabel(
                identity=p.identity,
                box=box,
                visible_fraction=fraction,
                distance_m=math.hypot(p.x_m - rx, p.y_m - ry),
                is_escortee=p.is_escortee,
                full_box=full,
            )
            labels.append(label)
            drawn.append(d)
            if p.is_escortee:
                escortee_label = label
        e = world.escortee
        gap = math.hypot(e.x_m - rx, e.y_m - ry)
        if escortee_label is None:
            escortee_label = PersonLabel(e.identity, None, 0.0, gap, True, None)
        order = sorted(range(len(labels)), key=lambda i: labels[i].distance_m)
        # Who each pixel shows: palette entries -> 1 + the person's place in `people`.
        top = max((d.pal_first + N_COLOURS for d in draws), default=0)  # past every entry
        lut = np.zeros(top + 1, np.uint16)
        for slot, i in enumerate(order):
            first = drawn[i].pal_first
            lut[first : first + N_COLOURS] = slot + 1
        return FrameLabels(
            stamp_s=world.t_s,
            action=action_for(gap, e.speed_mps),
            gap_m=gap,
            escortee=escortee_label,
            people=tuple(labels[i] for i in order),
            escortee_speed_mps=e.speed_mps,
            owners=lut[person_buf],
        )


# Helpers ----------------------------------------------------------------------------------
def _row_bands(
    cam: PinholeCamera, tex: PeriodicTexture, plane_z_m: float, max_depth_m: float
) -> tuple[list[tuple[int, int, int]], int]:
    """Row bands (v0, v1, mip level) where the plane z = plane_z_m is within max_depth_m.

    For a camera with pitch but no roll, every image row meets a horizontal plane at
    one depth, so the visible extent and the texel footprint depend on the row only.
    Returns the bands and, for the floor, the first floor row (for the ceiling, the
    row after the last ceiling row).
    """
    rot_t = cam.R_robot_to_cam.T
    dz = plane_z_m - cam.height_m
    depths = np.full(cam.height_px + 1, np.inf)
    for v in range(cam.height_px + 1):
        ray = rot_t @ np.array([0.0, (v + 0.5 - cam.cy_px) / cam.fy_px, 1.0])
        if ray[2] * dz > 1e-9:
            depths[v] = dz / ray[2]  # camera-axis depth, since the ray's z_cam is 1
    ok = depths[:-1] <= max_depth_m
    rows = np.flatnonzero(ok)
    if not len(rows):
        return [], cam.height_px if plane_z_m == 0.0 else 0
    footprint_h = depths / cam.fx_px
    with np.errstate(invalid="ignore"):
        footprint_v = np.abs(np.diff(depths)) * np.sqrt(
            1 + (cam.height_m / np.maximum(depths[:-1], 1e-6)) ** 2
        )
    fp = np.sqrt(footprint_h[:-1] * np.nan_to_num(footprint_v, nan=1e9, posinf=1e9))
    level = np.clip(
        np.floor(np.log2(np.maximum(fp / tex.res_m, 1e-9)) + 0.4), 0, len(tex.levels) - 1
    )
    bands: list[tuple[int, int, int]] = []
    start = int(rows[0])
    for v in range(int(rows[0]) + 1, int(rows[-1]) + 2):
        if v > rows[-1] or level[v] != level[start]:
            bands.append((start, v, int(level[start])))
            start = v
    edge = int(rows[0]) if plane_z_m == 0.0 else int(rows[-1]) + 1
    return bands, edge


def _dst_shift(v0: int) -> np.ndarray:
    # Continuous pixel coordinates -> OpenCV's (centre at integer), rows from v0.
    return np.array([[1.0, 0.0, -0.5], [0.0, 1.0, -0.5 - v0], [0.0, 0.0, 1.0]])


def _warp_bands(
    img: np.ndarray,
    tex: PeriodicTexture,
    bands: list[tuple[int, int, int]],
    plane_h: np.ndarray,
    cam_xy: tuple[float, float],
) -> None:
    ox, oy = tex.origin_near(*cam_xy)
    w = img.shape[1]
    for v0, v1, level in bands:
        res = tex.res_m * (1 << level)
        a = np.array([[res, 0.0, ox + 0.5 * res], [0.0, res, oy + 0.5 * res], [0.0, 0.0, 1.0]])
        m = _dst_shift(v0) @ plane_h @ a
        img[v0:v1] = cv2.warpPerspective(tex.levels[level], m, (w, v1 - v0), flags=cv2.INTER_LINEAR)


def _contact_shadows(
    img: np.ndarray,
    cam: PinholeCamera,
    rot: np.ndarray,
    trans: np.ndarray,
    people: list[PersonState],
) -> None:
    """Darken the floor under each person's feet (drawn on the floor, so walls and
    people drawn later cover it exactly as they cover the floor)."""
    if not people:
        return
    h, w = img.shape[:2]
    r_m = np.array([0.3 * p.appearance.height_m / 1.7 for p in people])
    centre = np.array([[p.x_m, p.y_m, 0.0] for p in people]) @ rot.T + trans  # [n, 3]
    z = np.maximum(centre[:, 2], 0.3)
    u = cam.fx_px * centre[:, 0] / z + cam.cx_px
    v = cam.fy_px * centre[:, 1] / z + cam.cy_px
    # On the floor, a radius r across the view is fx r / z wide; along it, foreshortened.
    ax = cam.fx_px * r_m / z
    ay = 0.7 * cam.fy_px * r_m * cam.height_m / (z * z)
    for ui, vi, axi, ayi in zip(u.tolist(), v.tolist(), ax.tolist(), ay.tolist(), strict=True):
        x0, x1 = max(0, int(ui - axi) - 1), min(w, int(ui + axi) + 2)
        y0, y1 = max(0, int(vi - ayi) - 1), min(h, int(vi + ayi) + 2)
        if x1 <= x0 or y1 <= y0 or axi < 0.5:
            continue
        roi = img[y0:y1, x0:x1]
        shade = roi.copy()
        centre_px = (round((ui - 0.5 - x0) * 8), round((vi - 0.5 - y0) * 8))
        axes = (max(1, round(axi * 8)), max(1, round(ayi * 8)))
        cv2.ellipse(shade, centre_px, axes, 0.0, 0, 360, (0, 0, 0), -1, cv2.LINE_AA, SHIFT)
        cv2.addWeighted(roi, 0.68, shade, 0.32, 0.0, dst=roi)


def _draw(buf: np.ndarray, op: Op) -> None:
    kind = op[0]
    if kind == "P":
        cv2.fillConvexPoly(buf, op[1], op[2], cv2.LINE_8, SHIFT)
    elif kind == "F":
        cv2.fillPoly(buf, [op[1]], op[2], cv2.LINE_8, SHIFT)
    elif kind == "H":
        cv2.fillConvexPoly(buf, cv2.convexHull(op[1]), op[2], cv2.LINE_8, SHIFT)
    else:
        cv2.ellipse(buf, op[1], op[2], 0.0, op[4], op[5], op[3], -1, cv2.LINE_8, SHIFT)


def _crop(buf: np.ndarray, d: PersonDraw) -> tuple[np.ndarray, int, int]:
    h, w = buf.shape
    x0, y0, x1, y1 = d.bbox_px
    i0, j0 = max(0, math.floor(x0)), max(0, math.floor(y0))
    i1, j1 = min(w, math.ceil(x1) + 1), min(h, math.ceil(y1) + 1)
    return buf[j0:j1, i0:i1], i0, j0


def _mine(crop: np.ndarray, d: PersonDraw) -> np.ndarray:
    return (crop >= d.pal_first) & (crop < d.pal_first + N_COLOURS)


def _count(buf: np.ndarray, d: PersonDraw) -> int:
    crop, _, _ = _crop(buf, d)
    return int(np.count_nonzero(_mine(crop, d))) if crop.size else 0


def _visible_box(buf: np.ndarray, d: PersonDraw) -> tuple[BoxPx | None, int]:
    crop, i0, j0 = _crop(buf, d)
    if not crop.size:
        return None, 0
    mask = _mine(crop, d)
    n = int(np.count_nonzero(mask))
    if n == 0:
        return None, 0
    cols = np.flatnonzero(mask.any(axis=0))
    rows = np.flatnonzero(mask.any(axis=1))
    box = BoxPx(
        float(i0 + cols[0]), float(j0 + rows[0]), float(i0 + cols[-1] + 1), float(j0 + rows[-1] + 1)
    )
    return box, n
