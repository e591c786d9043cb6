"""SubjectTracker end to end: boxes from a moving robot in, robot-frame estimates out."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from escort_robot.config import CameraMount, TrackingConfig
from escort_robot.tracking.geometry import RearCamera
from escort_robot.tracking.tracker import SubjectTracker
from escort_robot.types import Action, BoxPx, Observation, Odometry, PersonDetection

FPS = 30.0
MAX_AGE_S = 0.3
MOUNT = CameraMount()
CAM = RearCamera.from_mount(MOUNT)


def make_tracker() -> SubjectTracker:
    return SubjectTracker(TrackingConfig(), MOUNT, MAX_AGE_S)


def pose_at(t: float, speed_mps: float = 0.0, yaw_rate: float = 0.0) -> Odometry:
    """A base driving at constant speed and turn rate from the origin along +x."""
    if abs(yaw_rate) < 1e-12:
        return Odometry(t, speed_mps * t, 0.0, 0.0, speed_mps, 0.0)
    yaw = yaw_rate * t
    r = speed_mps / yaw_rate
    return Odometry(t, r * math.sin(yaw), r * (1.0 - math.cos(yaw)), yaw, speed_mps, yaw_rate)


def box_of(world_xy: tuple[float, float], pose: Odometry, height_m: float = 1.7) -> BoxPx:
    """The box of a person centred at ``world_xy``: it shows the near side,
    range_offset_m nearer the camera (as in a rendered frame)."""
    dx, dy = world_xy[0] - pose.x_m, world_xy[1] - pose.y_m
    c, s = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
    x, y = c * dx + s * dy, -s * dx + c * dy
    box = CAM.clip(CAM.project_person(x, y, height_m, TrackingConfig().range_offset_m))
    assert box is not None, "test person outside the image"
    return box


def obs_of(
    t: float,
    box: BoxPx | None,
    k: int = 0,
    probs: tuple[float, float, float] | None = None,
    distance_m: float | None = None,
) -> Observation:
    subject = None if box is None else PersonDetection(box, 0.9)
    return Observation(t, k, subject, subject_distance_m=distance_m, action_probs=probs)


def follow(
    tracker: SubjectTracker,
    seconds: float,
    person: object,
    speed_mps: float = 0.0,
    yaw_rate: float = 0.0,
    t0: float = 0.0,
    noise_px: float = 0.0,
    seed: int = 0,
) -> list[bool]:
    """Feed ``seconds`` of frames; ``person(t)`` gives the escortee's world position."""
    rng = np.random.default_rng(seed)
    accepted = []
    for k in range(round(seconds * FPS)):
        t = t0 + k / FPS
        pose = pose_at(t, speed_mps, yaw_rate)
        b = box_of(person(t), pose)  # type: ignore[operator]
        if noise_px:
            j = rng.normal(0.0, noise_px, 4)
            b = BoxPx(b.x1_px + j[0], b.y1_px + j[1], b.x2_px + j[2], b.y2_px + j[3])
        accepted.append(tracker.observe(obs_of(t, b, k), pose))
    return accepted


def test_before_any_measurement_nothing_is_seen_and_nothing_is_nan() -> None:
    est = make_tracker().estimate(1.0, pose_at(1.0))
    assert not est.seen and est.confidence == 0.0
    assert est.measurement_age_s == math.inf
    assert (est.gap_m, est.bearing_rad, est.gap_rate_mps) == (0.0, 0.0, 0.0)
    assert math.isfinite(est.gap_sigma_m) and sum(est.action_probs) == pytest.approx(1.0)


def test_stationary_escortee_behind_a_robot_driving_forward() -> None:
    tr = make_tracker()
    follow(tr, 3.0, lambda t: (-2.5, 0.3), speed_mps=1.0)
    now = 3.0
    est = tr.estimate(now, pose_at(now, 1.0))
    assert est.seen
    assert est.gap_rate_mps == pytest.approx(1.0, abs=0.1)  # the gap opens at 1 m/s
    vx, vy = tr.position_filter.velocity_mps
    assert math.hypot(vx, vy) < 0.1  # and the escortee is not mistaken for moving
    assert est.gap_m == pytest.approx(math.hypot(-2.5 - now, 0.3), abs=0.15)
    assert est.x_m < 0.0 and est.bearing_rad > 0.0  # behind, to the robot's left


def test_escortee_walking_with_the_robot_has_zero_gap_rate() -> None:
    tr = make_tracker()
    follow(tr, 3.0, lambda t: (t * 1.0 - 2.0, -0.2), speed_mps=1.0)
    est = tr.estimate(3.0, pose_at(3.0, 1.0))
    assert est.gap_rate_mps == pytest.approx(0.0, abs=0.1)
    assert est.gap_m == pytest.approx(math.hypot(2.0, 0.2), abs=0.1)
    assert tr.position_filter.velocity_mps[0] == pytest.approx(1.0, abs=0.1)


