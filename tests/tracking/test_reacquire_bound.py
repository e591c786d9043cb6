"""Re-acquisition after a loss is bounded (issue 29, item 3c): with boxes as the oracle
gives them (1.5 px jitter, 3 % of frames missed), the tracker reports the escortee seen
again within 1 s of their first box, wherever they stand in view."""

from __future__ import annotations

import math

import numpy as np
import pytest

from escort_robot.config import CameraMount, TrackingConfig
from escort_robot.tracking.geometry import RearCamera
from escort_robot.tracking.tracker import SubjectTracker
from escort_robot.types import BoxPx, Observation, Odometry, PersonDetection

FPS = 30.0
MOUNT = CameraMount()
CAM = RearCamera.from_mount(MOUNT)
OFFSET_M = TrackingConfig().range_offset_m
STILL = Odometry(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # halted: the robot waits where it stopped


def _box(x_m: float, y_m: float, rng: np.random.Generator) -> BoxPx | None:
    box = CAM.clip(CAM.project_person(x_m, y_m, 1.7, OFFSET_M))
    if box is None:
        return None
    j = rng.normal(0.0, 1.5, 4)
    return BoxPx(box.x1_px + j[0], box.y1_px + j[1], box.x2_px + j[2], box.y2_px + j[3])


def _feed(tracker: SubjectTracker, t: float, box: BoxPx | None) -> None:
    subject = None if box is None else PersonDetection(box, 0.9)
    tracker.observe(Observation(t, 0, subject), STILL)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize(
    "back_at",
    [(-1.3, 0.0), (-1.5, 0.5), (-1.3, 0.9), (-2.2, -0.6), (-3.5, 1.0), (-5.0, 0.0)],
    ids=["close", "close-beside", "close-cut-at-a-side", "mid-side", "far-side", "far"],
)
def test_the_escortee_is_seen_again_within_a_second_of_coming_back(
    back_at: tuple[float, float], seed: int
) -> None:
    rng = np.random.default_rng(seed)
    tracker = SubjectTracker(TrackingConfig(), MOUNT, 0.3)
    t = 0.0
    for _ in range(round(2.0 * FPS)):  # tracked 1.5 m behind
        t += 1.0 / FPS
        _feed(tracker, t, _box(-1.5, 0.0, rng))
    assert tracker.estimate(t, STILL).seen
    for _ in range(round(3.0 * FPS)):  # stepped out of view
        t += 1.0 / FPS
        _feed(tracker, t, None)
    assert not tracker.estimate(t, STILL).seen
    back_s = t + 1.0 / FPS
    while t < back_s + 1.0:
        t += 1.0 / FPS
        missed = rng.random() < 0.03
        _feed(tracker, t, None if missed else _box(*back_at, rng))
        est = tracker.estimate(t, STILL)
        if est.seen:
            # Where they are; one cut at a side may read their hidden part farther.
            box = CAM.clip(CAM.project_person(*back_at, 1.7, OFFSET_M))
            assert box is not None
            left, _, right, _ = CAM._cut(box)
            tol = 1.0 if left or right else 0.3
            assert math.hypot(est.x_m - back_at[0], est.y_m - back_at[1]) < tol
            return
    pytest.fail(f"not seen again within 1 s of coming back at {back_at}")
