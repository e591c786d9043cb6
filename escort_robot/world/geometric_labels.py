"""The oracle's ground truth from the world's geometry, without drawing a pixel.

The oracle reads only labels (who is in view, each visible box, how much of each person
shows), and rendering them costs ~20 ms a frame, most of a closed-loop run. Here:

1. figures: everyone's skeleton is built exactly as the renderer builds it
   (render_people_parts.build_points: joints, shoe and bag boxes, head) and projected;
   the amodal box is the points' bounding box widened by LIMB_MARGIN_M for the limbs'
   thickness (on lookalike_crossing the rendered box is within ~2 cm of it), and the
   figure itself a union of PARTS rectangles (head, torso, each arm, each leg with its
   shoe, the bag), each the box of that part's points;
2. coverage: each amodal box is sampled on a GRID_U x GRID_V grid; a cell belongs to the
   figure when it is inside one of its own rectangles;
3. occlusion: a cell is hidden when it is outside the image, inside a nearer person's
   rectangles, or behind a wall or pillar face (those are floor-to-ceiling, so that is a
   line-of-sight test in the floor plane, per grid column: camera -> the body axis
   shifted by the column's lateral offset);
4. ``visible_fraction`` = visible cells / the figure's cells, unclipped (the renderer's
   definition: occlusion and the image border both lower it); the visible box is the
   amodal box cut back on each side where the figure's cells there are hidden, in whole
   pixels as a rendered box is.

All of it is batched over the people in view: a frame costs a few numpy calls, not
~20 ms of drawing.

tests/sim/test_geometric_labels.py checks it against the rendered labels on a shipped
scenario: who is visible and the escortee's box agree on the frames the oracle uses.
"""

from __future__ import annotations

import math

import numpy as np

from escort_robot.types import BoxPx
from escort_robot.world.camera import PinholeCamera
from escort_robot.world.labels import FrameLabels, PersonLabel, action_for
from escort_robot.world.people import PersonState
from escort_robot.world.render import WorldView
from escort_robot.world.render_people_parts import Bodies, P, build_points
from escort_robot.world.render_scene import _pillar_faces
from escort_robot.world.venue import Venue

GRID_U, GRID_V = 16, 32  # cells across and down each person's box
WALL_MARGIN_M = 0.25
LIMB_MARGIN_M = 0.02  # the limbs' thickness beyond the skeleton's points, each side

# Points of each part of a figure (indices into build_points' array).
PARTS: tuple[tuple[int, ...], ...] = (
    (P.HEAD_TOP, P.CHIN, *P.HAIR_PANEL),
    (*P.TORSO, *P.PELVIS, *P.NECK),
    (P.SH_L, P.ELB_L, P.WR_L, P.HAND_L),
    (P.SH_R, P.ELB_R, P.WR_R, P.HAND_R),
    (P.HIP_L, P.KNEE_L, P.ANKLE_L, *range(P.SHOE_L, P.SHOE_L + 8)),
    (P.HIP_R, P.KNEE_R, P.ANKLE_R, *range(P.SHOE_R, P.SHOE_R + 8)),
    (*range(P.BAG, P.BAG + 8), *P.HANDLE),
)

_PART_POINTS = np.concatenate([np.asarray(part) for part in PARTS])  # every part's points
_PART_STARTS = np.cumsum([0, *(len(part) for part in PARTS[:-1])])  # where each begins

# Cell centres in box-normalised coordinates, [GRID_V] and [GRID_U].
_V = (np.arange(GRID_V) + 0.5) / GRID_V
_U = (np.arange(GRID_U) + 0.5) / GRID_U


def _inside(rects: np.ndarray, uc: np.ndarray, vc: np.ndarray) -> np.ndarray:
    """[m, V, U]: cell (vc, uc) of row k lies in one of rects[k] ([m, R, 4] pixels)."""
    in_u = (uc[:, None, :] >= rects[..., 0:1]) & (uc[:, None, :] <= rects[..., 2:3])  # [m, R, U]
    in_v = (vc[:, None, :] >= rects[..., 1:2]) & (vc[:, None, :] <= rects[..., 3:4])  # [m, R, V]
    return np.asarray((in_v[..., :, None] & in_u[..., None, :]).any(axis=1), bool)


