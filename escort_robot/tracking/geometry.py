"""The rear camera: pixels of a person's box <-> the person's position on the floor.

Frames. Robot: x forward, y left, z up, origin on the floor under the base centre.
Camera: a pinhole at C = (offset_x_m, 0, height_m) looking along the robot's -x axis,
tilted down by pitch θ. Its unit axes in the robot frame are

    forward d = (-cos θ, 0, -sin θ)    right r = (0, 1, 0)    down w = (sin θ, 0, -cos θ)

(facing -x with z up, the image's right is the robot's left, +y). A point P maps to
camera coordinates (Xc, Yc, Zc) = ((P-C)·r, (P-C)·w, (P-C)·d) and to pixels
u = cx + fx Xc/Zc, v = cy + fy Yc/Zc.

A person is a vertical segment from the feet (floor) to the head (height h) at depth
a = C_x - P_x (metres behind the camera) and lateral offset y. Pixel rows do not
depend on y, and the angle of a row below the horizontal is

    β(v) = θ + atan((v - cy) / fy),   with   height_m - z = a · tan β   for that row,

which gives two range estimates from one box (both exact for an ideal box):

    height:  a = h / (tan β_bottom - tan β_top)       (needs the whole person in view)
    floor:   a = height_m / tan β_bottom              (feet on the floor; needs β > 0)

They fail differently (a wrong assumed height biases the first by the ratio of
heights; a pitch error of 1° biases the second by ~7 % at 4 m and grows with range),
so when both are valid they are fused by inverse variance. A box whose top is cut by
the image border uses the floor estimate only; one whose bottom is cut uses the head
row with the assumed height; a box cut at both ends uses its width with an assumed
box width (0.47 m), and one cut at a side as well its visible width, an upper bound on
the depth with a loose sigma. The box's centre column is the projection of the person's mid-height
point, which fixes the lateral offset without iteration:

    y = a · Xn · k,   Xn = (u_centre - cx) / fx,   k = Zc_mid / a = cos θ - sin θ · r_z / a

with r_z/a = -(tan β_t + tan β_b)/2 when head and feet are in view, and r_z = h/2 - H
(assumed height) when either is cut.

A box cut at a side has its centre pulled towards the image; the uncut edge plus the
expected half width replaces it.

Cut or whole. A network's box edge stops short of the image border by a fraction of a
cell, so an end within ``NEAR_BORDER_FRACTION`` of the image height of its border counts
as cut, for every box: the escortee following 1.3-1.5 m behind (head and feet out of
view with the default mount) is otherwise ranged by its short box as a whole person,
0.4 m long (docs/tracking.md). A box cut at the top (head out of view: a close person)
counts as cut at the bottom within the camera's ``bottom_band_fraction`` of the image
height (the tracker's ``tracking.bottom_cut_band_fraction``; 10 % by default, as every
other end): the shipped network's box of that close escortee often ends 75-100 px of 720
above the border, and its floor range alone (sigma 0.05 m) then reads them 0.4 m far;
15 % ranges those boxes by their width, but has not been shown better in the closed
loop. A whole person's box keeps the 10 % band (their height is learned from such boxes).

The detector's box (:class:`BoxBias`). A detector need not put its box edges on the
person's head and feet: the shipped network's boxes of the demo's escortee at 640x360
stop ~8 % of her image height short of each (measured, docs/tracking.md), which ranges
every box ~0.45 m long through both the floor and the height methods alike (one cannot
see it from the boxes alone: a shorter box is a farther person); and its boxes reach
past a far person's head and feet. With the top edge ``top_fraction`` T below the head
row and the bottom edge ``bottom_fraction`` T above the feet row, T the person's image
height (both by T where the bias has ``by_height`` knots), an uncut box gives T = (y2 -
y1)/(1 - t - b) and both rows back; a box with one end cut takes T from the person's
projection at the depth its other end gives (a fixed point). ``project_person`` applies
the same bias, so the motion gate predicts the box the detector will report.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

from escort_robot.camera_model import PinholeCamera
from escort_robot.config import CameraMount
from escort_robot.types import BoxPx

# Box width of a walking adult (arms in), for drawing and the width fallback: 0.47 m
# leaves that fallback's range (with tracking.range_offset_m) unbiased on 17 k rendered
# escortee boxes cut at head and feet (median +0.06 m at 0.50; docs/tracking.md).
PERSON_WIDTH_M = 0.47
PERSON_HEIGHT_SIGMA_M = 0.07  # spread of adult heights around the assumed height
PIXEL_SIGMA_PX = 2.0  # detector jitter of a box edge
PITCH_SIGMA_RAD = math.radians(1.0)  # mount tolerance plus the base rocking
BORDER_MARGIN_PX = 3.0 * PIXEL_SIGMA_PX  # an edge this close to the border counts as cut
# A network's box edge can stop well short of the border (a fraction of a cell at its
# input size: 95 % of the shipped network's within 22 px at 640x360), so a box's top or
# bottom within this fraction of the image height of its border counts as cut.
NEAR_BORDER_FRACTION = 0.1
_MIN_TAN = 1e-3  # rays closer than ~0.06° to the horizontal carry no range


# One knot of a detector's insets by scale: (person's image height T / image height,
# top fraction, bottom fraction).
InsetKnot = tuple[float, float, float]
MIN_INSET_FRACTION = -0.25  # a box drawn past the head or feet (small people, standing)
MAX_INSET_FRACTION = 0.4


@dataclass(frozen=True, slots=True)
class BoxBias:
    """Where a detector puts a person's box edges, as fractions of the person's image
    height T (head row to feet row): its top ``top_fraction`` T below the head, its
    bottom ``bottom_fraction`` T above the feet (negative: past them). Zero: the edges
    on head and feet.

    ``by_height``: the same insets by the person's scale, knots (T / image height, top,
    bottom) in ascending T, interpolated linearly and held at the end knots; when given
    it replaces the two single fractions (the shipped network's box reaches 9 % past a
    far person's head and feet and stops 2-5 % short of a near one's, docs/tracking.md).
    """

    top_fraction: float = 0.0
    bottom_fraction: float = 0.0
    width_m: float = 0.47  # its box width of a walking adult (PERSON_WIDTH_M)
    by_height: tuple[InsetKnot, ...] = ()

    def __post_init__(self) -> None:
        _check_insets(self.top_fraction, self.bottom_fraction, "box bias")
        if not 0.1 <= self.width_m <= 1.5:
            raise ValueError(f"box width must be in [0.1, 1.5] m, got {self.width_m}")
        last = 0.0
        for knot in self.by_height:
            if len(knot) != 3 or not all(isinstance(v, int | float) for v in knot):
                raise ValueError(f"box bias knot {knot!r} is not (height, top, bottom)")
            height, top, bottom = knot
            if not (math.isfinite(height) and last < height <= 4.0):
                raise ValueError(
                    "box bias knots need heights ascending in (0, 4] image heights, "
                    f"got {height} after {last}"
                )
            _check_insets(top, bottom, f"box bias knot at {height}")
            last = height

    @property
    def is_zero(self) -> bool:
        if self.by_height:
            return all(t == 0.0 and b == 0.0 for _, t, b in self.by_height)
        return self.top_fraction == 0.0 and self.bottom_fraction == 0.0

    def at(self, height_fraction: float) -> tuple[float, float]:
        """(top, bottom) insets of a person ``height_fraction`` image heights tall."""
        knots = self.by_height
        if not knots:
            return self.top_fraction, self.bottom_fraction
        if height_fraction <= knots[0][0]:
            return knots[0][1], knots[0][2]
        for (h0, t0, b0), (h1, t1, b1) in itertools.pairwise(knots):
            if height_fraction <= h1:
                w = (height_fraction - h0) / (h1 - h0)
                return t0 + w * (t1 - t0), b0 + w * (b1 - b0)
        return knots[-1][1], knots[-1][2]


def _check_insets(top: float, bottom: float, what: str) -> None:
    lo, hi = MIN_INSET_FRACTION, MAX_INSET_FRACTION
    if not (math.isfinite(top) and math.isfinite(bottom) and lo <= top < hi and lo <= bottom < hi):
        raise ValueError(
            f"{what} fractions must be in [{lo}, {hi}), got top {top}, bottom {bottom}"
        )


class GeometryError(ValueError):
    """A box from which no position can be derived (degenerate, outside, behind)."""


@dataclass(frozen=True, slots=True)
class RangeEstimate:
    """Depth behind the camera and its 1-sigma, with the method that produced it."""

    depth_m: float
    sigma_m: float
    method: str  # "fused" | "height" | "floor" | "head" | "width" | "width-cut"


@dataclass(frozen=True, slots=True)
class RearCamera:
    """Pinhole intrinsics and mount extrinsics of the rear camera."""

    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    height_m: float  # optical centre above the floor
    pitch_rad: float  # downward tilt
    offset_x_m: float  # camera x in the robot frame
    box_bias: BoxBias = BoxBias()  # the detector's box edges against head and feet
    # The bottom of a box cut at the top within this fraction of the image height of the
    # bottom border counts as cut (tracking.bottom_cut_band_fraction; module docstring).
    bottom_band_fraction: float = NEAR_BORDER_FRACTION

    @classmethod
    def from_mount(
        cls,
        mount: CameraMount,
        box_bias: BoxBias | None = None,
        bottom_band_fraction: float = NEAR_BORDER_FRACTION,
    ) -> RearCamera:
        return cls.from_camera(PinholeCamera.from_mount(mount), box_bias, bottom_band_fraction)

    @classmethod
    def from_camera(
        cls,
        camera: PinholeCamera,
        box_bias: BoxBias | None = None,
        bottom_band_fraction: float = NEAR_BORDER_FRACTION,
    ) -> RearCamera:
        """The tracker's view of the one camera model (escort_robot/camera_model.py): its
        intrinsics and mount, so that the sim's pixels and the tracker's agree."""
        return cls(
            width_px=camera.width_px,
            height_px=camera.height_px,
            fx_px=camera.fx_px,
            fy_px=camera.fy_px,
            cx_px=camera.cx_px,
            cy_px=camera.cy_px,
            height_m=camera.height_m,
            pitch_rad=camera.pitch_rad,
            offset_x_m=camera.offset_x_m,
            box_bias=box_bias or BoxBias(),
            bottom_band_fraction=bottom_band_fraction,
        )

    # ------------------------------------------------------------------ forward model

    def _to_camera(self, x_m: float, y_m: float, z_m: float) -> tuple[float, float, float]:
        """Robot-frame point -> (Xc, Yc, Zc) in metres."""
        rx, rz = x_m - self.offset_x_m, z_m - self.height_m
        s, c = math.sin(self.pitch_rad), math.cos(self.pitch_rad)
        return y_m, s * rx - c * rz, -c * rx - s * rz

    def project_point(self, x_m: float, y_m: float, z_m: float) -> tuple[float, float]:
        """Pixel (u, v) of a robot-frame point; GeometryError when it is behind the camera."""
        xc, yc, zc = self._to_camera(x_m, y_m, z_m)
        if zc <= 1e-6:
            raise GeometryError(f"point ({x_m:.2f}, {y_m:.2f}, {z_m:.2f}) m is behind the camera")
        return self.cx_px + self.fx_px * xc / zc, self.cy_px + self.fy_px * yc / zc

    def project_person(
        self, x_m: float, y_m: float, person_height_m: float, near_side_m: float = 0.0
    ) -> BoxPx:
        """The (unclipped) box the detector reports of a person standing at (x_m, y_m) in
        the robot frame.

        Rows: head and feet, moved in by :attr:`box_bias` (none by default: the ideal
        box). Columns: the mid-height point ± half the box width at that depth. Use
        :meth:`clip` for what a detector would report at the border. With
        ``near_side_m`` the person is centred at (x_m, y_m) and the box shows their near
        side, that much closer to the camera: the inverse of
        :meth:`ground_position_from_box` with the same ``near_side_m``.
        """
        if not person_height_m > 0.0:
            raise GeometryError(f"person_height_m must be > 0, got {person_height_m}")
        if near_side_m:
            x_m, y_m = self.farther(x_m, y_m, -near_side_m)
        _, v_top = self.project_point(x_m, y_m, person_height_m)
        _, v_bot = self.project_point(x_m, y_m, 0.0)
        span = v_bot - v_top
        top, bottom = self.box_bias.at(span / self.height_px)
        v_top, v_bot = v_top + top * span, v_bot - bottom * span
        u_mid, _ = self.project_point(x_m, y_m, 0.5 * person_height_m)
        zc_mid = self._to_camera(x_m, y_m, 0.5 * person_height_m)[2]
        half_w = 0.5 * self.fx_px * self.box_bias.width_m / zc_mid
        return BoxPx(u_mid - half_w, v_top, u_mid + half_w, v_bot)

    def clip(self, box: BoxPx) -> BoxPx | None:
        """The part of ``box`` inside the image; None when nothing of it is."""
        x1, x2 = max(box.x1_px, 0.0), min(box.x2_px, float(self.width_px))
        y1, y2 = max(box.y1_px, 0.0), min(box.y2_px, float(self.height_px))
        if x2 <= x1 or y2 <= y1:
            return None
        return BoxPx(x1, y1, x2, y2)

    # ------------------------------------------------------------------ inverse model

    def _tan_below_horizontal(self, v_px: float) -> float:
        """tan β of pixel row v: β = θ + atan((v - cy)/fy), the ray's angle below level."""
        beta = self.pitch_rad + math.atan((v_px - self.cy_px) / self.fy_px)
        if abs(beta) >= 0.5 * math.pi - 1e-6:
            raise GeometryError(f"pixel row {v_px:.1f} looks straight up or down")
        return math.tan(beta)

    def _tan_sigma(self, tan_beta: float) -> float:
        """1-sigma of tan β from edge jitter and pitch uncertainty: d(tan β) = sec²β dβ."""
        sigma_beta = math.hypot(PIXEL_SIGMA_PX / self.fy_px, PITCH_SIGMA_RAD)
        return (1.0 + tan_beta * tan_beta) * sigma_beta

    def _cut(self, box: BoxPx) -> tuple[bool, bool, bool, bool]:
        """(left, top, right, bottom): which box edges lie on (or near) the image border.

        Sides: within ``BORDER_MARGIN_PX``. Top and bottom: within
        ``NEAR_BORDER_FRACTION`` of the image height, for every box; the bottom of a box
        cut at the top within ``bottom_band_fraction`` of it (module docstring).
        """
        m = BORDER_MARGIN_PX
        near = max(NEAR_BORDER_FRACTION * self.height_px, m)
        top = box.y1_px <= near
        if top:  # a close person: the feet are likely out of view too
            near = max(near, self.bottom_band_fraction * self.height_px)
        bottom = box.y2_px >= self.height_px - near
        return (box.x1_px <= m, top, box.x2_px >= self.width_px - m, bottom)

    def feet_in_view(self, box: BoxPx) -> bool:
        """The box's bottom edge is clear of the image's bottom band: it is ranged by
        where the feet meet the floor (the floor or fused method)."""
        return not self._cut(box)[3]

    def _person_rows(self, depth_m: float, person_height_m: float) -> tuple[float, float]:
        """(head row, feet row) of a person ``depth_m`` behind the camera (unbiased)."""
        x_m = self.offset_x_m - max(depth_m, 0.05)
        _, v_top = self.project_point(x_m, 0.0, person_height_m)
        _, v_bot = self.project_point(x_m, 0.0, 0.0)
        return v_top, v_bot

    def person_rows(self, box: BoxPx, person_height_m: float) -> tuple[float, float]:
        """(head row, feet row) the detector's ``box`` stands for: its uncut edges moved
        out by :attr:`box_bias` (module docstring); a cut edge is returned as it is."""
        _, top_cut, _, bottom_cut = self._cut(box)
        y1, y2 = box.y1_px, box.y2_px
        bias = self.box_bias
        if bias.is_zero or (top_cut and bottom_cut):
            return y1, y2
        if not top_cut and not bottom_cut:
            # T (1 - t(T) - b(T)) = y2 - y1: a fixed point when the insets go by scale.
            t, b = bias.at((y2 - y1) / self.height_px)
            span = (y2 - y1) / (1.0 - t - b)
            for _ in range(4 if bias.by_height else 0):
                t, b = bias.at(span / self.height_px)
                span = (y2 - y1) / (1.0 - t - b)
            return y1 - t * span, y2 + b * span
        head, feet = y1, y2
        # T from the projection at the depth the uncut end gives: a fixed point, slower
        # to settle when the inset grows with T.
        for _ in range(12 if bias.by_height else 3):
            if bottom_cut:
                tan_top = self._tan_below_horizontal(head)
                drop = self.height_m - person_height_m
                if abs(tan_top) <= _MIN_TAN or drop * tan_top <= 0.0:
                    break
                v_top, v_bot = self._person_rows(drop / tan_top, person_height_m)
                t, _ = bias.at((v_bot - v_top) / self.height_px)
                head = y1 - t * (v_bot - v_top)
            else:
                tan_bot = self._tan_below_horizontal(feet)
                if tan_bot <= _MIN_TAN:
                    break
                v_top, v_bot = self._person_rows(self.height_m / tan_bot, person_height_m)
                _, b = bias.at((v_bot - v_top) / self.height_px)
                feet = y2 + b * (v_bot - v_top)
        return head, feet

    def height_from_box(self, box: BoxPx) -> float | None:
        """The person's height from a box with head and feet well inside the image: the
        floor range a = H / tan β_b times (tan β_b - tan β_t). None for any other box."""
        _check_box(box)
        _, top_cut, _, bottom_cut = self._cut(box)
        if top_cut or bottom_cut:
            return None
        head, feet = self.person_rows(box, 1.0)  # both ends uncut: no height needed
        t_top, t_bot = self._tan_below_horizontal(head), self._tan_below_horizontal(feet)
        if t_bot <= _MIN_TAN:
            return None
        return self.height_m / t_bot * (t_bot - t_top)

    def range_from_box(self, box: BoxPx, person_height_m: float) -> RangeEstimate:
        """Depth behind the camera (metres along -x), choosing the methods the box allows."""
        _check_box(box)
        if not person_height_m > 0.0:
            raise GeometryError(f"person_height_m must be > 0, got {person_height_m}")
        _, top_cut, _, bottom_cut = self._cut(box)
        head, feet = self.person_rows(box, person_height_m)
        t_top = self._tan_below_horizontal(head)
        t_bot = self._tan_below_horizontal(feet)
        estimates: list[RangeEstimate] = []
        if not top_cut and not bottom_cut:
            # a = h / (tan β_b - tan β_t); relative error from the height prior and both edges.
            span = t_bot - t_top
            if span > _MIN_TAN:
                a = person_height_m / span
                rel = math.hypot(
                    PERSON_HEIGHT_SIGMA_M / person_height_m,
                    math.sqrt(2.0) * PIXEL_SIGMA_PX / max(feet - head, 1.0),
                )
                estimates.append(RangeEstimate(a, a * rel, "height"))
        if not bottom_cut and t_bot > _MIN_TAN:
            # a = H / tan β_b; σ_a = a · σ_tan / tan β.
            a = self.height_m / t_bot
            estimates.append(RangeEstimate(a, a * self._tan_sigma(t_bot) / t_bot, "floor"))
        if bottom_cut and not top_cut:
            # Head row with the assumed height: H - h = a tan β_t.
            drop = self.height_m - person_height_m
            if abs(t_top) > _MIN_TAN and drop * t_top > 0.0:
                a = drop / t_top
                rel = math.hypot(self._tan_sigma(t_top) / abs(t_top), PERSON_HEIGHT_SIGMA_M / drop)
                estimates.append(RangeEstimate(a, a * rel, "head"))
        if not estimates:
            return self._range_from_width(box, person_height_m)
        if len(estimates) == 1:
            return estimates[0]
        # Inverse-variance fusion: a = Σ a_i/σ_i² / Σ 1/σ_i², 1/σ² = Σ 1/σ_i².
        weights = [1.0 / (e.sigma_m * e.sigma_m) for e in estimates]
        depth = sum(w * e.depth_m for w, e in zip(weights, estimates, strict=True)) / sum(weights)
        return RangeEstimate(depth, 1.0 / math.sqrt(sum(weights)), "fused")

    def _range_from_width(self, box: BoxPx, person_height_m: float) -> RangeEstimate:
        left, _, right, _ = self._cut(box)
        if (left and right) or box.width_px <= 1.0:
            raise GeometryError(
                f"box {_fmt(box)} is cut at top, bottom and both sides: no range from it"
            )
        # Zc_mid = fx W / width (W: the detector's box width of a person), and
        # Zc = a cos θ - r_z sin θ at the mid-height point.
        zc = self.fx_px * self.box_bias.width_m / box.width_px
        rz_mid = 0.5 * person_height_m - self.height_m
        depth = (zc + math.sin(self.pitch_rad) * rz_mid) / math.cos(self.pitch_rad)
        if not depth > 0.0:
            raise GeometryError(f"box {_fmt(box)} is too wide for a person in front of the camera")
        if left or right:
            # Beside the view, close: what is in view is narrower than the person, so this
            # depth is an upper bound (far by up to 2x with half of them in view). Better a
            # loose measurement than none: the escortee waiting there is re-acquired.
            return RangeEstimate(depth, 0.5 * depth, "width-cut")
        return RangeEstimate(depth, 0.3 * depth, "width")  # widths vary by ~30 %

    def _k(self, box: BoxPx, depth_m: float, person_height_m: float) -> float:
        """Zc of the person's mid-height point per metre of depth: k = cos θ - sin θ r_z/a.

        With head and feet in view r_z/a = -(tan β_t + tan β_b)/2 (see the module
        docstring); with either cut, the mid-height is taken from the assumed height.
        """
        _, top_cut, _, bottom_cut = self._cut(box)
        s, c = math.sin(self.pitch_rad), math.cos(self.pitch_rad)
        if not (top_cut or bottom_cut):
            head, feet = self.person_rows(box, person_height_m)
            t_top = self._tan_below_horizontal(head)
            t_bot = self._tan_below_horizontal(feet)
            return c + s * 0.5 * (t_top + t_bot)
        return c - s * (0.5 * person_height_m - self.height_m) / max(depth_m, 1e-3)

    def _centre_u(self, box: BoxPx, depth_m: float, k: float) -> float:
        """The box's centre column, corrected when a side edge is cut by the border."""
        left, _, right, _ = self._cut(box)
        if left == right:  # neither cut, or the person spans the whole width
            return box.centre_x_px
        half_w = 0.5 * self.fx_px * self.box_bias.width_m / max(depth_m * k, 1e-3)
        return box.x2_px - half_w if left else box.x1_px + half_w

    def _lateral_per_depth(self, box: BoxPx, depth_m: float, person_height_m: float) -> float:
        """m = y / a = Xn k for the person's centre column."""
        k = self._k(box, depth_m, person_height_m)
        return (self._centre_u(box, depth_m, k) - self.cx_px) / self.fx_px * k

    def ground_position_from_box(
        self, box: BoxPx, person_height_m: float, near_side_m: float = 0.0
    ) -> tuple[float, float, float]:
        """(x_m, y_m, range_sigma_m) of the person on the floor in the robot frame.

        ``range_sigma_m`` is the 1-sigma of the depth estimate; it is large for a box
        cut by the image border. ``near_side_m``: a box shows the body's near side (its
        bottom edge is the nearest foot); the person's centre lies this much farther
        along the ray (``docs/tracking.md``). GeometryError when the box admits no
        position.
        """
        rng = self.range_from_box(box, person_height_m)
        depth = rng.depth_m + near_side_m
        m = self._lateral_per_depth(box, depth, person_height_m)
        return self.offset_x_m - depth, depth * m, rng.sigma_m

    def farther(self, x_m: float, y_m: float, metres: float) -> tuple[float, float]:
        """The floor point ``metres`` farther from the camera than (x_m, y_m) on the same
        ray (nearer when negative; never past the camera)."""
        ray_x, ray_y = x_m - self.offset_x_m, y_m
        rng = math.hypot(ray_x, ray_y)
        if rng <= 1e-9:
            return x_m, y_m
        k = max(rng + metres, 1e-3) / rng
        return self.offset_x_m + k * ray_x, k * ray_y

    def position_from_distance(
        self, box: BoxPx, distance_m: float, person_height_m: float = 1.7
    ) -> tuple[float, float]:
        """(x_m, y_m) from the box's bearing and a measured distance.

        ``distance_m`` is the planar distance from the base centre (the same quantity as
        :attr:`Estimate.gap_m`). The person lies on the ray (x, y) = (ox - a, a m), with
        m = Xn k from the box; solve (ox - a)² + (a m)² = d² for the far root a. m depends
        weakly on a for a cut box (its k and side correction), so iterate a few times.
        ``person_height_m`` only matters for a box cut at the top or bottom.
        """
        _check_box(box)
        if not (math.isfinite(distance_m) and distance_m > 0.0):
            raise GeometryError(f"distance_m must be finite and > 0, got {distance_m}")
        ox = self.offset_x_m
        depth = max(distance_m + ox, 0.1)  # start from the distance behind the camera
        for _ in range(4):
            m = self._lateral_per_depth(box, depth, person_height_m)
            one_m2 = 1.0 + m * m
            disc = max(one_m2 * distance_m * distance_m - m * m * ox * ox, 0.0)
            depth = max((ox + math.sqrt(disc)) / one_m2, 1e-3)
        return ox - depth, depth * m


def _check_box(box: BoxPx) -> None:
    if not box.is_finite():
        raise GeometryError(f"box {box} has non-finite coordinates")
    if box.width_px <= 0.0 or box.height_px <= 0.0:
        raise GeometryError(f"box {_fmt(box)} is empty (x2 <= x1 or y2 <= y1)")


def _fmt(box: BoxPx) -> str:
    return f"({box.x1_px:.1f}, {box.y1_px:.1f}, {box.x2_px:.1f}, {box.y2_px:.1f}) px"
