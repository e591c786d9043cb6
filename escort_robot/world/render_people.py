"""People as articulated figures: skeleton from gait, projected, turned into draw ops.

Skeleton (person frame: f forward, l left, z up; lengths as fractions of height H):
ankle 0.044 H above the floor, thigh 0.245 H, shin 0.246 H, shoulders at 0.818 H,
upper arm 0.186 H, forearm 0.146 H, head 0.13 H tall. Gait with phase phi and speed v:

    hip angle     theta_L = A sin(phi), theta_R = -theta_L,    A = min(0.45, 0.33 v) rad
    knee flexion  kappa = 1.3 A (0.2 + max(0, +-cos(phi)))      (bent most in swing)
    arm angle     alpha = -0.8 theta (opposite the leg on the same side)

The hip sits as high as the longer leg allows, so the stance foot stays on the floor and
the body bobs by itself. Standing (v < 0.05 m/s) means A = 0: no gait at all, and the
top of the head is exactly ``height_m`` above the floor.

The torso, pelvis, skirt and long hair are billboards turned to the camera whose
apparent width is that of an ellipse of the body's width and depth seen from the
viewing angle; limbs are tapered polygons bent at the joints; shoes and bags are boxes
(convex hulls of their projected corners); the head is an ellipse. Parts are ordered by
which side of the person faces the camera. Small (distant) people skip details that
would be under a pixel.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from escort_robot.world.camera import PinholeCamera
from escort_robot.world.identity import Appearance, BagKind, Bottom, HairStyle, Pattern, Sleeve
from escort_robot.world.palette import Palette, to_draw_coords
from escort_robot.world.people import PersonState
from escort_robot.world.render_people_parts import HAND_RADIUS_M, HEAD_W, Bodies, P, build_points
from escort_robot.world.render_people_shapes import chain_polys, pattern_quads

N_COLOURS = 16  # palette entries per person
# Palette slots of a person.
(
    TOP,
    TOP_SH,
    PAT,
    BOT,
    BOT_SH,
    SKIN,
    SKIN_SH,
    HAIR,
    SHOE,
    BAG,
    BAG_SH,
    EYE,
    _PAT_SH,
    STRAP,
    _HI,
    HAIR_SH,
) = range(16)

Op = tuple  # ("P"|"F"|"H", pts, colour) or ("E", centre, axes, colour, start_deg, end_deg)
_PATTERN_QUADS = {
    Pattern.PLAIN: "",
    Pattern.STRIPES: "stripes",
    Pattern.CHECKS: "checks",
    Pattern.TWO_TONE: "yoke",
    Pattern.LOGO: "logo",
}


@dataclass(slots=True)
class PersonDraw:
    index: int  # position in world.people
    depth_m: float  # camera depth of the body axis
    ops: list[Op]
    bbox_px: tuple[float, float, float, float]  # amodal box, continuous pixel coordinates
    pal_first: int
    xy: tuple[float, float]


@functools.lru_cache(maxsize=4096)
def _base_colours(a: Appearance) -> np.ndarray:
    top, bottom, skin = (
        np.array(a.top_bgr, float),
        np.array(a.bottom_bgr, float),
        np.array(a.skin_bgr, float),
    )
    pattern, bag, hair = (
        np.array(a.top_pattern_bgr, float),
        np.array(a.bag_bgr, float),
        np.array(a.hair_bgr, float),
    )
    rows = [top, top * 0.74, pattern, bottom, bottom * 0.76, skin, skin * 0.8, hair]
    rows += [np.array(a.shoe_bgr, float), bag, bag * 0.7, skin * 0.38, pattern * 0.74, bag * 0.55]
    rows += [top * 1.08 + 6, hair * 0.75]
    return np.array(rows)


def build_people(
    people: tuple[PersonState, ...],
    camera: PinholeCamera,
    rot: np.ndarray,
    trans: np.ndarray,
    cam_xy: tuple[float, float],
    lights: np.ndarray,
    fog_bgr: np.ndarray,
    palette: Palette,
) -> list[PersonDraw]:
    """Draw ops for everyone who can appear in the image (``lights``: [len(people), 3])."""
    if not people:
        return []
    xy = np.array([[p.x_m, p.y_m, 0.9] for p in people])
    centre = xy @ rot.T + trans
    lim = 0.5 * camera.width_px / camera.fx_px
    ok = (
        (centre[:, 2] > 0.25)
        & (centre[:, 2] < 45.0)
        & (np.abs(centre[:, 0]) < lim * centre[:, 2] + 1.5)
    )
    idx = np.flatnonzero(ok)
    if not len(idx):
        return []
    sel = [people[i] for i in idx]
    bodies = Bodies.create(sel, cam_xy)
    pts = build_points(bodies)
    cam = pts.reshape(-1, 3) @ rot.T + trans
    z = cam[:, 2].reshape(len(sel), -1)
    front = (z > 0.08).all(axis=1)  # someone partly behind the camera is not drawn
    zs = np.where(z > 0.08, z, 1.0)
    uv = np.empty((*z.shape, 2))
    uv[..., 0] = camera.fx_px * cam[:, 0].reshape(z.shape) / zs + camera.cx_px
    uv[..., 1] = camera.fy_px * cam[:, 1].reshape(z.shape) / zs + camera.cy_px
    ppm = camera.fx_px / zs  # [n, K] pixels per metre
    d_pts = to_draw_coords(uv)
    gathered = {
        name: np.ascontiguousarray(d_pts[:, getattr(P, name)])
        for name in ("TORSO", "TORSO_SHADE", "PELVIS", "SKIRT", "NECK", "HAIR_PANEL")
    }
    chains = to_draw_coords(chain_polys(uv, ppm, bodies))
    wanted = {_PATTERN_QUADS[p.appearance.top_pattern] for p in sel} - {""}
    patterns = {k: to_draw_coords(v) for k, v in pattern_quads(uv, wanted).items()}
    depth = centre[idx, 2]
    fog = np.clip((depth - 10.0) / 45.0, 0.0, 0.55)[:, None, None]
    base = np.stack([_base_colours(p.appearance) for p in sel])  # [n, 16, 3]
    lit = base * lights[idx][:, None, :] * (1 - fog) + fog_bgr[None, None, :] * fog
    first = palette.add_many(lit.reshape(-1, 3))
    draws = []
    for k, p in enumerate(sel):
        if not front[k]:
            continue
        c0 = first + N_COLOURS * k
        view = _View(k, bodies, uv[k], ppm[k], d_pts[k], gathered, chains[k], patterns, c0)
        ops = _assemble(p.appearance, view)
        draws.append(PersonDraw(int(idx[k]), float(depth[k]), ops, _bbox(ops), c0, (p.x_m, p.y_m)))
    return draws


@dataclass(slots=True)
class _View:
    """One person's projected geometry, as views into the batched arrays."""

    k: int
    b: Bodies
    uv: np.ndarray  # [K, 2]
    ppm: np.ndarray  # [K]
    pts: np.ndarray  # [K, 2] draw coordinates
    polys: dict[str, np.ndarray]
    chains: np.ndarray  # [11, 6, 2] draw coordinates
    patterns: dict[str, np.ndarray]
    c0: int

    def poly(self, name: str) -> np.ndarray:
        return self.polys[name][self.k]

    def box(self, first: int) -> np.ndarray:
        return self.pts[first : first + 8]