class GeometricLabeller:
    """FrameLabels for a world through ``camera`` (the render-size camera the oracle's
    scale expects), computed from geometry; ``owners`` is None (there are no pixels)."""

    def __init__(self, camera: PinholeCamera, venue: Venue) -> None:
        self.camera = camera
        self.venue = venue
        segments = [(w.x1_m, w.y1_m, w.x2_m, w.y2_m) for w in venue.walls]
        for p in venue.pillars:
            for quad, _, _ in _pillar_faces(p, venue.ceiling_height_m):
                segments.append((quad[0][0], quad[0][1], quad[1][0], quad[1][1]))
        self._walls = np.asarray(segments, float).reshape(-1, 4)  # [N, 4] x1 y1 x2 y2
        w = self._walls
        self._mid = 0.5 * (w[:, 0:2] + w[:, 2:4])  # [N, 2]
        self._half = 0.5 * np.hypot(w[:, 2] - w[:, 0], w[:, 3] - w[:, 1])  # [N]

    def labels(self, world: WorldView, robot_pose: tuple[float, float, float]) -> FrameLabels:
        cam = self.camera
        rot, trans = cam.world_to_cam(robot_pose)
        rx, ry, yaw = robot_pose
        cam_xy = (rx + cam.offset_x_m * math.cos(yaw), ry + cam.offset_x_m * math.sin(yaw))
        people = world.people
        e = world.escortee
        gap = math.hypot(e.x_m - rx, e.y_m - ry)
        labels: list[PersonLabel] = []
        escortee_label = None
        sel, boxes, rects, depth = self._figures(people, rot, trans, cam_xy)
        if sel:
            order = np.argsort(depth, kind="stable")  # near to far
            sel = [sel[i] for i in order]
            boxes, rects, depth = boxes[order], rects[order], depth[order]
            figure, visible = self._coverage(sel, boxes, rects, rot, trans, cam_xy)
            total = np.maximum(figure.sum(axis=(1, 2)), 1)
            fractions = visible.sum(axis=(1, 2)) / total
            shown = _visible_boxes(boxes, figure, visible, (cam.width_px, cam.height_px))
            for k, p in enumerate(sel):
                x0, y0, x1, y1 = (float(v) for v in boxes[k])
                label = PersonLabel(
                    identity=p.identity,
                    box=shown[k],
                    visible_fraction=min(1.0, float(fractions[k])),
                    distance_m=math.hypot(p.x_m - rx, p.y_m - ry),
                    is_escortee=p.is_escortee,
                    full_box=BoxPx(x0, y0, x1, y1),
                )
                labels.append(label)
                if p.is_escortee:
                    escortee_label = label
        if escortee_label is None:
            escortee_label = PersonLabel(e.identity, None, 0.0, gap, True, None)
        labels.sort(key=lambda label: label.distance_m)
        return FrameLabels(
            stamp_s=world.t_s,
            action=action_for(gap, e.speed_mps),
            gap_m=gap,
            escortee=escortee_label,
            people=tuple(labels),
            escortee_speed_mps=e.speed_mps,
        )

    def _figures(
        self,
        people: tuple[PersonState, ...],
        rot: np.ndarray,
        trans: np.ndarray,
        cam_xy: tuple[float, float],
    ) -> tuple[list[PersonState], np.ndarray, np.ndarray, np.ndarray]:
        """(people whose figure overlaps the image, their amodal boxes [n, 4], their part
        rectangles [n, R, 4], the camera depth of their body axis [n]), culled as
        render_people.build_people culls."""
        cam = self.camera
        w, h = cam.width_px, cam.height_px
        nothing: tuple[list[PersonState], np.ndarray, np.ndarray, np.ndarray] = (
            [],
            np.zeros((0, 4)),
            np.zeros((0, len(PARTS), 4)),
            np.zeros(0),
        )
        if not people:
            return nothing
        centre = np.array([[p.x_m, p.y_m, 0.9] for p in people]) @ rot.T + trans
        lim = 0.5 * w / cam.fx_px
        ok = (
            (centre[:, 2] > 0.25)
            & (centre[:, 2] < 45.0)
            & (np.abs(centre[:, 0]) < lim * centre[:, 2] + 1.5)
        )
        idx = np.flatnonzero(ok)
        if not len(idx):
            return nothing
        sel = [people[i] for i in idx]
        pts = build_points(Bodies.create(sel, cam_xy))  # [n, K, 3] world
        c = pts @ rot.T + trans  # [n, K, 3] camera frame
        z = c[..., 2]
        front = (z > 0.08).all(axis=1)  # partly behind the camera: not drawn (as rendered)
        zs = np.where(z > 0.08, z, 1.0)
        u = cam.fx_px * c[..., 0] / zs + cam.cx_px
        v = cam.fy_px * c[..., 1] / zs + cam.cy_px
        depth = centre[idx, 2]
        margin = (LIMB_MARGIN_M * cam.fx_px / depth)[:, None]  # [n, 1] pixels
        # Each part's box: min / max over its points, all parts in one reduceat each.
        up, vp = u[:, _PART_POINTS], v[:, _PART_POINTS]
        rects = np.stack(
            [
                np.minimum.reduceat(up, _PART_STARTS, axis=1),
                np.minimum.reduceat(vp, _PART_STARTS, axis=1),
                np.maximum.reduceat(up, _PART_STARTS, axis=1),
                np.maximum.reduceat(vp, _PART_STARTS, axis=1),
            ],
            axis=2,
        )  # [n, R, 4]
        rects[..., 0] -= margin
        rects[..., 2] += margin
        boxes = np.stack(
            [
                rects[..., 0].min(axis=1),
                v.min(axis=1),
                rects[..., 2].max(axis=1),
                v.max(axis=1),
            ],
            axis=1,
        )
        inside = (
            front & (boxes[:, 2] > 0) & (boxes[:, 0] < w) & (boxes[:, 3] > 0) & (boxes[:, 1] < h)
        )
        keep = np.flatnonzero(inside)
        return [sel[i] for i in keep], boxes[keep], rects[keep], depth[keep]

    def _coverage(
        self,
        people: list[PersonState],
        boxes: np.ndarray,
        rects: np.ndarray,
        rot: np.ndarray,
        trans: np.ndarray,
        cam_xy: tuple[float, float],
    ) -> tuple[np.ndarray, np.ndarray]:
        """([n, V, U] cells of each figure, [n, V, U] those left visible); ``people``
        sorted near to far."""
        cam = self.camera
        x0, y0, x1, y1 = boxes.T
        uc = x0[:, None] + _U[None, :] * (x1 - x0)[:, None]  # [n, U] cell centres, px
        vc = y0[:, None] + _V[None, :] * (y1 - y0)[:, None]  # [n, V]
        figure = _inside(rects, uc, vc)  # [n, V, U]
        in_image = ((uc >= 0) & (uc < cam.width_px))[:, None, :] & (
            (vc >= 0) & (vc < cam.height_px)
        )[:, :, None]
        seen = figure & in_image
        # Target i's cells under occluder j's parts, for the pairs whose boxes overlap
        # with j nearer (people are sorted near to far).
        overlap = (
            (x0[None, :] < x1[:, None])
            & (x1[None, :] > x0[:, None])
            & (y0[None, :] < y1[:, None])
            & (y1[None, :] > y0[:, None])
        )
        ti, tj = np.nonzero(np.tril(overlap, k=-1))
        if len(ti):
            covered = _inside(rects[tj], uc[ti], vc[ti])  # [pairs, V, U]
            hidden = np.zeros_like(seen)
            np.logical_or.at(hidden, ti, covered)
            seen &= ~hidden
        xy = np.array([[p.x_m, p.y_m] for p in people])
        reach_m = float(np.hypot(xy[:, 0] - cam_xy[0], xy[:, 1] - cam_xy[1]).max())
        walls = self._walls_near(cam_xy, reach_m)
        seen &= ~self._behind_walls(walls, rot, trans, cam_xy, xy, uc)[:, None, :]
        return figure, seen

    # ------------------------------------------------------------------------ helpers
    def _walls_near(self, cam_xy: tuple[float, float], reach_m: float) -> np.ndarray:
        """The wall segments that may cross a line of sight of up to ``reach_m``."""
        s = self._walls
        # A lower bound of the camera's distance to each segment: to its middle, less
        # half its length.
        near = self._wall_mid_dist(cam_xy) < reach_m
        return s[near]

    def _wall_mid_dist(self, cam_xy: tuple[float, float]) -> np.ndarray:
        return np.hypot(self._mid[:, 0] - cam_xy[0], self._mid[:, 1] - cam_xy[1]) - self._half

    def _behind_walls(
        self,
        walls: np.ndarray,
        rot: np.ndarray,
        trans: np.ndarray,
        cam_xy: tuple[float, float],
        xy: np.ndarray,
        uc: np.ndarray,
    ) -> np.ndarray:
        """[n, GRID_U] bool: the column at image x ``uc`` [n, U] of each person standing
        at ``xy`` [n, 2] is behind a wall or pillar face (seen from the camera, in the
        floor plane)."""
        if not len(walls):
            return np.zeros(uc.shape, bool)
        cam = self.camera
        body = np.column_stack([xy, np.full(len(xy), 0.9)]) @ rot.T + trans  # [n, 3] camera
        # Column u at the body's depth is at X = (u - cx) Z / fx; image +x is horizontal in
        # the world (no roll): the camera's X row of the rotation.
        shift = (uc - cam.cx_px) / cam.fx_px * body[:, 2:3] - body[:, 0:1]  # [n, U] metres
        qx = (xy[:, 0:1] + shift * rot[0, 0])[..., None]  # [n, U, 1]
        qy = (xy[:, 1:2] + shift * rot[0, 1])[..., None]
        px, py = cam_xy
        # Segment P->Q against every wall A->B [N]: proper crossings only.
        a_x, a_y, b_x, b_y = (walls[:, i] for i in range(4))
        dx, dy = qx - px, qy - py
        ex, ey = b_x - a_x, b_y - a_y
        denom = dx * ey - dy * ex  # [n, U, N]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((a_x - px) * ey - (a_y - py) * ex) / denom  # along P->Q
            s = ((a_x - px) * dy - (a_y - py) * dx) / denom  # along A->B
        # A wall within WALL_MARGIN_M in front of the person is the one they walk along
        # (the renderer hides only people on a quad's back side).
        t_max = 1.0 - WALL_MARGIN_M / np.maximum(np.hypot(dx, dy), 1e-6)
        hit = (np.abs(denom) > 1e-12) & (t > 0.0) & (t < t_max) & (s >= 0.0) & (s <= 1.0)
        return hit.any(axis=2)


