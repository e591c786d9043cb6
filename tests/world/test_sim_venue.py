"""Venues: closed walls around walkable space, a route through it, lighting along it."""

from __future__ import annotations

import numpy as np
import pytest

from escort_robot.world.route import Route
from escort_robot.world.venue import VENUE_KINDS, Venue


@pytest.mark.parametrize("kind", VENUE_KINDS)
def test_route_runs_through_walkable_space(kind: str) -> None:
    venue = Venue.generate(5, kind)
    xy = venue.route.dense_xy
    assert venue.route.length_m > 60.0
    assert venue.is_walkable(xy[:, 0], xy[:, 1]).all()
    # Every boundary between free and blocked cells is covered by a wall segment.
    free = venue.free
    boundary = int((free[1:, :] != free[:-1, :]).sum() + (free[:, 1:] != free[:, :-1]).sum())
    walls = sum(round(w.length_m / venue.cell_m) for w in venue.walls)
    assert walls == boundary
    # Lighting changes along the route.
    light = venue.light_at(xy[::10, 0], xy[::10, 1]).mean(axis=1)
    assert light.max() - light.min() > 0.05


def test_generation_is_deterministic() -> None:
    a, b = Venue.generate(8, "mall"), Venue.generate(8, "mall")
    assert a.walls == b.walls and a.route.waypoints == b.route.waypoints
    assert Venue.generate(9, "mall").walls != a.walls
    with pytest.raises(ValueError, match="unknown venue kind"):
        Venue.generate(1, "casino")


def test_route_coordinates_round_trip() -> None:
    route = Route.from_points([(0, 0), (10, 0), (10, 10)], corner_radius_m=2.0)
    for s in (1.0, 9.0, 12.0, 17.0):
        x, y = route.offset_point(s, 0.5)
        s2, lateral = route.project(x, y, s_hint_m=s)
        assert s2 == pytest.approx(s, abs=0.06) and lateral == pytest.approx(0.5, abs=0.02)
    x, y, heading = route.point_at(-2.0)  # straight on before the start
    assert (x, y) == pytest.approx((-2.0, 0.0)) and heading == pytest.approx(0.0)
    with pytest.raises(ValueError):
        Route.from_points([(0, 0)])
    assert np.isfinite(route.length_m)
