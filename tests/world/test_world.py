"""The escort world: scripted escortee motions, the paper's label rule, crowd, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from escort_robot.types import Action
from escort_robot.world.camera import PinholeCamera
from escort_robot.world.labels import action_for
from escort_robot.world.render import Renderer
from escort_robot.world.venue import Venue
from escort_robot.world.world import CrowdSpec, EscortScript, Segment, World

DT = 1.0 / 30.0


@pytest.fixture(scope="module")
def mall() -> Venue:
    return Venue.generate(3, "mall")


def drive(world: World, venue: Venue, seconds: float, speed_mps: float, s_m: float) -> float:
    """Move the robot along the route at a constant speed; return its new arc length."""
    for _ in range(round(seconds / DT)):
        s_m += speed_mps * DT
        world.step(DT, venue.route.point_at(s_m), speed_mps)
    return s_m


def robot_frame(world: World, venue: Venue, s_m: float) -> tuple[float, float]:
    """The escortee in the robot frame (x forward, y left)."""
    x, y, yaw = venue.route.point_at(s_m)
    e = world.escortee
    dx, dy = e.x_m - x, e.y_m - y
    return math.cos(yaw) * dx + math.sin(yaw) * dy, -math.sin(yaw) * dx + math.cos(yaw) * dy


@pytest.mark.parametrize(
    ("gap_m", "speed_mps", "expected"),
    [
        (1.4, 1.0, Action.FOLLOWING),
        (1.99, 0.5, Action.FOLLOWING),
        (2.01, 0.5, Action.LAGGING),
        (4.0, 1.2, Action.LAGGING),
        (4.0, 0.1, Action.STOPPING),  # standing still is stopping, however far
        (1.0, 0.0, Action.STOPPING),
    ],
)
def test_action_rule(gap_m: float, speed_mps: float, expected: Action) -> None:
    assert action_for(gap_m, speed_mps) == expected


def test_scripted_motions_get_the_papers_labels(mall: Venue) -> None:
    script = EscortScript(
        (Segment("follow", 4.0), Segment("lag", 5.0, speed_factor=0.4), Segment("stop", 3.0)),
        follow_gap_m=1.4,
    )
    world = World(mall, script=script, seed=1, escortee_identity=11, robot_start_s_m=10.0)
    renderer = Renderer(PinholeCamera().scaled(64, 36), mall, noise=False, blur=False)
    rng = np.random.default_rng(0)
    s = 10.0
    seen = []
    for seconds in (4.0, 5.0, 3.0):
        s = drive(world, mall, seconds, 1.0, s)
        _, labels = renderer.render(world, mall.route.point_at(s), 1.0, rng)
        seen.append((labels.action, labels.gap_m, world.escortee.speed_mps))
    (a_follow, g_follow, v_follow), (a_lag, g_lag, v_lag), (a_stop, g_stop, v_stop) = seen
    assert a_follow == Action.FOLLOWING and 1.1 < g_follow < 1.8 and v_follow > 0.8
    assert a_lag == Action.LAGGING and g_lag > 3.0 and 0.3 < v_lag < 0.7
    assert a_stop == Action.STOPPING and v_stop < 0.05 and g_stop > g_lag + 2.0


def test_escortee_keeps_following_after_the_script(mall: Venue) -> None:
    script = EscortScript((Segment("stop", 2.0),), follow_gap_m=1.5)
    world = World(mall, script=script, seed=2, escortee_identity=12, robot_start_s_m=10.0)
    s = drive(world, mall, 2.0, 1.0, 10.0)
    assert robot_frame(world, mall, s)[0] < -2.5  # left behind while stopped
    s = drive(world, mall, 8.0, 1.0, s)
    x, y = robot_frame(world, mall, s)
    assert -1.9 < x < -1.1 and abs(y) < 0.4
    assert world.escortee_segment == "follow"


def test_step_aside_leaves_the_view_and_rejoin_comes_back(mall: Venue) -> None:
    script = EscortScript(
        (Segment("follow", 2.0), Segment("step_aside", 3.5, side="left"), Segment("rejoin", 5.0))
    )
    world = World(mall, script=script, seed=3, escortee_identity=13, robot_start_s_m=10.0)
    s = drive(world, mall, 2.0, 0.3, 10.0)
    s = drive(world, mall, 3.5, 0.3, s)
    x, y = robot_frame(world, mall, s)
    cam = PinholeCamera()
    half_fov = math.radians(cam.hfov_deg) / 2
    # To the robot's left (+y) and outside the camera's horizontal field of view.
    assert y > 1.5
    assert math.atan2(y, -(x - cam.offset_x_m)) > half_fov
    s = drive(world, mall, 5.0, 0.3, s)
    x, y = robot_frame(world, mall, s)
    assert math.hypot(x, y) < 2.0 and abs(y) < 0.5


def test_gait_is_tied_to_walking_speed(mall: Venue) -> None:
    script = EscortScript((Segment("follow", 3.0), Segment("stop", 8.0)))
    world = World(mall, script=script, seed=4, escortee_identity=14, robot_start_s_m=10.0)
    s = drive(world, mall, 3.0, 1.2, 10.0)
    walking = []
    for _ in range(10):
        before = world.escortee.gait_phase_rad
        s = drive(world, mall, DT, 1.2, s)
        walking.append((world.escortee.gait_phase_rad - before) % (2 * math.pi))
    assert min(walking) > 0.1  # ~1 stride per second at 1.2 m/s
    s = drive(world, mall, 3.0, 1.2, s)  # stopped by now
    phase = world.escortee.gait_phase_rad
    s = drive(world, mall, 1.0, 1.2, s)
    assert world.escortee.speed_mps == 0.0
    assert world.escortee.gait_phase_rad == phase  # no gait when standing


def test_crowd_crosses_between_robot_and_escortee(mall: Venue) -> None:
    crowd = CrowdSpec(count=6, crossing_fraction=1.0, standing_fraction=0.0, lookalikes=0, seed=5)
    world = World(
        mall, script=EscortScript(), crowd=crowd, seed=5, escortee_identity=15, robot_start_s_m=10.0
    )
    s = 10.0
    crossings = 0
    for _ in range(round(20.0 / DT)):
        s = drive(world, mall, DT, 0.8, s)
        x, y, yaw = mall.route.point_at(s)
        for p in world.people[1:]:
            dx, dy = p.x_m - x, p.y_m - y
            px = math.cos(yaw) * dx + math.sin(yaw) * dy
            py = -math.sin(yaw) * dx + math.cos(yaw) * dy
            if -1.3 < px < -0.3 and abs(py) < 0.3:
                crossings += 1
    assert crossings > 10  # frames with someone right between the robot and the escortee


def test_lookalikes_walk_near_the_escortee(mall: Venue) -> None:
    crowd = CrowdSpec(count=0, lookalikes=2, seed=6)
    world = World(
        mall, script=EscortScript(), crowd=crowd, seed=6, escortee_identity=16, robot_start_s_m=10.0
    )
    drive(world, mall, 5.0, 1.0, 10.0)
    others = [p for p in world.people if not p.is_escortee]
    assert others, "look-alikes are present"
    e = world.escortee.appearance
    for p in others:
        assert p.appearance.top_bgr == e.top_bgr and p.appearance.bottom_bgr == e.bottom_bgr
        assert p.appearance != e


def test_world_is_deterministic_for_a_seed(mall: Venue) -> None:
    def run(seed: int) -> list[tuple[int, float, float]]:
        crowd = CrowdSpec(count=8, lookalikes=1, seed=1)
        world = World(mall, crowd=crowd, seed=seed, escortee_identity=17, robot_start_s_m=10.0)
        drive(world, mall, 4.0, 1.0, 10.0)
        return [(p.identity, p.x_m, p.y_m) for p in world.people]

    assert run(7) == run(7)
    assert run(7) != run(8)


def test_bad_segments_are_rejected() -> None:
    with pytest.raises(ValueError, match="unknown segment kind"):
        Segment("dance", 1.0)
    with pytest.raises(ValueError, match="duration_s"):
        Segment("stop", 0.0)
    with pytest.raises(ValueError, match="side"):
        Segment("step_aside", 1.0, side="up")