def _visible_boxes(
    amodal: np.ndarray, figure: np.ndarray, visible: np.ndarray, size_wh: tuple[int, int]
) -> list[BoxPx | None]:
    """Each amodal box [n, 4] clipped to the image and cut back past the hidden cells on
    its border (``figure``, ``visible``: [n, GRID_V, GRID_U]); None where nothing shows.

    A side keeps the amodal edge when the figure's outermost cells on that side are
    visible, else moves to the first visible cell's edge.
    """
    x0, y0, x1, y1 = amodal.T
    cw, ch = (x1 - x0) / GRID_U, (y1 - y0) / GRID_V

    def first_last(mask: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
        return mask.argmax(axis=1), size - 1 - mask[:, ::-1].argmax(axis=1)

    cols = np.asarray(np.any(visible, axis=1), bool)  # [n, U]
    rows = np.asarray(np.any(visible, axis=2), bool)  # [n, V]
    c0, c1 = first_last(cols, GRID_U)
    r0, r1 = first_last(rows, GRID_V)
    f_c0, f_c1 = first_last(np.asarray(np.any(figure, axis=1), bool), GRID_U)
    f_r0, f_r1 = first_last(np.asarray(np.any(figure, axis=2), bool), GRID_V)
    bx0 = np.where(c0 == f_c0, x0, x0 + c0 * cw)
    bx1 = np.where(c1 == f_c1, x1, x0 + (c1 + 1) * cw)
    by0 = np.where(r0 == f_r0, y0, y0 + r0 * ch)
    by1 = np.where(r1 == f_r1, y1, y0 + (r1 + 1) * ch)
    # Whole pixels, as a box of rendered pixels i1..i2 is (i1, j1, i2 + 1, j2 + 1).
    w, h = size_wh
    bx0, bx1 = np.maximum(np.floor(bx0), 0.0), np.minimum(np.ceil(bx1), float(w))
    by0, by1 = np.maximum(np.floor(by0), 0.0), np.minimum(np.ceil(by1), float(h))
    ok = np.asarray(np.any(cols, axis=1), bool) & (bx1 > bx0) & (by1 > by0)
    return [
        BoxPx(float(a), float(b), float(c), float(d)) if good else None
        for a, b, c, d, good in zip(
            bx0.tolist(), by0.tolist(), bx1.tolist(), by1.tolist(), ok.tolist(), strict=True
        )
    ]
