"""Floor and ceiling textures, and the floor's light map.

The floor and ceiling are planes, so each is one perspective warp (cv2.warpPerspective)
of a texture per frame. The tile pattern is periodic: one texture of FLOOR_TEX_PX
square, whose origin is snapped to the pattern period near the robot, covers all the
floor the camera can see. A mip pyramid of it is warped row band by row band (far
rows from coarser levels) so distant tiles do not alias into moire.

Lighting that is not periodic (zone gains and tints, pools of light under the ceiling
lamps, darker floor along walls) is a separate low-resolution light map of the whole
venue, warped the same way and multiplied in (uint8, 128 = gain 1).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from escort_robot.world.venue import Venue, VenueStyle

FLOOR_TEX_PX = 2048
CEILING_RES_M = 0.05
CEILING_TEX_PX = 1280
LIGHTMAP_RES_M = 0.2
LIGHT_UNIT = 128.0  # uint8 light map value meaning gain 1.0


@dataclass(frozen=True, eq=False)
class PeriodicTexture:
    levels: tuple[np.ndarray, ...]  # level k is [N / 2^k, N / 2^k, 3] uint8
    res_m: float  # metres per texel at level 0
    period_m: float  # the pattern repeats every period_m in x and y

    def origin_near(self, x_m: float, y_m: float) -> tuple[float, float]:
        """World position of texel (0, 0) so that (x_m, y_m) lies near the middle."""
        half = 0.5 * self.levels[0].shape[1] * self.res_m
        return (
            math.floor((x_m - half) / self.period_m) * self.period_m,
            math.floor((y_m - half) / self.period_m) * self.period_m,
        )


def _pyramid(tex: np.ndarray, n_levels: int) -> tuple[np.ndarray, ...]:
    levels = [tex]
    for _ in range(n_levels - 1):
        h, w = levels[-1].shape[:2]
        levels.append(cv2.resize(levels[-1], (w // 2, h // 2), interpolation=cv2.INTER_AREA))
    return tuple(levels)


def _mottle(
    rng: np.random.Generator, shape: tuple[int, int], sigma_px: float, amp: float
) -> np.ndarray:
    """Smooth noise in [-amp, amp]-ish, wrapping at the block edge so tiles join seamlessly."""
    raw = rng.normal(0.0, 1.0, size=shape).astype(np.float32)
    h, w = shape
    smooth = cv2.GaussianBlur(np.tile(raw, (3, 3)), (0, 0), sigma_px)[h : 2 * h, w : 2 * w]
    return np.asarray(smooth / max(float(smooth.std()), 1e-6) * amp, np.float32)


# Textures depend only on the style; keyed by id with the style kept alive beside it.
_CACHE: dict[tuple[str, int], tuple[VenueStyle, PeriodicTexture]] = {}


def _cached(
    name: str, style: VenueStyle, build: Callable[[VenueStyle], PeriodicTexture]
) -> PeriodicTexture:
    key = (name, id(style))
    hit = _CACHE.get(key)
    if hit is None or hit[0] is not style:
        hit = (style, build(style))
        _CACHE[key] = hit
    return hit[1]


def floor_texture(style: VenueStyle) -> PeriodicTexture:
    """The venue kind's tiled floor (deterministic: seeded by the style's kind)."""
    return _cached("floor", style, _build_floor)


def ceiling_texture(style: VenueStyle) -> PeriodicTexture:
    """Ceiling panels with a lamp in the middle of every light_spacing_m square."""
    return _cached("ceiling", style, _build_ceiling)


def _build_floor(style: VenueStyle) -> PeriodicTexture:
    rng = np.random.default_rng(
        np.random.SeedSequence([0xF1008, len(style.kind), ord(style.kind[0])])
    )
    tile_px = {"checker": 20, "terrazzo": 32, "lino": 10}[style.floor_pattern]
    tiles = {"checker": 4, "terrazzo": 3, "lino": 8}[style.floor_pattern]
    res = style.tile_m / tile_px
    n = tile_px * tiles
    a = np.asarray(style.tile_bgr_a, np.float32)
    b = np.asarray(style.tile_bgr_b, np.float32)
    ti, tj = np.meshgrid(np.arange(n) // tile_px, np.arange(n) // tile_px)
    if style.floor_pattern == "checker":
        base = np.where(((ti + tj) % 2 == 0)[..., None], a, b)
        jitter = rng.uniform(0.96, 1.04, size=(tiles, tiles)).astype(np.float32)
        base = base * jitter[tj, ti][..., None]
        base += _mottle(rng, (n, n), 2.0, 3.0)[..., None]
    elif style.floor_pattern == "terrazzo":
        jitter = rng.uniform(0.97, 1.03, size=(tiles, tiles)).astype(np.float32)
        base = np.broadcast_to(a, (n, n, 3)) * jitter[tj, ti][..., None]
        speckle = rng.normal(0.0, 9.0, size=(n, n)).astype(np.float32)
        base = base + speckle[..., None] + _mottle(rng, (n, n), 4.0, 4.0)[..., None]
    else:  # lino: nearly uniform sheet, faint seams every other tile
        base = np.broadcast_to(a, (n, n, 3)) + _mottle(rng, (n, n), 3.0, 3.0)[..., None]
        seam = ((ti % 2 == 0) & (np.arange(n)[None, :] % tile_px == 0)) | (
            (tj % 2 == 0) & (np.arange(n)[:, None] % tile_px == 0)
        )
        base = np.where(seam[..., None], 0.5 * base + 0.5 * b, base)
    if style.floor_pattern != "lino":
        grout = (np.arange(n) % tile_px == 0)[None, :] | (np.arange(n) % tile_px == 0)[:, None]
        g = np.asarray(style.grout_bgr, np.float32)
        base = np.where(grout[..., None], 0.45 * base + 0.55 * g, base)
    block = np.clip(base, 0, 255).astype(np.uint8)
    reps = math.ceil(FLOOR_TEX_PX / n)
    tex = np.ascontiguousarray(np.tile(block, (reps, reps, 1))[:FLOOR_TEX_PX, :FLOOR_TEX_PX])
    return PeriodicTexture(_pyramid(tex, 5), res, n * res)


def _build_ceiling(style: VenueStyle) -> PeriodicTexture:
    res = CEILING_RES_M
    n = round(style.light_spacing_m / res)
    panel = max(1, round(style.ceiling_panel_m / res))
    block = np.empty((n, n, 3), np.float32)
    block[:] = np.asarray(style.ceiling_bgr, np.float32)
    idx = np.arange(n)
    grid = ((idx % panel) == 0)[None, :] | ((idx % panel) == 0)[:, None]
    block[grid] *= 0.82
    # The lamp: a bright panel with a darker rim, centred in the block.
    lw, lh = max(2, round(0.6 / res)), max(2, round(1.2 / res))
    y0, x0 = n // 2 - lh // 2, n // 2 - lw // 2
    block[y0 - 1 : y0 + lh + 1, x0 - 1 : x0 + lw + 1] = 0.6 * np.asarray(style.ceiling_bgr)
    block[y0 : y0 + lh, x0 : x0 + lw] = (252, 252, 248)
    reps = math.ceil(CEILING_TEX_PX / n)
    tex = np.clip(np.tile(block, (reps, reps, 1))[:CEILING_TEX_PX, :CEILING_TEX_PX], 0, 255)
    return PeriodicTexture(_pyramid(np.ascontiguousarray(tex.astype(np.uint8)), 4), res, n * res)


def floor_lightmap(venue: Venue) -> np.ndarray:
    """[ny, nx, 3] uint8 light map of the venue floor at LIGHTMAP_RES_M (LIGHT_UNIT = 1).

    Zone gain x room floor tint x pools of light under the lamps x darkening near walls.
    Texel (0, 0) is at the venue's grid origin.
    """
    scale = venue.cell_m / LIGHTMAP_RES_M
    ny, nx = venue.free.shape
    size = (round(nx * scale), round(ny * scale))
    light = cv2.resize(venue.light, size, interpolation=cv2.INTER_LINEAR)
    room_tint = np.ones((ny, nx, 3), np.float32)
    x0, y0 = venue.origin_xy_m
    for room in sorted(venue.rooms, key=lambda r: r.kind == "hall"):
        r = room.rect
        j0, j1 = round((r.y0_m - y0) / venue.cell_m), round((r.y1_m - y0) / venue.cell_m)
        i0, i1 = round((r.x0_m - x0) / venue.cell_m), round((r.x1_m - x0) / venue.cell_m)
        room_tint[j0:j1, i0:i1] = room.floor_tint_bgr
    tint = cv2.resize(
        cv2.GaussianBlur(room_tint, (0, 0), 1.0), size, interpolation=cv2.INTER_LINEAR
    )
    # Pools under the lamps, which sit at the centres of a light_spacing_m grid.
    spacing = venue.style.light_spacing_m
    xs = x0 + (np.arange(size[0]) + 0.5) * LIGHTMAP_RES_M
    ys = y0 + (np.arange(size[1]) + 0.5) * LIGHTMAP_RES_M
    dx = np.mod(xs, spacing) - spacing / 2
    dy = np.mod(ys, spacing) - spacing / 2
    sigma = 0.22 * spacing
    pool_amp = {"checker": 0.28, "terrazzo": 0.18, "lino": 0.14}[venue.style.floor_pattern]
    pools = 1.0 + pool_amp * np.exp(-(dy[:, None] ** 2 + dx[None, :] ** 2) / (2 * sigma**2))
    # Darker floor along walls (ambient occlusion), from the distance to the nearest wall.
    free = cv2.resize(venue.free.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST)
    dist_m = cv2.distanceTransform(free, cv2.DIST_L2, 3) * LIGHTMAP_RES_M
    ao = 1.0 - 0.3 * np.exp(-dist_m / 0.45)
    gain = light * tint * (pools * ao)[..., None].astype(np.float32)
    return np.clip(gain * LIGHT_UNIT, 0, 255).astype(np.uint8)
