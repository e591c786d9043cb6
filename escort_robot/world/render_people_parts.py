"""Skeletons of all people in view at once, as numpy arrays (one row per person).

``build_points`` returns [n, K, 3] world points (indices in ``P``) for n people; the
shapes drawn from their projections are in render_people_shapes. Gait and proportions:
see render_people.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from escort_robot.world.identity import BagKind
from escort_robot.world.people import PersonState

ANKLE_H = 0.044  # x H: ankle height above the floor
THIGH, SHIN = 0.245, 0.246  # x H
UPPER_ARM, FOREARM = 0.186, 0.146  # x H
HEAD_H, HEAD_W = 0.13, 0.09  # x H
SHOULDER_Z = 0.818  # x H
HAND_RADIUS_M = 0.045
# Shoes (x H / 1.7 m): from 0.065 m behind the ankle to TOE_FORWARD_M in front of it,
# the ankle being on the body axis when standing; soles on the floor.
HEEL_BACK_M, TOE_FORWARD_M = 0.065, 0.205


class P:
    """Indices into the point array."""

    HIP_L, KNEE_L, ANKLE_L, HIP_R, KNEE_R, ANKLE_R = 0, 1, 2, 3, 4, 5
    SH_L, ELB_L, WR_L, HAND_L, SH_R, ELB_R, WR_R, HAND_R = 6, 7, 8, 9, 10, 11, 12, 13
    HEAD_TOP, CHIN = 14, 15
    TORSO: ClassVar[list[int]] = [
        16,
        17,
        18,
        19,
        20,
        21,
    ]  # shoulder -, shoulder +, waist +, hip +, hip -, waist -
    TORSO_SHADE: ClassVar[list[int]] = [22, 17, 18, 19, 23, 24]
    PELVIS: ClassVar[list[int]] = [25, 26, 27, 28]
    SKIRT: ClassVar[list[int]] = [29, 30, 31, 32]
    NECK: ClassVar[list[int]] = [33, 34, 35, 36]
    SHOE_L, SHOE_R, BAG = 37, 45, 53  # 8 box corners each
    HAIR_PANEL: ClassVar[list[int]] = [61, 62, 63, 64]
    STRAP_L: ClassVar[list[int]] = [65, 66, 67]
    STRAP_R: ClassVar[list[int]] = [68, 69, 70]
    HANDLE: ClassVar[list[int]] = [71, 72, 73]
    PONY, BUN = 74, 75
    COUNT = 76


@dataclass(slots=True)
class Bodies:
    """Per-person arrays [n] describing n people as seen from the camera."""

    x: np.ndarray
    y: np.ndarray
    fx: np.ndarray  # forward unit vector
    fy: np.ndarray
    rx: np.ndarray  # billboard axis: horizontal, perpendicular to the view ray
    ry: np.ndarray
    cos_psi: np.ndarray  # |left . r|: 1 seen from the front or back
    sin_psi: np.ndarray
    facing: np.ndarray  # forward . (unit vector to the camera): > 0 shows the front
    near_left: np.ndarray  # bool: the person's left side is nearer the camera
    amp: np.ndarray  # gait amplitude A (rad)
    phase: np.ndarray
    height: np.ndarray
    build: np.ndarray
    shoulder: np.ndarray
    bag: np.ndarray  # BagKind values

    @classmethod
    def create(cls, people: list[PersonState], cam_xy: tuple[float, float]) -> Bodies:
        a = [p.appearance for p in people]
        x = np.array([p.x_m for p in people])
        y = np.array([p.y_m for p in people])
        h = np.array([p.heading_rad for p in people])
        speed = np.array([p.speed_mps for p in people])
        fx, fy = np.cos(h), np.sin(h)
        dx, dy = cam_xy[0] - x, cam_xy[1] - y
        d = np.maximum(np.hypot(dx, dy), 1e-6)
        tx, ty = dx / d, dy / d
        rx, ry = -ty, tx
        lx, ly = -fy, fx
        return cls(
            x=x,
            y=y,
            fx=fx,
            fy=fy,
            rx=rx,
            ry=ry,
            cos_psi=np.abs(lx * rx + ly * ry),
            sin_psi=np.abs(fx * rx + fy * ry),
            facing=fx * tx + fy * ty,
            near_left=(lx * dx + ly * dy) > 0,
            amp=np.where(speed < 0.05, 0.0, np.minimum(0.45, 0.33 * speed)),
            phase=np.array([p.gait_phase_rad for p in people]),
            height=np.array([q.height_m for q in a]),
            build=np.array([q.build for q in a]),
            shoulder=np.array([q.shoulder_width_m for q in a]),
            bag=np.array([int(q.bag_kind) for q in a]),
        )

    def apparent(self, half_width_m: np.ndarray, half_depth_m: np.ndarray) -> np.ndarray:
        """Half width of an elliptical body section as seen from the camera."""
        return np.hypot(half_width_m * self.cos_psi, half_depth_m * self.sin_psi)


_BOX_SF = np.array([1.0, 1.0, -1.0, -1.0] * 2)
_BOX_SL = np.array([1.0, -1.0, -1.0, 1.0] * 2)
_BOX_TOP = np.array([0.0] * 4 + [1.0] * 4)


def _box(
    out: np.ndarray,
    i0: int,
    b: Bodies,
    cx: np.ndarray,
    cy: np.ndarray,
    z0: np.ndarray | float,
    z1: np.ndarray | float,
    half_f: np.ndarray | float,
    half_l: np.ndarray | float,
) -> None:
    """Write the 8 corners of a box aligned with each person into out[:, i0:i0 + 8]."""
    hf = np.asarray(half_f, float).reshape(-1, 1) * _BOX_SF  # [n or 1, 8]
    hl = np.asarray(half_l, float).reshape(-1, 1) * _BOX_SL
    fx, fy = b.fx[:, None], b.fy[:, None]
    out[:, i0 : i0 + 8, 0] = np.asarray(cx).reshape(-1, 1) + hf * fx - hl * fy
    out[:, i0 : i0 + 8, 1] = np.asarray(cy).reshape(-1, 1) + hf * fy + hl * fx
    z0a = np.asarray(z0, float).reshape(-1, 1)
    out[:, i0 : i0 + 8, 2] = z0a + (np.asarray(z1, float).reshape(-1, 1) - z0a) * _BOX_TOP


def build_points(b: Bodies) -> np.ndarray:
    n = len(b.x)
    pts = np.zeros((n, P.COUNT, 3))
    height, bld = b.height, b.build
    s = height / 1.7
    fx, fy, lx, ly = b.fx, b.fy, -b.fy, b.fx

    def put(i: int, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> None:
        pts[:, i, 0], pts[:, i, 1], pts[:, i, 2] = x, y, z

    sw, cw = np.sin(b.phase), np.cos(b.phase)
    th = {"L": b.amp * sw, "R": -b.amp * sw}
    ka = {
        "L": 1.3 * b.amp * (0.2 + np.maximum(0.0, cw)),
        "R": 1.3 * b.amp * (0.2 + np.maximum(0.0, -cw)),
    }
    lt, ls = THIGH * height, SHIN * height
    vert = np.maximum(*(lt * np.cos(th[k]) + ls * np.cos(th[k] - ka[k]) for k in "LR"))
    ankle_h = ANKLE_H * height
    hip_z = ankle_h + vert  # the longer leg stands on the floor
    dz = hip_z - (ankle_h + lt + ls)  # <= 0: the body bob
    hip_off = 0.052 * height * np.sqrt(bld)
    for side, sign, i0, shoe in (("L", 1.0, P.HIP_L, P.SHOE_L), ("R", -1.0, P.HIP_R, P.SHOE_R)):
        hx, hy = b.x + sign * hip_off * lx, b.y + sign * hip_off * ly
        t, k = th[side], ka[side]
        kx, ky, kz = hx + lt * np.sin(t) * fx, hy + lt * np.sin(t) * fy, hip_z - lt * np.cos(t)
        ax, ay = kx + ls * np.sin(t - k) * fx, ky + ls * np.sin(t - k) * fy
        az = kz - ls * np.cos(t - k)
        put(i0, hx, hy, hip_z)
        put(i0 + 1, kx, ky, kz)
        put(i0 + 2, ax, ay, az)
        _box(
            pts,
            shoe,
            b,
            ax + 0.07 * s * fx,
            ay + 0.07 * s * fy,
            az - ankle_h,
            az + 0.02,
            0.135 * s,
            0.05 * s,
        )
    # Arms swing against the legs; the right arm of a suitcase carrier pulls it behind.
    sh_z = SHOULDER_Z * height + dz
    sh_off = b.shoulder / 2 - 0.035
    lua, lfa = UPPER_ARM * height, FOREARM * height
    suitcase = b.bag == int(BagKind.SUITCASE)
    for side, sign, i0 in (("L", 1.0, P.SH_L), ("R", -1.0, P.SH_R)):
        alpha = -0.8 * th[side]
        beta = 0.12 + np.where(b.amp > 0, 0.1 + 0.5 * np.maximum(0.0, alpha), 0.0)
        if side == "R":
            alpha = np.where(suitcase, -0.3, alpha)
            beta = np.where(suitcase, 0.1, beta)
        out = 0.03 * np.sqrt(bld)
        sx, sy = b.x + sign * sh_off * lx, b.y + sign * sh_off * ly
        ex = sx + lua * np.sin(alpha) * fx + sign * out * lx
        ey = sy + lua * np.sin(alpha) * fy + sign * out * ly
        ez = sh_z - lua * np.cos(alpha)
        fa = alpha + beta
        wx, wy, wz = ex + lfa * np.sin(fa) * fx, ey + lfa * np.sin(fa) * fy, ez - lfa * np.cos(fa)
        put(i0, sx, sy, sh_z)
        put(i0 + 1, ex, ey, ez)
        put(i0 + 2, wx, wy, wz)
        put(i0 + 3, wx + 0.045 * np.sin(fa) * fx, wy + 0.045 * np.sin(fa) * fy, wz - 0.045)
    top_z = height + dz
    chin_z = top_z - HEAD_H * height
    put(P.HEAD_TOP, b.x, b.y, top_z)
    put(P.CHIN, b.x, b.y, chin_z)
    # Billboards across the view ray: torso, its shaded side, pelvis, skirt, neck, hair.
    depth = 0.11 * bld * s
    w_sh = b.apparent(b.shoulder / 2, depth)
    w_wa = b.apparent(0.15 * bld * s, depth * 0.95)
    w_hi = b.apparent(0.165 * bld**0.9 * s, depth)
    z_sh, z_wa, z_hi = sh_z + 0.015, 0.62 * height + dz, 0.53 * height + dz

    def bb(i: int, w: np.ndarray, z: np.ndarray) -> None:
        put(i, b.x + w * b.rx, b.y + w * b.ry, z)

    t_ = P.TORSO
    for i, w, z in (
        (0, -w_sh, z_sh),
        (1, w_sh, z_sh),
        (2, w_wa, z_wa),
        (3, w_hi, z_hi),
        (4, -w_hi, z_hi),
        (5, -w_wa, z_wa),
    ):
        bb(t_[i], w, z)
    bb(P.TORSO_SHADE[0], 0.45 * w_sh, z_sh)
    bb(P.TORSO_SHADE[4], 0.45 * w_hi, z_hi)
    bb(P.TORSO_SHADE[5], 0.45 * w_wa, z_wa)
    crotch = hip_z - 0.07 * s
    for i, w, z in zip(
        P.PELVIS,
        (-w_hi, w_hi, 0.92 * w_hi, -0.92 * w_hi),
        (z_wa, z_wa, crotch, crotch),
        strict=True,
    ):
        bb(i, w, z)
    skirt_z = 0.33 * height + dz
    for i, w, z in zip(
        P.SKIRT,
        (-1.05 * w_hi, 1.05 * w_hi, 1.45 * w_hi, -1.45 * w_hi),
        (z_wa, z_wa, skirt_z, skirt_z),
        strict=True,
    ):
        bb(i, w, z)
    wn = 0.05 * np.sqrt(bld) * s
    neck_top = chin_z + 0.03
    for i, w, z in zip(
        P.NECK, (-wn, wn, 1.3 * wn, -1.3 * wn), (neck_top, neck_top, sh_z, sh_z), strict=True
    ):
        bb(i, w, z)
    wh = HEAD_W * height * 0.58
    for i, w, z in zip(
        P.HAIR_PANEL,
        (-wh, wh, 1.1 * wh, -1.1 * wh),
        (top_z - 0.04, top_z - 0.04, sh_z - 0.12, sh_z - 0.12),
        strict=True,
    ):
        bb(i, w, z)
    head_mid = top_z - 0.5 * HEAD_H * height
    put(P.PONY, b.x - 0.11 * s * fx, b.y - 0.11 * s * fy, head_mid - 0.02)
    put(P.BUN, b.x - 0.07 * s * fx, b.y - 0.07 * s * fy, top_z - 0.05 * s)
    # Straps over the chest (backpack: both shoulders; shoulder bag: one, see _bags).
    ox, oy = b.x + 0.05 * b.facing * fx, b.y + 0.05 * b.facing * fy
    for sign, idx in ((1.0, P.STRAP_L), (-1.0, P.STRAP_R)):
        w_in = sign * (sh_off - 0.05)
        put(idx[0], ox + w_in * lx, oy + w_in * ly, sh_z + 0.01)
        put(idx[1], ox + 0.8 * w_in * lx, oy + 0.8 * w_in * ly, sh_z - 0.15 * s)
        put(idx[2], ox + 0.7 * w_in * lx, oy + 0.7 * w_in * ly, 0.64 * height + dz)
    _bags(b, pts, put, height, s, bld, dz)
    return pts


def _bags(
    b: Bodies,
    pts: np.ndarray,
    put: Callable[[int, np.ndarray, np.ndarray, np.ndarray], None],
    height: np.ndarray,
    s: np.ndarray,
    bld: np.ndarray,
    dz: np.ndarray,
) -> None:
    """Bag boxes per kind (bags are carried on the right), straps and suitcase handle.

    People without a bag get a box collapsed onto their right hip (never drawn), and a
    handle collapsed onto their hand, so neither stretches their bounding box.
    """
    fx, fy, lx, ly = b.fx, b.fy, -b.fy, b.fx
    kind = b.bag
    hand = pts[:, P.HAND_R]
    hip = pts[:, P.HIP_R]
    params = [
        hip[:, 0].copy(),
        hip[:, 1].copy(),
        hip[:, 2].copy(),
        hip[:, 2].copy(),
        np.zeros(len(kind)),
        np.zeros(len(kind)),
    ]

    def assign(mask: np.ndarray, values: tuple[np.ndarray | float, ...]) -> None:
        for p_, v_ in zip(params, values, strict=True):
            p_[mask] = np.broadcast_to(v_, mask.shape)[mask]

    m = kind == int(BagKind.BACKPACK)
    if m.any():
        off = 0.11 * bld * s + 0.08
        assign(
            m, (b.x - off * fx, b.y - off * fy, 0.6 * height + dz, 0.8 * height + dz, 0.08, 0.15)
        )
    m = kind == int(BagKind.SHOULDER)
    if m.any():
        off = -(0.19 * bld * s + 0.05)
        sx, sy = b.x + off * lx, b.y + off * ly
        assign(m, (sx, sy, 0.47 * height + dz, 0.58 * height + dz, 0.15, 0.04))
        # The strap runs from the left shoulder across the chest to the bag.
        pts[m, P.STRAP_L[1]] = np.stack(
            [b.x + 0.06 * b.facing * fx, b.y + 0.06 * b.facing * fy, 0.7 * height + dz], axis=1
        )[m]
        pts[m, P.STRAP_L[2]] = np.stack([sx, sy, 0.58 * height + dz], axis=1)[m]
    m = kind == int(BagKind.HANDBAG)
    if m.any():
        assign(m, (hand[:, 0], hand[:, 1], hand[:, 2] - 0.3, hand[:, 2] - 0.04, 0.14, 0.05))
    pts[:, P.HANDLE] = hand[:, None, :]
    m = kind == int(BagKind.SUITCASE)
    if m.any():
        cx, cy = hand[:, 0] - 0.22 * fx - 0.08 * lx, hand[:, 1] - 0.22 * fy - 0.08 * ly
        assign(m, (cx, cy, 0.0, 0.6, 0.2, 0.12))
        top = np.stack([cx, cy, np.full_like(cx, 0.6)], axis=1)
        pts[m, P.HANDLE[1]] = (0.5 * (hand + top))[m]
        pts[m, P.HANDLE[2]] = top[m]
    _box(pts, P.BAG, b, *params)
