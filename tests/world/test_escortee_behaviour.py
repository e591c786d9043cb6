"""The reacting escortee: waits with the robot, follows a creep, answers prompts late."""

from __future__ import annotations

import math
from collections.abc import Callable

import pytest

from escort_robot.world.escortee_behaviour import BehaviourParams, Episode
from escort_robot.world.venue import Venue
from escort_robot.world.world import World

DT_S = 1.0 / 30.0


@pytest.fixture(scope="module")
def venue() -> Venue:
    return Venue.generate(seed=1, kind="mall")


class Drive:
    """A robot driven along the route at a speed given per time; the world stepped."""

    def __init__(self, venue: Venue, params: BehaviourParams) -> None:
        self.world = World(venue, behaviour=params, seed=3)
        self.s_m = 0.0
        self.t_s = 0.0
        self.trace: list[tuple[float, float, float, bool]] = []  # t, gap, speed, willing

    def run(self, until_s: float, speed_mps: Callable[[float], float]) -> None:
        while self.t_s < until_s - 1e-9:
            v = speed_mps(self.t_s)
            self.s_m += v * DT_S
            pose = self.world.route.point_at(self.s_m)
            self.world.step(DT_S, pose, v)
            self.t_s += DT_S
            e = self.world.escortee
            gap = math.hypot(e.x_m - pose[0], e.y_m - pose[1])
            self.trace.append((self.t_s, gap, e.speed_mps, self.world.escortee_willing))

    def at(self, t_s: float) -> tuple[float, float, float, bool]:
        return min(self.trace, key=lambda r: abs(r[0] - t_s))


def braking(t_s: float, at_s: float, from_mps: float = 1.0) -> float:
    """A robot that cruises at ``from_mps`` and brakes at 0.5 m/s^2 from ``at_s``."""
    return max(0.0, from_mps - 0.5 * max(0.0, t_s - at_s))


def test_waits_when_the_robot_waits(venue: Venue) -> None:
    d = Drive(venue, BehaviourParams(preferred_gap_m=1.5, reaction_time_s=0.8))
    d.run(25.0, lambda t: braking(t, 10.0))
    _, gap_walking, speed_walking, _ = d.at(9.5)
    assert speed_walking > 0.8  # keeping up with the robot
    assert abs(gap_walking - 1.5) < 0.4
    # Slowing a moment after the robot does...
    assert d.at(10.7)[2] > braking(10.7, 10.0) + 0.05
    # ... then standing behind it, at about the preferred gap, for good.
    for t in (16.0, 20.0, 25.0):
        _, gap, speed, willing = d.at(t)
        assert speed < 0.05 and willing
        assert 1.1 < gap < 1.9


def test_follows_when_the_robot_creeps_off(venue: Venue) -> None:
    reaction = 1.2
    d = Drive(venue, BehaviourParams(preferred_gap_m=1.2, reaction_time_s=reaction))
    d.run(30.0, lambda t: 0.0 if t < 8.0 else 0.25)
    assert d.at(7.9)[2] < 0.05  # both waiting
    assert d.at(8.0 + reaction - 0.2)[2] < 0.05  # has not seen it move yet
    _, gap, speed, _ = d.at(20.0)
    assert speed > 0.15  # walking with the creeping robot
    assert gap < 1.2 + 0.8  # not left behind: 0.25 m/s for 22 s is 5.5 m
    assert d.at(30.0)[1] < 2.0


def test_answers_a_prompt_after_its_reaction_time(venue: Venue) -> None:
    reaction = 1.0
    params = BehaviourParams(
        preferred_gap_m=1.4,
        reaction_time_s=reaction,
        episodes=(Episode("stop", start_s=4.0, duration_s=120.0),),
    )
    d = Drive(venue, params)
    d.run(12.0, lambda t: braking(t, 5.0))  # the robot halts, behind it they stand
    assert d.at(11.9)[2] < 0.05 and not d.at(11.9)[3]
    d.world.hear_prompt(12.0)
    d.run(30.0, lambda t: 0.0)
    assert d.at(12.0 + reaction - 0.1)[2] < 0.05  # not yet
    assert not d.at(12.0 + reaction - 0.1)[3]
    assert d.at(12.0 + reaction + 0.1)[3]  # willing from the reaction time on
    assert max(r[2] for r in d.trace if 13.0 < r[0] < 16.0) > 0.3  # walking up to the robot
    assert abs(d.at(30.0)[1] - 1.4) < 0.4  # and waiting at their gap


def test_never_resumes_whatever_the_prompts(venue: Venue) -> None:
    params = BehaviourParams(episodes=(Episode("never_resume", start_s=5.0),))
    d = Drive(venue, params)
    d.run(8.0, lambda t: braking(t, 6.0))
    for t in (8.0, 14.0, 20.0):
        d.world.hear_prompt(t)
        d.run(t + 6.0, lambda t: 0.0)
    assert all(r[2] < 0.05 and not r[3] for r in d.trace if r[0] > 6.0)


def test_steps_out_and_comes_back(venue: Venue) -> None:
    params = BehaviourParams(
        preferred_gap_m=1.4, episodes=(Episode("step_out", start_s=5.0, duration_s=5.0),)
    )
    d = Drive(venue, params)
    d.run(25.0, lambda t: 0.0)
    lateral = []
    for t in (4.0, 9.0, 24.0):
        d2 = d.at(t)
        lateral.append(d2[1])
    assert lateral[1] > lateral[0] + 0.5  # off to the side: farther from the robot
    assert abs(lateral[2] - lateral[0]) < 0.4  # back behind it
    assert all(r[3] for r in d.trace)  # willing throughout


def test_a_script_is_still_a_script(venue: Venue) -> None:
    """Without a behaviour the world keeps its script (the shipped scenarios)."""
    world = World(venue, seed=3)
    world.hear_prompt(1.0)  # a scripted escortee does not hear
    assert world.escortee_segment == "follow" and world.escortee_willing


@pytest.mark.parametrize(
    ("field", "value"),
    [("preferred_gap_m", 0.5), ("preferred_gap_m", 2.6), ("preferred_speed_mps", 2.0)],
)
def test_parameters_out_of_range_are_refused(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=field):
        BehaviourParams(**{field: value})


def test_unknown_episode_kind_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown episode kind 'dance'"):
        Episode("dance", start_s=1.0)


def test_too_close_to_be_seen_steps_back_when_told(venue: Venue) -> None:
    """Walking closer than the camera sees, then the robot halts and says "I can't see
    you": after their reaction time they step back to be seen (and wait there)."""
    reaction = 0.7
    params = BehaviourParams(
        preferred_gap_m=1.0,
        reaction_time_s=reaction,
        episodes=(Episode("close", start_s=2.0, duration_s=60.0, gap_m=0.55),),
    )
    d = Drive(venue, params)
    d.run(14.0, lambda t: braking(t, 8.0, from_mps=0.6))
    close = d.at(14.0)[1]
    assert close < 0.8  # standing right behind the halted robot
    d.world.hear_prompt(14.0, lost=True)
    d.run(24.0, lambda t: 0.0)
    assert abs(d.at(14.0 + reaction - 0.1)[1] - close) < 0.05  # not yet
    assert d.at(24.0)[1] > 1.0 and d.at(24.0)[2] < 0.05  # stepped back, waiting