def test_turning_in_place_moves_the_bearing_not_the_gap() -> None:
    tr = make_tracker()
    follow(tr, 1.5, lambda t: (-3.0, 0.0), yaw_rate=0.3)
    est = tr.estimate(1.5, pose_at(1.5, 0.0, 0.3))
    assert est.gap_rate_mps == pytest.approx(0.0, abs=0.1)
    assert est.gap_m == pytest.approx(3.0, abs=0.15)
    # The base turned left by 0.45 rad, so a person fixed behind it appears to its left.
    assert est.bearing_rad == pytest.approx(0.45, abs=0.03)


def test_coasting_extrapolates_and_grows_uncertainty_until_unseen() -> None:
    tr = make_tracker()
    follow(tr, 2.0, lambda t: (-2.0 - 0.5 * t, 0.0))  # walking away at 0.5 m/s
    last_t = 2.0 - 1.0 / FPS
    prev = tr.estimate(last_t, pose_at(last_t))
    assert prev.seen
    sigmas, gaps, seen = [prev.gap_sigma_m], [prev.gap_m], []
    for k in range(1, 45):
        t = last_t + k / FPS
        tr.observe(obs_of(t, None, k), pose_at(t))  # missed detections
        est = tr.estimate(t, pose_at(t))
        sigmas.append(est.gap_sigma_m)
        gaps.append(est.gap_m)
        assert est.seen == (est.measurement_age_s <= MAX_AGE_S)
        seen.append(est.seen)
    assert all(seen[:8]) and not any(seen[9:])  # 0.3 s = 9 frames (frame 9: float tie)
    assert all(b > a for a, b in itertools.pairwise(sigmas))
    assert gaps[-1] - gaps[0] == pytest.approx(0.5 * 44 / FPS, abs=0.15)  # still walking away
    # Coasting on until lost: the uncertainty keeps growing, then stays at the loss level
    # and the reported position freezes where the track was lost (no jump back).
    for k in range(45, 200):
        t = last_t + k / FPS
        tr.observe(obs_of(t, None, k), pose_at(t))
        est = tr.estimate(t, pose_at(t))
        assert est.gap_sigma_m >= sigmas[-1] and est.confidence < 0.5
        assert abs(est.gap_m - gaps[-1]) < 0.05  # ~0.017 m per frame while still coasting
        sigmas.append(est.gap_sigma_m)
        gaps.append(est.gap_m)
    assert sigmas[-1] == TrackingConfig().max_position_sigma_m
    assert est.confidence == 0.0


def test_estimate_does_not_change_the_filter() -> None:
    tr = make_tracker()
    follow(tr, 1.0, lambda t: (-2.0, 0.0))
    before = tr.position_filter.state
    tr.estimate(5.0, pose_at(5.0))
    np.testing.assert_array_equal(tr.position_filter.state, before)


def test_impostor_is_rejected_and_does_not_move_the_estimate() -> None:
    tr = make_tracker()
    follow(tr, 2.0, lambda t: (t - 4.0, 0.0), speed_mps=1.0)
    t = 2.0 + 0.1
    pose = pose_at(t, 1.0)
    expected = tr.estimate(t, pose)
    impostor = box_of((t - 4.0, 3.0), pose)  # 3 m sideways, 0.1 s after the last frame
    assert not tr.observe(obs_of(t, impostor), pose)
    after = tr.estimate(t, pose)
    assert (after.x_m, after.y_m) == pytest.approx((expected.x_m, expected.y_m), abs=1e-9)
    assert after.rejected_measurements == 1
    t2 = t + 1.0 / FPS
    assert tr.observe(obs_of(t2, box_of((t2 - 4.0, 0.0), pose_at(t2, 1.0))), pose_at(t2, 1.0))
    assert tr.estimate(t2, pose_at(t2, 1.0)).rejected_measurements == 0


def test_genuine_escortee_is_always_accepted() -> None:
    def wander(t: float) -> tuple[float, float]:
        # Speeds up from 0.6 to 1.4 m/s and sways 0.4 m side to side behind a turning robot.
        return 0.6 * t + 0.2 * t * t - 2.5, 0.4 * math.sin(1.5 * t)

    for seed in range(3):
        tr = make_tracker()
        accepted = follow(tr, 4.0, wander, speed_mps=1.0, yaw_rate=0.05, noise_px=2.0, seed=seed)
        assert all(accepted)


def test_lost_track_reinitialises_on_a_far_detection() -> None:
    tr = make_tracker()
    follow(tr, 1.0, lambda t: (-2.0, 0.0))
    for k in range(1, 150):  # five seconds unseen
        t = 1.0 + k / FPS
        tr.observe(obs_of(t, None), pose_at(t))
    lost = tr.estimate(6.0, pose_at(6.0))
    assert not lost.seen and lost.confidence == 0.0
    # Re-acquisition: the fifth consecutive consistent box (reacquire_frames) restarts it.
    assert boxes_at(tr, 6.0, [(-5.0, 2.5)] * 5) == [False] * 4 + [True]
    t = 6.0 + 4 / FPS
    est = tr.estimate(t, pose_at(t))
    assert est.seen and est.gap_m == pytest.approx(math.hypot(5.0, 2.5), abs=0.3)


