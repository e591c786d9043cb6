"""The renderer: determinism, pinhole geometry of people, occlusion, gait, look-alikes."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import cv2
import numpy as np
import pytest

from escort_robot.world.camera import PinholeCamera
from escort_robot.world.identity import (
    Appearance,
    BagKind,
    HairStyle,
    appearance_for,
    lookalike_of,
)
from escort_robot.world.people import PersonState
from escort_robot.world.render import Renderer
from escort_robot.world.render_people_parts import TOE_FORWARD_M
from escort_robot.world.sequences import random_spec, run_sequence
from escort_robot.world.venue import Venue

cv2.setNumThreads(1)


@dataclass
class StillWorld:
    """The part of a world the renderer reads: people standing where we put them."""

    people: tuple[PersonState, ...]
    t_s: float = 0.0

    @property
    def escortee(self) -> PersonState:
        return self.people[0]


@pytest.fixture(scope="module")
def venue() -> Venue:
    return Venue.generate(11, "airport")  # wide halls: room to place people


def robot_pose(venue: Venue) -> tuple[float, float, float]:
    # In the first corridor, looking back through the first hall: 25+ m of free floor.
    return venue.route.point_at(20.0)


def person(
    venue: Venue,
    identity: int,
    back_m: float,
    left_m: float = 0.0,
    speed_mps: float = 0.0,
    phase: float = 0.0,
    is_escortee: bool = False,
    appearance: Appearance | None = None,
) -> PersonState:
    """A person ``back_m`` behind the robot, ``left_m`` to its left, facing the robot."""
    x, y, yaw = robot_pose(venue)
    px = x - back_m * math.cos(yaw) - left_m * math.sin(yaw)
    py = y - back_m * math.sin(yaw) + left_m * math.cos(yaw)
    a = appearance or dataclasses.replace(
        appearance_for(identity), bag_kind=BagKind.NONE, hair_style=HairStyle.SHORT
    )
    return PersonState(
        identity, px, py, math.atan2(y - py, x - px), speed_mps, phase, is_escortee, a
    )


def expected_v(cam: PinholeCamera, depth_m: float, z_m: float) -> float:
    """Image row of a robot-frame point (-depth_m, 0, z_m), straight from the pinhole model."""
    p = math.radians(cam.pitch_deg)
    dx = -depth_m - cam.offset_x_m  # along the robot's x, from the optical centre
    dz = z_m - cam.height_m
    y_cam = math.sin(p) * dx - math.cos(p) * dz  # image down
    z_cam = -math.cos(p) * dx - math.sin(p) * dz  # along the optical axis
    return cam.cy_px + cam.fy_px * y_cam / z_cam


@pytest.mark.parametrize("gap_m", [3.0, 5.0, 8.0])
def test_box_height_follows_the_pinhole_model(venue: Venue, gap_m: float) -> None:
    cam = PinholeCamera().scaled(640, 360)
    renderer = Renderer(cam, venue, noise=False, blur=False)
    p = person(venue, 5, gap_m, is_escortee=True)
    _, labels = renderer.render(StillWorld((p,)), robot_pose(venue), 0.0, np.random.default_rng(0))
    box = labels.escortee.box
    assert box is not None
    s = p.appearance.height_m / 1.7
    top = expected_v(cam, gap_m, p.appearance.height_m)
    bottom = expected_v(cam, gap_m - TOE_FORWARD_M * s, 0.0)  # toes are nearest the camera
    assert abs(box.y1_px - top) <= 1.5
    assert abs(box.y2_px - bottom) <= 1.5
    assert abs(box.height_px - (bottom - top)) <= 2.0
    assert abs(box.centre_x_px - cam.cx_px) <= 1.5
    assert labels.escortee.visible_fraction > 0.97
    assert labels.gap_m == pytest.approx(gap_m, abs=1e-6)


def test_a_person_to_the_left_appears_on_the_right(venue: Venue) -> None:
    cam = PinholeCamera().scaled(320, 192)
    renderer = Renderer(cam, venue, noise=False, blur=False)
    p = person(venue, 6, 4.0, left_m=1.0, is_escortee=True)
    _, labels = renderer.render(StillWorld((p,)), robot_pose(venue), 0.0, np.random.default_rng(0))
    box = labels.escortee.box
    assert box is not None
    expected_u = cam.cx_px + cam.fx_px * 1.0 / (4.0 + cam.offset_x_m)
    assert abs(box.centre_x_px - expected_u) < 3.0


def test_someone_in_between_really_hides_the_escortee(venue: Venue) -> None:
    cam = PinholeCamera().scaled(320, 192)
    renderer = Renderer(cam, venue, noise=False, blur=False)
    escortee = person(venue, 7, 4.0, is_escortee=True)
    alone, alone_labels = renderer.render(
        StillWorld((escortee,)), robot_pose(venue), 0.0, np.random.default_rng(0)
    )
    blocker = person(venue, 8, 2.2)
    image, labels = renderer.render(
        StillWorld((escortee, blocker)), robot_pose(venue), 0.0, np.random.default_rng(0)
    )
    e = labels.escortee
    b = next(p for p in labels.people if p.identity == 8)
    assert alone_labels.escortee.visible_fraction > 0.97
    assert e.visible_fraction < 0.4
    assert b.visible_fraction > 0.9
    assert labels.people[0].identity == 8  # nearest first
    # The escortee's torso pixels now show the blocker, not the escortee.
    u, v = int(cam.cx_px), int(expected_v(cam, 4.0, 1.2))
    assert not np.array_equal(alone[v, u], image[v, u])
    # The pixel owners say the same: that pixel is the blocker's, and each person's
    # pixels are bounded by their visible box.
    assert labels.owners is not None and labels.owners.shape == image.shape[:2]
    assert labels.people[int(labels.owners[v, u]) - 1].identity == 8
    for slot, p in enumerate(labels.people, start=1):
        rows, cols = np.nonzero(labels.owners == slot)
        assert p.box is not None and rows.size > 0
        assert (cols.min(), rows.min(), cols.max() + 1, rows.max() + 1) == (
            p.box.x1_px,
            p.box.y1_px,
            p.box.x2_px,
            p.box.y2_px,
        )


def test_a_wall_hides_a_person_behind_it(venue: Venue) -> None:
    cam = PinholeCamera().scaled(320, 192)
    renderer = Renderer(cam, venue, noise=False, blur=False)
    x, y, yaw = robot_pose(venue)
    wall_m = venue.clearance_m(x, y, -math.cos(yaw), -math.sin(yaw), max_m=40.0)
    assert wall_m < 38.0, "a wall behind the start of the route"
    front = person(venue, 9, wall_m - 1.0, is_escortee=True)
    behind = person(venue, 10, wall_m + 1.5)
    _, labels = renderer.render(
        StillWorld((front, behind)), robot_pose(venue), 0.0, np.random.default_rng(0)
    )
    hidden = [p for p in labels.people if p.identity == 10]
    assert labels.escortee.box is not None and labels.escortee.visible_fraction > 0.9
    assert all(p.box is None and p.visible_fraction == 0.0 for p in hidden)


def test_legs_move_only_when_walking(venue: Venue) -> None:
    cam = PinholeCamera().scaled(320, 192)
    renderer = Renderer(cam, venue, noise=False, blur=False)
    rng = np.random.default_rng(0)

    def frame(speed: float, phase: float) -> np.ndarray:
        p = person(venue, 12, 3.0, speed_mps=speed, phase=phase, is_escortee=True)
        return renderer.render(StillWorld((p,)), robot_pose(venue), 0.0, rng)[0]

    assert np.array_equal(frame(0.0, 0.3), frame(0.0, 2.0))  # standing: phase means nothing
    assert not np.array_equal(frame(1.3, 0.3), frame(1.3, 2.0))


def test_a_lookalike_is_hard_to_tell_apart_at_distance(venue: Venue) -> None:
    """At 10 m a look-alike's colours are far closer to the escortee's than a stranger's."""
    cam = PinholeCamera().scaled(320, 192)
    renderer = Renderer(cam, venue, noise=False, blur=False)
    rng = np.random.default_rng(0)

    def mean_colour(a: Appearance) -> np.ndarray:
        p = person(venue, 1, 10.0, is_escortee=True, appearance=a)
        image, labels = renderer.render(StillWorld((p,)), robot_pose(venue), 0.0, rng)
        b = labels.escortee.box
        assert b is not None
        crop = image[int(b.y1_px) : int(b.y2_px), int(b.x1_px) : int(b.x2_px)].reshape(-1, 3)
        return crop.astype(float).mean(axis=0)

    lookalike_gaps, stranger_gaps = [], []
    for identity in range(20, 30):
        a = appearance_for(identity)
        twin = lookalike_of(a, np.random.default_rng(identity))
        stranger = appearance_for(identity + 1000)
        ref = mean_colour(a)
        lookalike_gaps.append(np.linalg.norm(mean_colour(twin) - ref))
        stranger_gaps.append(np.linalg.norm(mean_colour(stranger) - ref))
    assert np.median(lookalike_gaps) < 0.35 * np.median(stranger_gaps)


def test_same_seed_gives_byte_identical_frames() -> None:
    def frames(seed: int) -> list[bytes]:
        spec = random_spec(np.random.default_rng(seed), 123, (0, 800_000), frames=6)
        cam = PinholeCamera().scaled(160, 96)
        return [f.image.tobytes() for f in run_sequence(spec, cam)]

    first = frames(42)
    assert first == frames(42)
    assert first != frames(43)


def test_noise_and_blur_change_pixels_not_labels(venue: Venue) -> None:
    cam = PinholeCamera().scaled(160, 96)
    p = person(venue, 13, 3.0, is_escortee=True)
    clean = Renderer(cam, venue, noise=False, blur=False)
    real = Renderer(cam, venue)
    a, la = clean.render(StillWorld((p,)), robot_pose(venue), 1.0, np.random.default_rng(0))
    b, lb = real.render(StillWorld((p,)), robot_pose(venue), 1.0, np.random.default_rng(0))
    assert la == lb
    diff = np.abs(a.astype(int) - b.astype(int))
    assert 0.5 < diff.mean() < 12.0
