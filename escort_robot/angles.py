"""Angles: the one wrapping rule every package uses (odometry, route following, the
simulated people and robot)."""

from __future__ import annotations

import math


def wrap_angle_rad(angle_rad: float) -> float:
    """``angle_rad`` wrapped into [-pi, pi): the same direction, the smallest magnitude.

    The modulo form, not ``atan2(sin, cos)``: one operation, and the result for a
    heading difference is exactly ``a - b`` shifted by whole turns.
    """
    return (angle_rad + math.pi) % math.tau - math.pi
