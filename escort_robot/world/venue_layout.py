"""Venue geometry records and the procedural layout behind Venue.generate.

A chain of halls joined by corridors, grown from the start hall and turning left or
right at halls without overlapping itself; a dead-end corridor behind the start; side
stubs off the halls. Rectangles are snapped to 0.5 m. Walls are extracted from the
rasterised union of the rooms and merged into long segments.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from escort_robot.world.route import Route
from escort_robot.world.venue_styles import LayoutParams, VenueStyle

_DIRS = ((1, 0), (0, 1), (-1, 0), (0, -1))  # east, north, west, south


@dataclass(frozen=True, slots=True)
class Rect:
    x0_m: float
    y0_m: float
    x1_m: float
    y1_m: float

    def intersects(self, other: Rect, margin_m: float = 0.0) -> bool:
        return (
            self.x0_m < other.x1_m + margin_m
            and other.x0_m < self.x1_m + margin_m
            and self.y0_m < other.y1_m + margin_m
            and other.y0_m < self.y1_m + margin_m
        )

    def contains(self, x_m: float, y_m: float) -> bool:
        return self.x0_m <= x_m <= self.x1_m and self.y0_m <= y_m <= self.y1_m


@dataclass(frozen=True, slots=True)
class Room:
    rect: Rect
    kind: str  # "hall", "corridor" or "stub"
    light_gain: float  # brightness multiplier of this zone (1.0 nominal)
    light_tint_bgr: tuple[float, float, float]  # colour temperature as B, G, R gains
    floor_tint_bgr: tuple[float, float, float]  # this room's floor colour variation
    wall_bgr: tuple[int, int, int]


@dataclass(frozen=True, slots=True)
class Wall:
    """A wall segment; ``normal`` is the unit vector pointing into free space."""

    x1_m: float
    y1_m: float
    x2_m: float
    y2_m: float
    normal_x: float
    normal_y: float
    room_index: int  # the room on the free side

    @property
    def length_m(self) -> float:
        return math.hypot(self.x2_m - self.x1_m, self.y2_m - self.y1_m)


@dataclass(frozen=True, slots=True)
class Pillar:
    x_m: float
    y_m: float
    half_size_m: float
    round: bool
    bgr: tuple[int, int, int]


@dataclass(frozen=True, slots=True)
class Storefront:
    """A shop front, door, window or gate on a wall, from ``s0_m`` to ``s1_m`` along it."""

    wall_index: int
    s0_m: float
    s1_m: float
    kind: str  # "shop", "door", "window" or "gate"
    frame_bgr: tuple[int, int, int]
    sign_bgr: tuple[int, int, int]
    interior_bgr: tuple[int, int, int]


def snap(v: float) -> float:
    return round(v * 2.0) / 2.0


def span(a_m: float, b_m: float, origin_m: float, cell_m: float) -> slice:
    return slice(round((a_m - origin_m) / cell_m), round((b_m - origin_m) / cell_m))


def rect_around(cx: float, cy: float, hx: float, hy: float) -> Rect:
    return Rect(snap(cx - hx), snap(cy - hy), snap(cx + hx), snap(cy + hy))


def corridor_rect(
    cx: float, cy: float, d: tuple[int, int], start: float, length: float, w: float
) -> Rect:
    """A corridor of width w leaving (cx, cy) along d, from ``start`` to ``start + length``."""
    a, b = start, start + length
    if d[0] != 0:
        xs = sorted((cx + d[0] * a, cx + d[0] * b))
        return Rect(snap(xs[0]), snap(cy - w / 2), snap(xs[1]), snap(cy + w / 2))
    ys = sorted((cy + d[1] * a, cy + d[1] * b))
    return Rect(snap(cx - w / 2), snap(ys[0]), snap(cx + w / 2), snap(ys[1]))


def layout(
    rng: np.random.Generator, p: LayoutParams
) -> tuple[list[Rect], list[str], list[tuple[float, float]]]:
    def hall_half() -> tuple[float, float]:
        return rng.uniform(*p.hall_size_m) / 2, rng.uniform(*p.hall_size_m) / 2

    d = int(rng.integers(4))
    hx, hy = hall_half()
    cx, cy = 0.0, 0.0
    rects = [rect_around(cx, cy, hx, hy)]
    kinds = ["hall"]
    waypoints = [(cx, cy)]
    used_dirs: list[set[int]] = [{d, (d + 2) % 4}]
    # A dead-end corridor behind the start: the camera looks back into it.
    back = (d + 2) % 4
    half_along = hx if _DIRS[back][0] != 0 else hy
    width = rng.uniform(*p.corridor_width_m)
    rects.append(corridor_rect(cx, cy, _DIRS[back], half_along - 0.5, rng.uniform(10, 16), width))
    kinds.append("corridor")
    hall_indices = [0]
    for _ in range(int(rng.integers(p.links[0], p.links[1] + 1))):
        options = [d, (d + 1) % 4, (d + 3) % 4]
        order = [options[0]] if rng.random() < 0.4 else []
        order += [o for o in rng.permutation(options).tolist() if o not in order]
        placed = False
        for nd in order:
            dx, dy = _DIRS[nd]
            cur_half = hx if dx != 0 else hy
            length = rng.uniform(*p.corridor_length_m)
            width = rng.uniform(*p.corridor_width_m)
            nhx, nhy = hall_half()
            next_half = nhx if dx != 0 else nhy
            corridor = corridor_rect(cx, cy, (dx, dy), cur_half - 0.5, length + 1.0, width)
            ncx = cx + dx * (cur_half + length + next_half)
            ncy = cy + dy * (cur_half + length + next_half)
            hall = rect_around(ncx, ncy, nhx, nhy)
            current = rects[hall_indices[-1]]
            if any(corridor.intersects(r, 1.0) for r in rects if r is not current):
                continue
            if any(hall.intersects(r, 1.5) for r in rects):
                continue
            used_dirs[-1].add(nd)
            rects += [corridor, hall]
            kinds += ["corridor", "hall"]
            hall_indices.append(len(rects) - 1)
            used_dirs.append({(nd + 2) % 4, nd})
            cx, cy, hx, hy, d = ncx, ncy, nhx, nhy, nd
            waypoints.append((cx, cy))
            placed = True
            break
        if not placed:
            break
    # Finish the route inside the last hall, a few metres past its centre.
    dx, dy = _DIRS[d]
    waypoints.append((cx + dx * (hx - 1.5) * (dx != 0), cy + dy * (hy - 1.5) * (dy != 0)))
    # Side stubs for variety: openings in hall walls that lead nowhere.
    for hi, used in zip(hall_indices, used_dirs, strict=True):
        h = rects[hi]
        hcx, hcy = (h.x0_m + h.x1_m) / 2, (h.y0_m + h.y1_m) / 2
        for nd in range(4):
            if nd in used or rng.random() > 0.45:
                continue
            half = (h.x1_m - h.x0_m) / 2 if _DIRS[nd][0] != 0 else (h.y1_m - h.y0_m) / 2
            stub = corridor_rect(
                hcx, hcy, _DIRS[nd], half - 0.5, rng.uniform(5, 9), rng.uniform(*p.corridor_width_m)
            )
            if not any(stub.intersects(r, 1.0) for i, r in enumerate(rects) if i != hi):
                rects.append(stub)
                kinds.append("stub")
    return rects, kinds, waypoints


def make_room(rng: np.random.Generator, style: VenueStyle, rect: Rect, kind: str) -> Room:
    lo, hi = style.light_gain_range
    gain = float(rng.uniform(lo, hi))
    if kind != "hall" and rng.random() < 0.35:
        gain *= 0.8  # corridors are often dimmer
    b, g, r = style.tints[int(rng.integers(len(style.tints)))]
    j = rng.uniform(0.98, 1.02, size=3)
    tint = (float(b * j[0]), float(g * j[1]), float(r * j[2]))
    common = float(rng.uniform(0.9, 1.08))
    f = common * rng.uniform(0.97, 1.03, size=3)
    floor_tint = (float(f[0]), float(f[1]), float(f[2]))
    wb, wg, wr = style.wall_bgrs[int(rng.integers(len(style.wall_bgrs)))]
    k = rng.uniform(0.94, 1.06, size=3)
    wall = (min(255, int(wb * k[0])), min(255, int(wg * k[1])), min(255, int(wr * k[2])))
    return Room(rect, kind, gain, tint, floor_tint, wall)


def extract_walls(
    free: np.ndarray, origin: tuple[float, float], cell: float, rects: list[Rect]
) -> tuple[Wall, ...]:
    x0, y0 = origin
    padded = np.pad(free, 1)
    walls: list[Wall] = []

    def room_at(x: float, y: float) -> int:
        hits = [i for i, r in enumerate(rects) if r.contains(x, y)]
        return hits[0] if hits else 0

    def runs(mask: np.ndarray) -> list[tuple[int, int]]:
        m = np.concatenate([[False], mask, [False]])
        edges = np.flatnonzero(m[1:] != m[:-1])
        return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))

    # Horizontal walls: between cell rows j-1 and j, at y = y0 + j * cell.
    above = padded[1:, 1:-1]  # cell row j
    below = padded[:-1, 1:-1]  # cell row j - 1
    for j in range(above.shape[0]):
        for sign, mask in ((1.0, above[j] & ~below[j]), (-1.0, below[j] & ~above[j])):
            for a, b in runs(mask):
                y = y0 + j * cell
                xa, xb = x0 + a * cell, x0 + b * cell
                room = room_at((xa + xb) / 2, y + sign * cell / 2)
                walls.append(Wall(xa, y, xb, y, 0.0, sign, room))
    right = padded[1:-1, 1:]  # cell column i
    left = padded[1:-1, :-1]  # cell column i - 1
    for i in range(right.shape[1]):
        for sign, mask in ((1.0, right[:, i] & ~left[:, i]), (-1.0, left[:, i] & ~right[:, i])):
            for a, b in runs(mask):
                x = x0 + i * cell
                ya, yb = y0 + a * cell, y0 + b * cell
                room = room_at(x + sign * cell / 2, (ya + yb) / 2)
                walls.append(Wall(x, ya, x, yb, sign, 0.0, room))
    return tuple(walls)


def place_pillars(
    rng: np.random.Generator,
    style: VenueStyle,
    rooms: tuple[Room, ...],
    route: Route,
    free: np.ndarray,
    origin: tuple[float, float],
    cell: float,
) -> tuple[Pillar, ...]:
    if style.pillar_spacing_m <= 0:
        return ()
    pillars: list[Pillar] = []
    round_pillars = bool(rng.random() < 0.5)
    half = float(rng.uniform(*style.pillar_half_size_m))
    dense = route.dense_xy
    for room in rooms:
        if room.kind != "hall":
            continue
        r = room.rect
        sp = style.pillar_spacing_m
        for px in np.arange(r.x0_m + sp / 2, r.x1_m - sp / 4, sp):
            for py in np.arange(r.y0_m + sp / 2, r.y1_m - sp / 4, sp):
                if float(np.min(np.hypot(dense[:, 0] - px, dense[:, 1] - py))) < 3.0:
                    continue
                sl_y = span(py - half - 1.2, py + half + 1.2, origin[1], cell)
                sl_x = span(px - half - 1.2, px + half + 1.2, origin[0], cell)
                if sl_y.start < 0 or sl_x.start < 0 or not free[sl_y, sl_x].all():
                    continue
                pillars.append(Pillar(float(px), float(py), half, round_pillars, style.pillar_bgr))
    return tuple(pillars)


def place_storefronts(
    rng: np.random.Generator, style: VenueStyle, walls: tuple[Wall, ...]
) -> tuple[Storefront, ...]:
    fronts: list[Storefront] = []
    kinds, weights = zip(*style.storefront_kinds, strict=True)
    p = np.asarray(weights, float) / sum(weights)
    for wi, w in enumerate(walls):
        length = w.length_m
        s = float(rng.uniform(0.4, 1.5))
        while True:
            kind = kinds[int(rng.choice(len(kinds), p=p))]
            width = float(rng.uniform(*style.storefront_width_m[kind]))
            if s + width > length - 0.4:
                break
            if rng.random() < style.storefront_fill:
                sign = brand_colour(rng)
                interior = tuple(int(c) for c in rng.integers(70, 200, size=3))
                frame = style.frame_bgrs[int(rng.integers(len(style.frame_bgrs)))]
                fronts.append(Storefront(wi, s, s + width, kind, frame, sign, interior))  # type: ignore[arg-type]
            s += width + float(rng.uniform(*style.storefront_gap_m))
    return tuple(fronts)


def brand_colour(rng: np.random.Generator) -> tuple[int, int, int]:
    hue = int(rng.integers(0, 180))
    hsv = np.array([[[hue, int(rng.integers(150, 255)), int(rng.integers(120, 240))]]], np.uint8)
    b, g, r = cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[0, 0]
    return int(b), int(g), int(r)


def light_grid(
    rooms: tuple[Room, ...], shape: tuple[int, int], origin: tuple[float, float], cell: float
) -> np.ndarray:
    light = np.zeros((*shape, 3), np.float32)
    # Corridors first, halls last: a hall's light spills into the corridor mouth.
    for room in sorted(rooms, key=lambda r: r.kind == "hall"):
        r = room.rect
        gain = np.asarray(room.light_tint_bgr, np.float32) * room.light_gain
        light[span(r.y0_m, r.y1_m, origin[1], cell), span(r.x0_m, r.x1_m, origin[0], cell)] = gain
    light[light.sum(axis=2) == 0] = 0.8
    # Blend zones over ~2 m so lighting changes gradually along the route.
    return cv2.GaussianBlur(light, (0, 0), sigmaX=2.0 / cell)
