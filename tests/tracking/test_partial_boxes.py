"""The close escortee's box stopping short of the bottom border (issue 29, item 4): the
shipped network's box of an escortee 1.3-1.5 m behind, head and feet out of view, often
ends 75-100 px of 720 above the bottom border; counted as whole at the feet, its floor
range alone reads them 0.4 m far, confidently. ``tracking.bottom_cut_band_fraction``
(default 0.10, today's band) at 0.15 counts such a box as cut at the feet
(docs/tracking.md: not shown better in the closed loop, so not the default)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from escort_robot.config import CameraMount, TrackingConfig
from escort_robot.tracking.geometry import BoxBias, RearCamera
from escort_robot.tracking.tracker import SubjectTracker
from escort_robot.types import BoxPx, Observation, Odometry, PersonDetection

MOUNT = CameraMount()  # the default robot's: 1280x720, 90° hfov, 1.1 m high, 10° down
# The shipped network's calibration (its model folder's box_calibration.json).
NETWORK = {"box_top_inset_fraction": 0.07, "box_bottom_inset_fraction": 0.09, "box_width_m": 0.44}
BIAS = BoxBias(0.07, 0.09, 0.44)
FRAME_S = 1.0 / 30.0
GAP_M = 1.4  # the demo's escortee follows 1.3-1.5 m behind: head and feet out of view


def tracker_of(**tracking: float) -> SubjectTracker:
    return SubjectTracker(TrackingConfig(**{**NETWORK, **tracking}), MOUNT, 0.3)


def observe(tracker: SubjectTracker, t: float, box: BoxPx) -> bool:
    pose = Odometry(t, 0.0, 0.0, 0.0, 0.0, 0.0)  # the robot stands
    return tracker.observe(Observation(t, 0, PersonDetection(box, 0.5)), pose)


def gap(tracker: SubjectTracker, t: float) -> float:
    return tracker.estimate(t, Odometry(t, 0.0, 0.0, 0.0, 0.0, 0.0)).gap_m


def whole_figure(cam: RearCamera, rng: np.random.Generator) -> BoxPx:
    """The network's box of the close escortee: cut at head and feet, stopping 15 px short
    of the top and bottom borders, its edges jittered by 2 px."""
    full = cam.clip(cam.project_person(-GAP_M, 0.0, 1.7, 0.19))
    assert full is not None and full.y1_px == 0.0 and full.y2_px == MOUNT.height_px
    j = rng.normal(0.0, 2.0, 2)
    return BoxPx(full.x1_px + j[0], 15.0, full.x2_px + j[1], MOUNT.height_px - 15.0)


def test_the_whole_figure_stopping_short_of_the_bottom_border_is_cut_at_the_feet() -> None:
    """The network's box of the close escortee often ends 75-100 px above the bottom
    border (the demo's 585-792 x 46-645 px at a true gap of 1.40 m). Outside a 10 % band
    it counted as whole at the feet, and its floor range alone read them 0.4 m far with
    a 0.05 m sigma; in the 15 % band it is cut at both ends and ranged by its width."""
    reads = {}
    for band in (0.15, 0.10):
        cam = RearCamera.from_mount(MOUNT, BIAS, band)
        figure = whole_figure(cam, np.random.default_rng(0))
        box = BoxPx(figure.x1_px, 46.0, figure.x2_px, 645.0)
        x, y, _ = cam.ground_position_from_box(box, 1.7, 0.19)
        reads[band] = math.hypot(x, y), cam.range_from_box(box, 1.7).method
    assert reads[0.15][1] == "width"
    assert reads[0.15][0] == pytest.approx(GAP_M, abs=0.1)
    assert reads[0.10][1] == "floor" and reads[0.10][0] - GAP_M > 0.3


def test_the_band_reaches_the_tracker_from_the_configuration() -> None:
    """10 % by default (the behaviour before the key; 15 % was not shown better in the
    closed loop: docs/tracking.md); the configuration's value otherwise."""
    assert tracker_of().camera.bottom_band_fraction == 0.1
    assert tracker_of(bottom_cut_band_fraction=0.15).camera.bottom_band_fraction == 0.15


def test_the_tracked_gap_stays_put_when_the_box_stops_short_of_the_border() -> None:
    """The demo's pattern: the whole figure's box reaching into the band and one stopping
    75-100 px above the border, in turns. With a 10 % band the short ones were ranged by
    their bottom edge alone (sigma 0.05 m) and pulled the track 0.4 m out."""
    worst = {}
    for band in (0.15, 0.10):
        tracker = tracker_of(bottom_cut_band_fraction=band)
        rng = np.random.default_rng(0)
        t, worst[band] = 0.0, 0.0
        for k in range(60):
            t += FRAME_S
            box = whole_figure(tracker.camera, rng)
            if k % 2:
                box = BoxPx(box.x1_px, 46.0, box.x2_px, 720.0 - rng.uniform(75.0, 100.0))
            observe(tracker, t, box)
            if k >= 10:
                worst[band] = max(worst[band], abs(gap(tracker, t) - GAP_M))
    assert worst[0.15] < 0.15
    assert worst[0.10] > 0.25


def test_a_whole_persons_box_keeps_the_narrow_band() -> None:
    """Head in view: the wider band does not apply, so a whole person 2.3 m away, their
    feet 11-15 % of the image height above the bottom, is still ranged by floor and
    height (their height is learned from such boxes)."""
    cam = RearCamera.from_mount(MOUNT, BIAS, 0.15)
    box = BoxPx(600.0, 100.0, 700.0, 630.0)
    assert cam._cut(box) == (False, False, False, False)
    assert cam.range_from_box(box, 1.7).method == "fused"
    top_cut = BoxPx(600.0, 40.0, 700.0, 630.0)
    assert cam._cut(top_cut) == (False, True, False, True)
