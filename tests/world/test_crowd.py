"""The crowd's walkers behave like people near the robot: someone in their lane ahead
(the robot, the escortee) they pass, or, with no room to pass, they keep well back;
they never queue at arm's length behind a robot (fuzz_s1_0128)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from escort_robot.world.crowd import HOLD_BACK_M, Crowd, CrowdSpec
from escort_robot.world.people import PERSONAL_SPACE_M, Walker
from escort_robot.world.venue import Venue

DT_S = 0.05


def one_walker(venue: Venue, robot_s_m: float) -> tuple[Crowd, Walker]:
    spec = CrowdSpec(count=1, crossing_fraction=0.0, standing_fraction=0.0, lookalikes=0)
    crowd = Crowd(spec, venue, venue.route, np.random.default_rng(0), 910001, robot_s_m)
    (walker,) = crowd.people
    return crowd, walker


def put_on_line(walker: Walker, venue: Venue, s_m: float, lane_m: float, speed: float) -> None:
    """A walker going the robot's way at ``speed``, in the lane ``lane_m`` (0: the
    centreline, the robot's own path)."""
    x, y = venue.route.offset_point(s_m, lane_m)
    walker.place(x, y, venue.route.point_at(s_m)[2])
    walker.s_m, walker.lane_m = s_m, lane_m
    walker.params = {"dir": 1.0, "cruise": speed}


def walk_behind(
    venue: Venue,
    crowd: Crowd,
    walker: Walker,
    robot_s_m: float,
    seconds: float,
    robot_speed_mps: float,
    robot_lane_m: float = 0.0,
    escortee: tuple[float, float] | None = None,  # (metres behind the robot, lane)
) -> dict[str, float]:
    """Drive the robot (and an escortee at a fixed place behind it) along the route
    while the crowd walks; what the walker did."""
    identity = walker.identity
    glued_s = 0.0  # within 1 m behind the robot, in its path
    nearest_m = math.inf  # to the robot or the escortee
    passed = False
    for _ in range(round(seconds / DT_S)):
        robot_s_m += robot_speed_mps * DT_S
        robot = venue.route.offset_point(robot_s_m, robot_lane_m)
        points = [robot]
        if escortee is not None:
            points.append(venue.route.offset_point(robot_s_m - escortee[0], escortee[1]))
        crowd.step(DT_S, robot_s_m, robot_speed_mps, (points[-1], robot))
        if not walker.active or walker.identity != identity:
            break  # walked on out of the region
        behind_m = robot_s_m - walker.s_m
        _, lane = venue.route.project(walker.x, walker.y, s_hint_m=walker.s_m)
        if 0.0 < behind_m < 1.0 and abs(lane - robot_lane_m) < 0.6:
            glued_s += DT_S
        nearest_m = min(nearest_m, *(math.hypot(walker.x - x, walker.y - y) for x, y in points))
        passed = passed or walker.s_m > robot_s_m + 1.0
    return {"glued_s": glued_s, "nearest_m": nearest_m, "passed": float(passed)}


@pytest.fixture(scope="module")
def mall() -> Venue:
    """fuzz_s1_0128's mall: from s = 11 m a corridor 2.5 m to either side of the route."""
    return Venue.generate(6752, "mall")


@pytest.mark.parametrize(
    "escortee",
    [None, (1.2, 0.0)],
    ids=["robot alone", "escortee close behind it"],
)
def test_a_walker_in_the_robots_lane_passes_a_slow_robot(
    mall: Venue, escortee: tuple[float, float] | None
) -> None:
    """A walker at 1.1 m/s coming up behind a robot leading off at 0.35 m/s, on its very
    line (0128's passer-by), steps aside and passes it (and the escortee behind it)
    instead of standing 0.58 m behind the robot, hiding the escortee, for a minute."""
    robot_s = 14.0
    crowd, walker = one_walker(mall, robot_s)
    put_on_line(walker, mall, robot_s - 4.0, 0.0, 1.1)
    seen = walk_behind(mall, crowd, walker, robot_s, 30.0, 0.35, escortee=escortee)
    assert seen["passed"]
    assert seen["glued_s"] < 2.0
    assert seen["nearest_m"] > PERSONAL_SPACE_M - 0.05


def test_a_walker_in_the_robots_lane_passes_a_halted_robot(mall: Venue) -> None:
    robot_s = 14.0
    crowd, walker = one_walker(mall, robot_s)
    put_on_line(walker, mall, robot_s - 3.0, 0.05, 1.3)
    seen = walk_behind(mall, crowd, walker, robot_s, 20.0, 0.0, escortee=(1.0, 0.1))
    assert seen["passed"] and seen["glued_s"] < 2.0


def test_with_no_room_to_pass_a_walker_keeps_well_back() -> None:
    """A hospital corridor about 3 m wide (s = 28-49 m), the robot and the escortee
    side by side in it (0.8 m apart): no lane passes them, so the walker behind holds
    back about HOLD_BACK_M behind rather than at the keep-clear distance."""
    hospital = Venue.generate(0, "hospital")
    robot_s = 36.0
    crowd, walker = one_walker(hospital, robot_s)
    put_on_line(walker, hospital, robot_s - 5.0, 0.0, 1.2)
    seen = walk_behind(
        hospital, crowd, walker, robot_s, 20.0, 0.3, robot_lane_m=0.4, escortee=(0.0, -0.4)
    )
    assert not seen["passed"]
    assert seen["nearest_m"] > HOLD_BACK_M - 0.3


def test_a_walker_is_not_drawn_onto_the_centreline_beside_a_pillar(mall: Venue) -> None:
    """At s = -7 m the mall has a pillar 0.5 m to the left of the route: a walker drawn
    there on the left had no room and stood on the centreline, the robot's own path;
    it takes the other side now (lanes at least ~0.6 m off the centreline)."""
    crowd, _ = one_walker(mall, 0.0)
    assert crowd._clearance(-7.0, 1.0) < 0.6  # the pillar's side
    lanes = [crowd._lane(-7.0) for _ in range(40)]
    assert min(abs(lane) for lane in lanes) >= 0.6