def _ellipse(
    c: tuple[float, float], rx: float, ry: float, colour: int, start: int = 0, end: int = 360
) -> Op:
    return (
        "E",
        (round((c[0] - 0.5) * 8), round((c[1] - 0.5) * 8)),
        (max(1, round(rx * 8)), max(1, round(ry * 8))),
        colour,
        start,
        end,
    )


def _assemble(a: Appearance, v: _View) -> list[Op]:
    """The person's parts back to front for this view, with palette indices."""
    b, k, c0 = v.b, v.k, v.c0
    facing = float(b.facing[k])
    near, far = ("L", "R") if bool(b.near_left[k]) else ("R", "L")
    shows_front = facing > 0.0
    ppm_head = float(v.ppm[P.HEAD_TOP])
    height_px = ppm_head * a.height_m
    detailed = height_px > 28.0  # hands, straps, sleeves, patterns, eyes
    trousers = a.bottom_kind == Bottom.TROUSERS or not detailed
    long_sleeve = a.sleeve == Sleeve.LONG or not detailed
    ch = v.chains
    leg_c = {"L": 0, "R": 1}
    ops: list[Op] = []
    hair_back, head_ops = _head(a, v, facing, detailed)
    behind: list[Op] = []
    if a.bag_kind == BagKind.BACKPACK:
        behind.append(("H", v.box(P.BAG), c0 + BAG))
    if shows_front:
        ops += behind + hair_back
    bag_near = near == "R"  # bags are carried on the right
    if a.bag_kind == BagKind.SUITCASE and not bag_near:
        ops.append(("H", v.box(P.BAG), c0 + BAG_SH))

    def leg(side: str, shade: bool) -> None:
        if trousers:
            ops.append(("F", ch[leg_c[side]], c0 + (BOT_SH if shade else BOT)))
        else:
            ops.append(("F", ch[leg_c[side]], c0 + (SKIN_SH if shade else SKIN)))
            if a.bottom_kind == Bottom.SHORTS:
                ops.append(("F", ch[4 + leg_c[side]], c0 + (BOT_SH if shade else BOT)))
        ops.append(("H", v.box(P.SHOE_L if side == "L" else P.SHOE_R), c0 + SHOE))

    def arm(side: str, shade: bool) -> None:
        i = 2 + leg_c[side]
        if long_sleeve:
            ops.append(("F", ch[i], c0 + (TOP_SH if shade else TOP)))
        else:
            ops.append(("F", ch[i], c0 + (SKIN_SH if shade else SKIN)))
            ops.append(("F", ch[4 + i], c0 + (TOP_SH if shade else TOP)))
        if detailed:
            hand = P.HAND_L if side == "L" else P.HAND_R
            r = max(0.6, HAND_RADIUS_M * float(v.ppm[hand]))
            ops.append(_ellipse(v.uv[hand], r, 1.2 * r, c0 + (SKIN_SH if shade else SKIN)))
        if a.bag_kind == BagKind.HANDBAG and side == "R":
            ops.append(("H", v.box(P.BAG), c0 + BAG))

    arm(far, True)
    leg(far, True)
    leg(near, False)
    if a.bottom_kind == Bottom.SKIRT and detailed:
        ops.append(("P", v.poly("SKIRT"), c0 + BOT))
    ops.append(("P", v.poly("PELVIS"), c0 + BOT))
    if a.bag_kind == BagKind.SHOULDER and not bag_near:
        ops.append(("H", v.box(P.BAG), c0 + BAG_SH))
    ops.append(("P", v.poly("TORSO"), c0 + TOP))
    ops.append(("P", v.poly("TORSO_SHADE"), c0 + TOP_SH))
    ops += _pattern(a, v, facing, detailed)
    if detailed and a.bag_kind == BagKind.SHOULDER:
        ops.append(("F", ch[8], c0 + STRAP))
    if detailed and a.bag_kind == BagKind.BACKPACK and shows_front:
        ops += [("F", ch[8], c0 + STRAP), ("F", ch[9], c0 + STRAP)]
    ops.append(("P", v.poly("NECK"), c0 + SKIN_SH))
    if not shows_front:
        ops += behind + hair_back
    ops += head_ops
    if a.bag_kind == BagKind.SHOULDER and bag_near:
        ops.append(("H", v.box(P.BAG), c0 + BAG))
    arm(near, False)
    if a.bag_kind == BagKind.SUITCASE:
        if bag_near:
            ops.append(("H", v.box(P.BAG), c0 + BAG))
        ops.append(("F", ch[10], c0 + STRAP))
    return ops


