"""A gap the robot can trust (issue 29, item 4): the range of boxes as a network draws
them (short of the border, short of head and feet, without the suitcase), the detector's
box bias undone, and the escortee's own height learned at acquisition."""

from __future__ import annotations

import math

import numpy as np
import pytest

from escort_robot.config import CameraMount, TrackingConfig
from escort_robot.tracking.geometry import BoxBias, RearCamera
from escort_robot.tracking.tracker import HEIGHT_LEARN_BOXES, SubjectTracker
from escort_robot.types import BoxPx, Observation, Odometry, PersonDetection

MOUNT = CameraMount()  # the default robot's: 1280x720, 90° hfov, 1.1 m high, 10° down
OFFSET_M = TrackingConfig().range_offset_m
# The shipped network's boxes at 640x360 (docs/tracking.md): top 7 % of the person's
# image height below the head, bottom 9 % above the feet.
NETWORK = BoxBias(top_fraction=0.07, bottom_fraction=0.09)


def gap_read(cam: RearCamera, box: BoxPx, height_m: float = 1.7) -> float:
    x, y, _ = cam.ground_position_from_box(box, height_m, OFFSET_M)
    return math.hypot(x, y)


def person_box(cam: RearCamera, gap_m: float, height_m: float = 1.7) -> BoxPx:
    """The clipped box ``cam``'s detector draws of a person centred ``gap_m`` behind."""
    box = cam.clip(cam.project_person(-gap_m, 0.0, height_m, OFFSET_M))
    assert box is not None
    return box


@pytest.mark.parametrize("gap_m", [1.2, 1.3, 1.4, 1.5])
def test_a_close_escortee_cut_at_head_and_feet_is_not_read_far(gap_m: float) -> None:
    """Following 1.2-1.5 m behind, head and feet out of view: the network's box stops
    15 px short of the top and bottom borders and leaves the pulled suitcase out, so it
    is as slim as a whole person's (a detector whose box of a close person is 0.32 m
    wide). Read as a whole person it was 0.4 m long."""
    cam = RearCamera.from_mount(MOUNT, BoxBias(width_m=0.32))
    full = person_box(cam, gap_m)
    assert full.y1_px == 0.0 and full.y2_px == MOUNT.height_px  # cut at both ends
    box = BoxPx(full.x1_px, 15.0, full.x2_px, MOUNT.height_px - 15.0)
    assert box.height_px > 2.5 * box.width_px  # slim: no squat test catches it
    assert gap_read(cam, box) == pytest.approx(gap_m, abs=0.1)


@pytest.mark.parametrize("gap_m", [2.0, 2.5, 3.0, 4.0, 6.0])
def test_the_detectors_box_bias_is_undone(gap_m: float) -> None:
    """A detector whose box edges stop short of head and feet: ranged as if they were on
    them, the gap reads long by 10-20 %; with its bias in the camera model, exactly."""
    biased = RearCamera.from_mount(MOUNT, NETWORK)
    box = person_box(biased, gap_m)
    assert gap_read(biased, box) == pytest.approx(gap_m, abs=0.02)
    naive = RearCamera.from_mount(MOUNT)
    assert gap_read(naive, box) - gap_m > 0.1 * gap_m


@pytest.mark.parametrize("pitch_deg", [0.0, 10.0])
def test_a_box_cut_at_one_end_is_unbiased_too(pitch_deg: float) -> None:
    """Head out of view (top cut: the floor range alone) or feet out of view (bottom
    cut: the head row): the uncut edge's bias is undone from the person's projection."""
    biased = RearCamera.from_mount(CameraMount(pitch_deg=pitch_deg), NETWORK)
    cut_ends = set()
    for gap_m in np.arange(1.3, 3.0, 0.05):
        box = person_box(biased, float(gap_m))
        _, top, _, bottom = biased._cut(box)
        if top == bottom:
            continue
        cut_ends.add("top" if top else "bottom")
        assert gap_read(biased, box) == pytest.approx(gap_m, abs=0.03)
    assert cut_ends == ({"top"} if pitch_deg == 10.0 else {"bottom"})


def test_the_motion_gate_predicts_the_box_the_detector_reports() -> None:
    """project_person, the motion gate's prediction, applies the same bias."""
    ideal, biased = RearCamera.from_mount(MOUNT), RearCamera.from_mount(MOUNT, NETWORK)
    a, b = ideal.project_person(-3.0, 0.2, 1.7), biased.project_person(-3.0, 0.2, 1.7)
    span = a.height_px
    assert b.y1_px == pytest.approx(a.y1_px + 0.07 * span)
    assert b.y2_px == pytest.approx(a.y2_px - 0.09 * span)
    assert (b.x1_px, b.x2_px) == pytest.approx((a.x1_px, a.x2_px))


def test_a_bias_out_of_range_is_refused() -> None:
    with pytest.raises(ValueError, match="fractions"):
        BoxBias(top_fraction=0.5)
    with pytest.raises(ValueError, match="fractions"):
        BoxBias(bottom_fraction=-0.3)
    with pytest.raises(ValueError, match="width"):
        BoxBias(width_m=0.0)
    with pytest.raises(ValueError, match="ascending"):
        BoxBias(by_height=((0.5, 0.0, 0.0), (0.4, 0.0, 0.0)))
    with pytest.raises(ValueError, match=r"knot at 0\.5 fractions"):
        BoxBias(by_height=((0.5, 0.45, 0.0),))


# ----------------------------------------- insets that go by the person's scale

