"""The dataset's stand-in robot must not announce a stop before anyone could see it."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from escort_robot.world.route import Route
from escort_robot.world.sequences import StandInRobot

DT = 1.0 / 30.0


def _reaction_to_a_stop(seed: int) -> float:
    """Seconds from the escortee standing still to the robot braking below its slow-down
    speed (half the cruise speed, which a growing gap alone asks for): the halt."""
    route = Route.from_points([(0.0, 0.0), (200.0, 0.0)])
    robot = StandInRobot(route, 10.0, 1.0, speed_mps=1.0, seed=seed)
    escortee = SimpleNamespace(x_m=8.5, y_m=0.0, speed_mps=1.0)
    world = SimpleNamespace(escortee=escortee)
    t = 0.0
    for _ in range(round(3.0 / DT)):  # walking 1.5 m behind at the robot's speed
        robot.step(DT, world)  # type: ignore[arg-type]
        escortee.x_m += 1.0 * DT
    escortee.speed_mps = 0.0  # stands from here
    while t < 10.0:
        robot.step(DT, world)  # type: ignore[arg-type]
        t += DT
        if robot.speed_mps < 0.45:
            return t
    raise AssertionError("the stand-in never halted for a standing escortee")


def test_the_stand_in_reacts_to_stops_after_varied_delays() -> None:
    reactions = np.array([_reaction_to_a_stop(seed) for seed in range(40)])
    # Not a fixed 0.4 s: the real controller brakes only once perception has called the
    # stop, so the data must show standing escortees behind a robot still moving.
    # Braking from 1 m/s to 0.45 takes 0.6 s; a reaction of 0.4-3 s adds to it.
    assert reactions.min() >= 0.9
    assert reactions.max() <= 3.2
    assert reactions.max() - reactions.min() > 1.5
    assert (reactions > 2.0).mean() > 0.25


def test_the_same_seed_gives_the_same_robot() -> None:
    assert _reaction_to_a_stop(3) == _reaction_to_a_stop(3)
