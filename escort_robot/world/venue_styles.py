"""What a mall, an airport and a hospital look like: layout sizes, materials, lighting."""

from __future__ import annotations

from dataclasses import dataclass

BGR = tuple[int, int, int]

VENUE_KINDS: tuple[str, ...] = ("mall", "airport", "hospital")

WARM = (0.92, 0.99, 1.07)
NEUTRAL = (1.0, 1.0, 1.0)
COOL = (1.07, 1.02, 0.94)


@dataclass(frozen=True, slots=True)
class LayoutParams:
    hall_size_m: tuple[float, float]  # side of a hall, drawn uniformly
    corridor_width_m: tuple[float, float]
    corridor_length_m: tuple[float, float]
    links: tuple[int, int]  # corridor + hall pairs along the route


@dataclass(frozen=True, slots=True)
class VenueStyle:
    kind: str
    layout: LayoutParams
    ceiling_height_m: float
    floor_pattern: str  # "checker", "terrazzo" or "lino"
    tile_m: float
    tile_bgr_a: BGR
    tile_bgr_b: BGR
    grout_bgr: BGR
    wall_bgrs: tuple[BGR, ...]
    skirting_bgr: BGR
    ceiling_bgr: BGR
    ceiling_panel_m: float
    light_spacing_m: float  # ceiling lights on a square grid, pools of light under them
    light_gain_range: tuple[float, float]
    tints: tuple[tuple[float, float, float], ...]
    pillar_spacing_m: float  # 0: no pillars
    pillar_half_size_m: tuple[float, float]
    pillar_bgr: BGR
    storefront_kinds: tuple[tuple[str, float], ...]
    storefront_width_m: dict[str, tuple[float, float]]
    storefront_gap_m: tuple[float, float]
    storefront_fill: float  # probability that a slot along a wall has a front
    frame_bgrs: tuple[BGR, ...]
    fog_bgr: BGR  # what the far distance fades to


STYLES: dict[str, VenueStyle] = {
    "mall": VenueStyle(
        kind="mall",
        layout=LayoutParams((12.0, 22.0), (4.5, 7.0), (10.0, 22.0), (4, 6)),
        ceiling_height_m=4.5,
        floor_pattern="checker",
        tile_m=0.6,
        tile_bgr_a=(178, 192, 204),
        tile_bgr_b=(150, 162, 174),
        grout_bgr=(120, 128, 136),
        wall_bgrs=((212, 222, 230), (200, 205, 210), (180, 196, 214), (222, 226, 226)),
        skirting_bgr=(70, 75, 80),
        ceiling_bgr=(210, 214, 218),
        ceiling_panel_m=1.2,
        light_spacing_m=3.6,
        light_gain_range=(0.8, 1.15),
        tints=(WARM, WARM, NEUTRAL, COOL),
        pillar_spacing_m=7.0,
        pillar_half_size_m=(0.3, 0.45),
        pillar_bgr=(205, 210, 214),
        storefront_kinds=(("shop", 0.85), ("door", 0.15)),
        storefront_width_m={"shop": (3.5, 8.0), "door": (1.0, 1.6)},
        storefront_gap_m=(0.3, 1.5),
        storefront_fill=0.8,
        frame_bgrs=((60, 60, 60), (180, 180, 180), (40, 50, 70), (200, 200, 205)),
        fog_bgr=(175, 182, 188),
    ),
    "airport": VenueStyle(
        kind="airport",
        layout=LayoutParams((16.0, 28.0), (7.0, 11.0), (14.0, 26.0), (4, 5)),
        ceiling_height_m=6.0,
        floor_pattern="terrazzo",
        tile_m=1.0,
        tile_bgr_a=(160, 160, 158),
        tile_bgr_b=(140, 141, 140),
        grout_bgr=(110, 110, 110),
        wall_bgrs=((200, 200, 196), (215, 212, 205), (170, 165, 160)),
        skirting_bgr=(90, 90, 95),
        ceiling_bgr=(228, 228, 225),
        ceiling_panel_m=2.5,
        light_spacing_m=5.0,
        light_gain_range=(0.85, 1.2),
        tints=(COOL, NEUTRAL, NEUTRAL, WARM),
        pillar_spacing_m=9.0,
        pillar_half_size_m=(0.4, 0.6),
        pillar_bgr=(200, 200, 198),
        storefront_kinds=(("window", 0.45), ("gate", 0.3), ("shop", 0.25)),
        storefront_width_m={"window": (5.0, 12.0), "gate": (3.0, 5.0), "shop": (4.0, 9.0)},
        storefront_gap_m=(0.5, 2.0),
        storefront_fill=0.7,
        frame_bgrs=((90, 90, 90), (160, 160, 160), (50, 50, 50)),
        fog_bgr=(185, 185, 182),
    ),
    "hospital": VenueStyle(
        kind="hospital",
        layout=LayoutParams((6.0, 10.0), (2.6, 3.4), (12.0, 26.0), (4, 6)),
        ceiling_height_m=2.8,
        floor_pattern="lino",
        tile_m=0.3,
        tile_bgr_a=(180, 190, 180),
        tile_bgr_b=(172, 182, 172),
        grout_bgr=(150, 160, 150),
        wall_bgrs=((210, 225, 215), (225, 215, 200), (220, 222, 224), (200, 220, 225)),
        skirting_bgr=(110, 120, 100),
        ceiling_bgr=(220, 224, 224),
        ceiling_panel_m=0.6,
        light_spacing_m=2.4,
        light_gain_range=(0.75, 1.1),
        tints=(COOL, COOL, NEUTRAL),
        pillar_spacing_m=0.0,
        pillar_half_size_m=(0.3, 0.3),
        pillar_bgr=(210, 215, 215),
        storefront_kinds=(("door", 0.8), ("window", 0.2)),
        storefront_width_m={"door": (1.1, 1.6), "window": (1.5, 3.0)},
        storefront_gap_m=(2.0, 4.5),
        storefront_fill=0.85,
        frame_bgrs=((150, 150, 140), (120, 130, 110), (200, 200, 200)),
        fog_bgr=(190, 198, 194),
    ),
}