# A detector like the shipped network in the closed loop (docs/tracking.md, "Insets by
# scale"): its box past a far person's head and feet, inside a near person's.
BY_SCALE = BoxBias(by_height=((0.25, -0.03, -0.05), (0.45, 0.02, 0.01), (0.75, 0.08, 0.09)))


def test_insets_by_scale_interpolate_between_knots_and_hold_past_the_ends() -> None:
    assert BY_SCALE.at(0.1) == (-0.03, -0.05)
    assert BY_SCALE.at(0.35) == pytest.approx((-0.005, -0.02))
    assert BY_SCALE.at(0.6) == pytest.approx((0.05, 0.05))
    assert BY_SCALE.at(2.0) == (0.08, 0.09)
    assert not BY_SCALE.is_zero and BoxBias(by_height=((0.3, 0.0, 0.0),)).is_zero


@pytest.mark.parametrize("gap_m", [2.0, 3.0, 4.0, 5.0, 6.0])
def test_insets_that_go_by_scale_are_undone_at_every_range(gap_m: float) -> None:
    """Ranged with the scale's own insets, exact; with the near person's pair at every
    range, a far person reads 0.2-0.6 m short (a box past the head is taken for a
    nearer person's box stopping short of it)."""
    biased = RearCamera.from_mount(MOUNT, BY_SCALE)
    box = person_box(biased, gap_m)
    assert gap_read(biased, box) == pytest.approx(gap_m, abs=0.02)
    near_pair = RearCamera.from_mount(MOUNT, BoxBias(0.08, 0.09))
    if gap_m >= 4.0:
        assert gap_m - gap_read(near_pair, box) > 0.05 * gap_m


@pytest.mark.parametrize("bias", [NETWORK, BY_SCALE], ids=["one pair", "by scale"])
def test_a_box_cut_at_one_end_is_unbiased_by_scale_too(bias: BoxBias) -> None:
    """Feet out of view (a level camera) or head out of view (pitched down): the uncut
    edge's inset is the one of the person's scale at the depth it gives."""
    for pitch_deg in (0.0, 10.0):
        cam = RearCamera.from_mount(CameraMount(pitch_deg=pitch_deg), bias)
        for gap_m in np.arange(1.3, 3.0, 0.05):
            box = person_box(cam, float(gap_m))
            _, top, _, bottom = cam._cut(box)
            if top != bottom:
                assert gap_read(cam, box) == pytest.approx(gap_m, abs=0.03)


def test_the_motion_gate_predicts_the_box_of_the_persons_scale() -> None:
    ideal, biased = RearCamera.from_mount(MOUNT), RearCamera.from_mount(MOUNT, BY_SCALE)
    for gap_m in (2.5, 5.0):
        a, b = ideal.project_person(-gap_m, 0.2, 1.7), biased.project_person(-gap_m, 0.2, 1.7)
        top, bottom = BY_SCALE.at(a.height_px / MOUNT.height_px)
        assert b.y1_px == pytest.approx(a.y1_px + top * a.height_px)
        assert b.y2_px == pytest.approx(a.y2_px - bottom * a.height_px)


# --------------------------------------------------- the escortee's own height


def _observe(tracker: SubjectTracker, t: float, box: BoxPx) -> bool:
    pose = Odometry(t, 0.0, 0.0, 0.0, 0.0, 0.0)
    return tracker.observe(Observation(t, 0, PersonDetection(box, 0.9)), pose)


def test_the_escortees_height_is_learned_at_acquisition_and_ranges_their_head_row() -> None:
    """A 1.55 m escortee, whole in view 3 m behind at the start: their height is learned
    from the floor range; later, feet out of view (a camera looking level), the head
    row gives their range as it is, where an assumed 1.70 m read it 0.3 m far."""
    mount = CameraMount(pitch_deg=0.0)
    cam = RearCamera.from_mount(mount)
    tracker = SubjectTracker(TrackingConfig(), mount, 0.3)
    assert tracker.person_height_m == 1.7
    rng = np.random.default_rng(0)
    t = 0.0
    for _ in range(HEIGHT_LEARN_BOXES):
        t += 1.0 / 30.0
        b = person_box(cam, 3.0, 1.55)
        j = rng.normal(0.0, 1.5, 4)
        noisy = BoxPx(b.x1_px + j[0], b.y1_px + j[1], b.x2_px + j[2], b.y2_px + j[3])
        assert _observe(tracker, t, noisy)
    assert tracker.person_height_m == pytest.approx(1.55, abs=0.03)
    head_only = person_box(cam, 1.7, 1.55)
    _, top, _, bottom = cam._cut(head_only)
    assert bottom and not top
    assert gap_read(cam, head_only, tracker.person_height_m) == pytest.approx(1.7, abs=0.05)
    assert gap_read(cam, head_only, 1.7) - 1.7 > 0.3
    tracker.reset()
    assert tracker.person_height_m == 1.7  # the next escortee is someone else


def test_boxes_of_someone_too_short_or_cut_teach_no_height() -> None:
    mount = CameraMount()
    cam = RearCamera.from_mount(mount)
    tracker = SubjectTracker(TrackingConfig(), mount, 0.3)
    t = 0.0
    for k in range(2 * HEIGHT_LEARN_BOXES):
        t += 1.0 / 30.0
        # a child-sized box at 3 m, then a close box cut at both ends
        box = person_box(cam, 3.0, 1.1) if k % 2 else person_box(cam, 1.3)
        _observe(tracker, t, box)
    assert tracker.person_height_m == 1.7
