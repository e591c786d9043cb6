"""The one angle-wrapping rule (escort_robot.angles) that odometry, route following
and the simulator share."""

from __future__ import annotations

import math

import pytest

from escort_robot.angles import wrap_angle_rad


@pytest.mark.parametrize(
    ("angle_rad", "wrapped_rad"),
    [
        (0.0, 0.0),
        (0.5, 0.5),
        (-0.5, -0.5),
        (math.pi / 2 + 2 * math.pi, math.pi / 2),  # a whole turn too many
        (-3 * math.pi / 2, math.pi / 2),  # the short way round
        (3 * math.pi / 2, -math.pi / 2),
        (7.0, 7.0 - 2 * math.pi),
        (-100.0, -100.0 + 32 * math.pi),
    ],
)
def test_wraps_into_one_turn_keeping_the_direction(angle_rad: float, wrapped_rad: float) -> None:
    got = wrap_angle_rad(angle_rad)
    assert got == pytest.approx(wrapped_rad, abs=1e-12)
    assert -math.pi <= got < math.pi
    assert math.cos(got) == pytest.approx(math.cos(angle_rad), abs=1e-12)
    assert math.sin(got) == pytest.approx(math.sin(angle_rad), abs=1e-12)


def test_half_turn_is_minus_pi() -> None:
    # The interval is half-open: +pi and -pi are the same direction, reported once.
    assert wrap_angle_rad(math.pi) == -math.pi
    assert wrap_angle_rad(-math.pi) == -math.pi


def test_a_heading_error_turns_the_short_way() -> None:
    # Heading 170 deg, target -170 deg: turn +20 deg (left), not -340 deg.
    err = wrap_angle_rad(math.radians(-170) - math.radians(170))
    assert math.degrees(err) == pytest.approx(20.0)