def _pattern(a: Appearance, v: _View, facing: float, detailed: bool) -> list[Op]:
    pat, k, colour = a.top_pattern, v.k, v.c0 + PAT
    if pat == Pattern.TWO_TONE:
        return [("P", v.patterns["yoke"][k, 0], colour)]
    if not detailed:
        return []
    if pat == Pattern.STRIPES:
        return [("P", q, colour) for q in v.patterns["stripes"][k]]
    if pat == Pattern.CHECKS:
        return [("P", q, colour) for q in v.patterns["checks"][k]]
    if pat == Pattern.LOGO and facing > 0.2:
        return [("P", v.patterns["logo"][k, 0], colour)]
    return []


def _head(a: Appearance, v: _View, facing: float, detailed: bool) -> tuple[list[Op], list[Op]]:
    """(ops behind the body, ops for the head and hair on top) for this view."""
    c0 = v.c0
    (tx, ty), (cx_, cy_) = v.uv[P.HEAD_TOP], v.uv[P.CHIN]
    cx, cy = 0.5 * (tx + cx_), 0.5 * (ty + cy_)
    ry = 0.5 * math.hypot(cx_ - tx, cy_ - ty)
    rx = 0.25 * HEAD_W * a.height_m * float(v.ppm[P.HEAD_TOP] + v.ppm[P.CHIN])
    hair = c0 + HAIR
    back: list[Op] = []
    front: list[Op] = [_ellipse((cx, cy), rx, ry, c0 + SKIN)]
    style = a.hair_style
    shows_front = facing > 0.25
    shows_back = facing < -0.25
    to_back = 1.0 if v.uv[P.PONY][0] > cx else -1.0
    behind_head = back if shows_front else front
    if style == HairStyle.LONG:
        behind_head.append(("P", v.poly("HAIR_PANEL"), c0 + HAIR_SH))
    elif style == HairStyle.PONYTAIL:
        r = 0.05 * float(v.ppm[P.PONY])
        behind_head.append(_ellipse(v.uv[P.PONY], 0.8 * r, 1.6 * r, c0 + HAIR_SH))
    elif style == HairStyle.BUN:
        r = 0.045 * float(v.ppm[P.BUN])
        behind_head.append(_ellipse(v.uv[P.BUN], r, r, hair))
    if style != HairStyle.BALD:
        if shows_back:
            front.append(_ellipse((cx, cy - 0.12 * ry), 1.04 * rx, 0.86 * ry, hair))
        else:
            front.append(_ellipse((cx, cy - 0.22 * ry), 1.06 * rx, 0.78 * ry, hair, 180, 360))
            if not shows_front:  # side view: the back of the head is hair too
                front.append(
                    _ellipse((cx + 0.3 * rx * to_back, cy - 0.1 * ry), 0.75 * rx, 0.85 * ry, hair)
                )
    if detailed and facing > 0.6 and ry > 9.0:
        for s in (-1.0, 1.0):
            front.append(
                _ellipse(
                    (cx + 0.36 * rx * s, cy + 0.02 * ry),
                    max(0.7, 0.12 * rx),
                    max(0.5, 0.06 * ry),
                    c0 + EYE,
                )
            )
    return back, front


def _bbox(ops: list[Op]) -> tuple[float, float, float, float]:
    """Amodal box of a person's ops, in continuous pixel coordinates."""
    pts = np.concatenate([op[1] for op in ops if op[0] != "E"])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    lo_x, lo_y, hi_x, hi_y = float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])
    for op in ops:
        if op[0] == "E":
            (ex, ey), (ax, ay) = op[1], op[2]
            lo_x, lo_y = min(lo_x, ex - ax), min(lo_y, ey - ay)
            hi_x, hi_y = max(hi_x, ex + ax), max(hi_y, ey + ay)
    # Shifted OpenCV coordinates (pixel centres) -> continuous pixel edges.
    return (lo_x / 8 + 0.5, lo_y / 8 + 0.5, hi_x / 8 + 0.5, hi_y / 8 + 0.5)