def unseen_for(tr: SubjectTracker, t0: float, seconds: float) -> float:
    """Frames without a subject from ``t0``; returns the next frame's time."""
    n = round(seconds * FPS)
    for k in range(n):
        tr.observe(obs_of(t0 + k / FPS, None), pose_at(t0 + k / FPS))
    return t0 + n / FPS


def boxes_at(tr: SubjectTracker, t0: float, places: list[tuple[float, float]]) -> list[bool]:
    """One frame per world position from ``t0`` (a standing robot): the tracker's verdicts."""
    verdicts = []
    for k, xy in enumerate(places):
        t = t0 + k / FPS
        verdicts.append(tr.observe(obs_of(t, box_of(xy, pose_at(t))), pose_at(t)))
    return verdicts


def test_after_an_occlusion_a_strangers_few_boxes_do_not_take_the_track() -> None:
    tr = make_tracker()
    follow(tr, 2.0, lambda t: (-2.3, 0.0))
    t = unseen_for(tr, 2.0, 0.6)  # hidden behind a passer-by: unseen, track still alive
    assert not tr.estimate(t, pose_at(t)).seen and tr.position_filter.alive
    # A stranger 0.8 m beyond, at the image's side, for four frames.
    assert boxes_at(tr, t, [(-3.1, 1.2)] * 4) == [False] * 4
    t += 4 / FPS
    est = tr.estimate(t, pose_at(t))
    assert not est.seen and est.gap_m == pytest.approx(2.3, abs=0.2)  # not pulled away
    # A frame without them breaks the run; the escortee's own five boxes then restart it.
    t = unseen_for(tr, t, 1.0 / FPS)
    assert boxes_at(tr, t, [(-2.3, 0.0)] * 5) == [False] * 4 + [True]
    t += 4 / FPS
    est = tr.estimate(t, pose_at(t))
    assert est.seen and est.gap_m == pytest.approx(2.3, abs=0.15)


def test_re_acquisition_restarts_its_count_on_an_inconsistent_box() -> None:
    tr = make_tracker()
    follow(tr, 1.0, lambda t: (-2.0, 0.0))
    t = unseen_for(tr, 1.0, 0.5)
    places = [(-2.0, 0.0)] * 3 + [(-4.5, -2.0)] + [(-2.0, 0.0)] * 5  # a stranger's box between
    assert boxes_at(tr, t, places) == [False] * 8 + [True]


def test_re_acquisition_from_the_first_box_when_configured() -> None:
    tr = SubjectTracker(TrackingConfig(reacquire_frames=1), MOUNT, MAX_AGE_S)
    follow(tr, 1.0, lambda t: (-2.0, 0.0))
    t = unseen_for(tr, 1.0, 0.5)
    assert boxes_at(tr, t, [(-2.0, 0.0)]) == [True]
    with pytest.raises(ValueError, match="reacquire_frames"):
        TrackingConfig(reacquire_frames=0)


def test_supplied_distance_overrides_the_height_assumption() -> None:
    tr = make_tracker()
    for k in range(30):
        t = k / FPS
        short = box_of((-4.0, 0.5), pose_at(t), height_m=1.3)  # a child: box range too far
        tr.observe(obs_of(t, short, k, distance_m=math.hypot(4.0, 0.5)), pose_at(t))
    est = tr.estimate(1.0, pose_at(1.0))
    assert est.gap_m == pytest.approx(math.hypot(4.0, 0.5), abs=0.05)


def test_action_probabilities_are_smoothed_and_absent_ones_leave_the_filter() -> None:
    tr = make_tracker()
    pose = pose_at(0.0)
    for k in range(30):
        tr.observe(obs_of(k / FPS, box_of((-2.0, 0.0), pose), k, (0.1, 0.1, 0.8)), pose)
    est = tr.estimate(1.0, pose)
    assert est.action == Action.STOPPING and sum(est.action_probs) == pytest.approx(1.0)
    held = est.action_probs
    for k in range(30, 60):
        tr.observe(obs_of(k / FPS, box_of((-2.0, 0.0), pose), k), pose)  # no classifier
    assert tr.estimate(2.0, pose).action_probs == held


def test_unusable_box_is_a_miss_not_a_crash() -> None:
    tr = make_tracker()
    follow(tr, 1.0, lambda t: (-2.0, 0.0))
    bad = BoxPx(10.0, math.nan, 20.0, 30.0)
    assert not tr.observe(obs_of(1.0, bad), pose_at(1.0))
    assert tr.unusable_boxes == 1
    assert tr.estimate(1.0, pose_at(1.0)).seen  # still coasting on a fresh track


def test_reset_forgets_the_escortee() -> None:
    tr = make_tracker()
    follow(tr, 1.0, lambda t: (-2.0, 0.0))
    tr.reset()
    est = tr.estimate(1.0, pose_at(1.0))
    assert not est.seen and est.measurement_age_s == math.inf


def test_non_finite_pose_is_a_clear_error() -> None:
    tr = make_tracker()
    bad = Odometry(0.0, math.nan, 0.0, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="odometry pose must be finite"):
        tr.estimate(0.0, bad)
    with pytest.raises(ValueError, match="odometry pose must be finite"):
        tr.observe(obs_of(0.0, None), bad)
