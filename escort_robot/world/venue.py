"""A 2-D venue: rooms (halls and corridors), the walls around them, pillars, storefronts,
lighting zones, and the route the robot drives.

World frame: x, y in metres on the floor, z up. ``Venue.generate(seed, kind)`` builds a
chain of halls joined by corridors, turning left or right at halls, with a dead-end
corridor behind the start and a few side stubs. Free space is the union of the room
rectangles, rasterised on a ``cell_m`` grid; walls are the boundary of that grid merged
into long segments, each with the unit normal that points into free space.

Lighting varies along the route: every room has its own gain and colour tint, blended
across doorways (``light_at``), so the camera sees bright halls, dimmer corridors,
warm and cool zones.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from escort_robot.world.route import Route
from escort_robot.world.venue_layout import (
    Pillar,
    Rect,
    Room,
    Storefront,
    Wall,
    extract_walls,
    layout,
    light_grid,
    make_room,
    place_pillars,
    place_storefronts,
    span,
)
from escort_robot.world.venue_styles import STYLES, VENUE_KINDS, VenueStyle

__all__ = [
    "VENUE_KINDS",
    "Pillar",
    "Rect",
    "Room",
    "Route",
    "Storefront",
    "Venue",
    "VenueStyle",
    "Wall",
]


@dataclass(frozen=True, eq=False)
class Venue:
    kind: str
    seed: int
    style: VenueStyle
    rooms: tuple[Room, ...]
    walls: tuple[Wall, ...]
    pillars: tuple[Pillar, ...]
    storefronts: tuple[Storefront, ...]
    route: Route
    origin_xy_m: tuple[float, float]  # world position of grid cell (0, 0)'s corner
    cell_m: float
    free: np.ndarray = field(repr=False)  # [ny, nx] bool: inside some room
    walkable: np.ndarray = field(repr=False)  # [ny, nx] bool: free and not a pillar
    light: np.ndarray = field(repr=False)  # [ny, nx, 3] float32 BGR light gain

    @property
    def ceiling_height_m(self) -> float:
        return self.style.ceiling_height_m

    @property
    def bounds_m(self) -> Rect:
        ny, nx = self.free.shape
        x0, y0 = self.origin_xy_m
        return Rect(x0, y0, x0 + nx * self.cell_m, y0 + ny * self.cell_m)

    def _cells(self, x_m: np.ndarray, y_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        i = np.floor((np.asarray(x_m) - self.origin_xy_m[0]) / self.cell_m).astype(np.int64)
        j = np.floor((np.asarray(y_m) - self.origin_xy_m[1]) / self.cell_m).astype(np.int64)
        ny, nx = self.free.shape
        inside = (i >= 0) & (i < nx) & (j >= 0) & (j < ny)
        return np.clip(i, 0, nx - 1), np.clip(j, 0, ny - 1), inside

    def is_walkable(self, x_m: np.ndarray | float, y_m: np.ndarray | float) -> np.ndarray:
        """True where a person can stand (inside a room, not in a pillar)."""
        i, j, inside = self._cells(np.asarray(x_m, float), np.asarray(y_m, float))
        return inside & self.walkable[j, i]

    def walkable_at(self, x_m: float, y_m: float) -> bool:
        """Scalar ``is_walkable`` without numpy overhead (called per person per step)."""
        i = math.floor((x_m - self.origin_xy_m[0]) / self.cell_m)
        j = math.floor((y_m - self.origin_xy_m[1]) / self.cell_m)
        ny, nx = self.walkable.shape
        return 0 <= i < nx and 0 <= j < ny and bool(self.walkable[j, i])

    def light_at(self, x_m: np.ndarray | float, y_m: np.ndarray | float) -> np.ndarray:
        """BGR light gain at world points: shape ``[..., 3]``."""
        i, j, _ = self._cells(np.asarray(x_m, float), np.asarray(y_m, float))
        return self.light[j, i]

    def clearance_m(
        self, x_m: float, y_m: float, dx: float, dy: float, max_m: float = 12.0
    ) -> float:
        """Free distance from a point along the unit direction (dx, dy) before a wall."""
        steps = np.arange(0.0, max_m, self.cell_m * 0.5)
        ok = self.is_walkable(x_m + dx * steps, y_m + dy * steps)
        blocked = np.flatnonzero(~ok)
        return float(steps[blocked[0]]) if len(blocked) else float(max_m)

    @classmethod
    def generate(cls, seed: int, kind: str = "mall") -> Venue:
        """A random venue of ``kind`` ("mall", "airport" or "hospital"), the same for a seed."""
        if kind not in STYLES:
            raise ValueError(f"unknown venue kind {kind!r}; choose one of {', '.join(VENUE_KINDS)}")
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), VENUE_KINDS.index(kind)]))
        style = STYLES[kind]
        rects, kinds, waypoints = layout(rng, style.layout)
        rooms = tuple(make_room(rng, style, r, k) for r, k in zip(rects, kinds, strict=True))
        cell = 0.25
        x0 = min(r.x0_m for r in rects) - 1.0
        y0 = min(r.y0_m for r in rects) - 1.0
        nx = math.ceil((max(r.x1_m for r in rects) + 1.0 - x0) / cell)
        ny = math.ceil((max(r.y1_m for r in rects) + 1.0 - y0) / cell)
        free = np.zeros((ny, nx), dtype=bool)
        for r in rects:
            free[span(r.y0_m, r.y1_m, y0, cell), span(r.x0_m, r.x1_m, x0, cell)] = True
        route = Route.from_points(waypoints, corner_radius_m=3.0)
        walls = extract_walls(free, (x0, y0), cell, rects)
        pillars = place_pillars(rng, style, rooms, route, free, (x0, y0), cell)
        walkable = free.copy()
        for p in pillars:
            walkable[
                span(p.y_m - p.half_size_m - 0.2, p.y_m + p.half_size_m + 0.2, y0, cell),
                span(p.x_m - p.half_size_m - 0.2, p.x_m + p.half_size_m + 0.2, x0, cell),
            ] = False
        storefronts = place_storefronts(rng, style, walls)
        light = light_grid(rooms, free.shape, (x0, y0), cell)
        return cls(
            kind=kind,
            seed=int(seed),
            style=style,
            rooms=rooms,
            walls=walls,
            pillars=pillars,
            storefronts=storefronts,
            route=route,
            origin_xy_m=(x0, y0),
            cell_m=cell,
            free=free,
            walkable=walkable,
            light=light,
        )
