"""Procedural people: an appearance for every integer identity, and look-alikes.

``appearance_for(identity)`` maps an integer to a person deterministically. The space
is continuous (heights, widths, colours jittered in HSV) with discrete choices on top
(pattern, sleeves, bottoms, hair, bag), so every one of the ``IDENTITY_SPACE`` ordinary
identities is a distinct person and a re-identifier cannot memorise them.

Look-alikes are what makes re-identification honest: ``lookalike_of`` keeps the top and
bottom colours (and skin) of a person and changes only one or two of pattern, build,
height, hair or bag. Look-alikes have their own identity numbers derived from the person
they imitate (``lookalike_identity``), so ``appearance_for`` returns the same look-alike
in every sequence and look-alikes inherit the train/dev/test split of their original.

Colours are BGR uint8 triples (OpenCV order).
"""

from __future__ import annotations

import colorsys
import dataclasses
import enum
from dataclasses import dataclass

import numpy as np

BGR = tuple[int, int, int]

IDENTITY_SPACE = 1_000_000  # ordinary identities: 0 .. IDENTITY_SPACE-1
LOOKALIKE_BASE = 1_000_000_000  # look-alike identities start here
LOOKALIKES_PER_IDENTITY = 16

# Disjoint identity ranges, [start, stop), so that no test person is ever trained on.
IDENTITY_SPLITS: dict[str, tuple[int, int]] = {
    "train": (0, 800_000),
    "dev": (800_000, 900_000),
    "test": (900_000, 1_000_000),
}


class Pattern(enum.IntEnum):
    PLAIN = 0
    STRIPES = 1
    CHECKS = 2
    TWO_TONE = 3
    LOGO = 4


class Sleeve(enum.IntEnum):
    SHORT = 0
    LONG = 1


class Bottom(enum.IntEnum):
    TROUSERS = 0
    SHORTS = 1
    SKIRT = 2


class HairStyle(enum.IntEnum):
    SHORT = 0
    LONG = 1
    PONYTAIL = 2
    BUN = 3
    BALD = 4


class BagKind(enum.IntEnum):
    NONE = 0
    BACKPACK = 1
    SHOULDER = 2  # shoulder bag at the hip, strap across the chest
    HANDBAG = 3  # carried in one hand, swings with the arm
    SUITCASE = 4  # rolling suitcase pulled beside the person


@dataclass(frozen=True, slots=True)
class Appearance:
    """Everything the renderer needs to draw one person (lengths in metres)."""

    height_m: float  # floor to top of head, hair included
    shoulder_width_m: float
    build: float  # girth factor, ~0.85 (slim) .. 1.3 (heavy): torso depth, limb widths
    top_bgr: BGR
    top_pattern: Pattern
    top_pattern_bgr: BGR  # second colour of stripes / checks / two-tone / logo
    sleeve: Sleeve
    bottom_bgr: BGR
    bottom_kind: Bottom
    skin_bgr: BGR
    hair_style: HairStyle
    hair_bgr: BGR
    bag_kind: BagKind
    bag_bgr: BGR
    shoe_bgr: BGR


# Clothing colours people actually wear, as (B, G, R, weight): neutrals dominate.
_TOP_COLOURS = (
    (25, 25, 25, 10),  # black
    (235, 235, 235, 8),  # white
    (128, 128, 128, 6),  # grey
    (85, 45, 30, 6),  # navy
    (150, 110, 70, 4),  # denim / steel blue
    (40, 40, 170, 4),  # red
    (50, 30, 110, 3),  # maroon
    (60, 110, 60, 3),  # green
    (40, 90, 90, 2),  # olive
    (140, 175, 200, 4),  # beige
    (40, 70, 110, 3),  # brown
    (50, 180, 220, 2),  # mustard
    (170, 140, 230, 2),  # pink
    (120, 50, 100, 2),  # purple
    (40, 120, 230, 1),  # orange
    (140, 130, 40, 2),  # teal
    (220, 180, 140, 3),  # light blue
)
_BOTTOM_COLOURS = (
    (120, 75, 40, 10),  # denim
    (80, 50, 30, 6),  # dark denim
    (30, 30, 30, 10),  # black
    (100, 100, 100, 5),  # grey
    (120, 160, 185, 5),  # khaki
    (60, 35, 25, 4),  # navy
    (40, 60, 85, 3),  # brown
    (200, 200, 200, 2),  # light grey
    (50, 50, 140, 1),  # red
    (60, 90, 60, 1),  # olive
)
_HAIR_COLOURS = (
    (20, 20, 25, 10),  # black
    (25, 35, 55, 8),  # dark brown
    (40, 60, 95, 5),  # brown
    (90, 150, 200, 3),  # blonde
    (30, 50, 120, 2),  # auburn
    (140, 140, 145, 2),  # grey
    (210, 210, 215, 1),  # white
)
_BAG_COLOURS = (
    (25, 25, 25, 8),
    (35, 60, 95, 4),
    (100, 100, 100, 3),
    (80, 45, 30, 3),
    (40, 40, 150, 2),
    (60, 110, 60, 1),
    (140, 175, 200, 2),
)
_SHOE_COLOURS = ((25, 25, 25, 8), (225, 225, 225, 5), (40, 60, 90, 3), (110, 110, 110, 2))
# Skin tones from dark to light along a curve (BGR).
_SKIN_DARK = np.array([45.0, 62.0, 98.0])
_SKIN_MID = np.array([95.0, 130.0, 180.0])
_SKIN_LIGHT = np.array([180.0, 200.0, 235.0])


def _weighted_pick(rng: np.random.Generator, table: tuple[tuple[int, ...], ...]) -> BGR:
    weights = np.array([row[3] for row in table], dtype=float)
    row = table[int(rng.choice(len(table), p=weights / weights.sum()))]
    return (row[0], row[1], row[2])


def _jitter(rng: np.random.Generator, bgr: BGR, hue: float = 0.02, amount: float = 0.12) -> BGR:
    """Move a colour a little in HSV so no two people share it exactly."""
    h, s, v = colorsys.rgb_to_hsv(bgr[2] / 255.0, bgr[1] / 255.0, bgr[0] / 255.0)
    h = (h + rng.uniform(-hue, hue)) % 1.0
    s = float(np.clip(s * rng.uniform(1 - amount, 1 + amount), 0.0, 1.0))
    v = float(np.clip(v * rng.uniform(1 - amount, 1 + amount), 0.03, 1.0))
    r, g, b = colorsys.hsv_to_rgb(h, s, v)
    return (round(b * 255), round(g * 255), round(r * 255))


def _skin(rng: np.random.Generator) -> BGR:
    t = rng.uniform(0.0, 1.0)
    if t < 0.5:
        c = _SKIN_DARK + (_SKIN_MID - _SKIN_DARK) * (t / 0.5)
    else:
        c = _SKIN_MID + (_SKIN_LIGHT - _SKIN_MID) * ((t - 0.5) / 0.5)
    c = c * rng.uniform(0.94, 1.06, size=3)
    b, g, r = np.clip(np.round(c), 0, 255).astype(int)
    return (int(b), int(g), int(r))


def _contrasting(rng: np.random.Generator, base: BGR) -> BGR:
    """Second colour for a pattern: white or black against the base, or another hue."""
    if rng.random() < 0.6:
        luminance = 0.114 * base[0] + 0.587 * base[1] + 0.299 * base[2]
        return (230, 230, 230) if luminance < 128 else (30, 30, 30)
    return _jitter(rng, _weighted_pick(rng, _TOP_COLOURS))


def _rng_for(identity: int, seed_space: int, tag: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(identity), int(seed_space), tag]))


def _choice(rng: np.random.Generator, n: int, probs: tuple[float, ...]) -> int:
    p = np.asarray(probs, dtype=float)
    return int(rng.choice(n, p=p / p.sum()))


def _draw_hair(rng: np.random.Generator) -> tuple[HairStyle, BGR]:
    style = HairStyle(_choice(rng, len(HairStyle), (0.38, 0.24, 0.14, 0.1, 0.06)))
    return style, _jitter(rng, _weighted_pick(rng, _HAIR_COLOURS), amount=0.08)


def _draw_bag(rng: np.random.Generator) -> tuple[BagKind, BGR]:
    kind = BagKind(_choice(rng, len(BagKind), (0.4, 0.24, 0.14, 0.12, 0.1)))
    return kind, _jitter(rng, _weighted_pick(rng, _BAG_COLOURS))


def _draw_body(rng: np.random.Generator) -> tuple[float, float, float]:
    height_m = float(np.clip(rng.normal(1.70, 0.09), 1.50, 1.98))
    # Shoulders scale loosely with height; build is independent girth.
    shoulder_m = float(np.clip(0.41 + 0.25 * (height_m - 1.70) + rng.normal(0, 0.025), 0.34, 0.52))
    build = float(np.clip(rng.normal(1.03, 0.11), 0.85, 1.32))
    return height_m, shoulder_m, build


def _ordinary_appearance(identity: int, seed_space: int) -> Appearance:
    rng = _rng_for(identity, seed_space, 0xA11CE)
    height_m, shoulder_m, build = _draw_body(rng)
    top = _jitter(rng, _weighted_pick(rng, _TOP_COLOURS))
    pattern = Pattern(_choice(rng, len(Pattern), (0.45, 0.2, 0.1, 0.15, 0.1)))
    hair_style, hair = _draw_hair(rng)
    bag_kind, bag = _draw_bag(rng)
    return Appearance(
        height_m=height_m,
        shoulder_width_m=shoulder_m,
        build=build,
        top_bgr=top,
        top_pattern=pattern,
        top_pattern_bgr=_contrasting(rng, top),
        sleeve=Sleeve(_choice(rng, 2, (0.4, 0.6))),
        bottom_bgr=_jitter(rng, _weighted_pick(rng, _BOTTOM_COLOURS)),
        bottom_kind=Bottom(_choice(rng, 3, (0.78, 0.12, 0.1))),
        skin_bgr=_skin(rng),
        hair_style=hair_style,
        hair_bgr=hair,
        bag_kind=bag_kind,
        bag_bgr=bag,
        shoe_bgr=_jitter(rng, _weighted_pick(rng, _SHOE_COLOURS), amount=0.06),
    )


_LOOKALIKE_TRAITS = ("pattern", "build", "height", "hair", "bag")


def lookalike_of(a: Appearance, rng: np.random.Generator) -> Appearance:
    """A different person wearing the same colours as ``a``.

    Top, bottom, skin, sleeves and shoes are kept; one or two of pattern, build,
    height, hair and bag change, each by an amount a person would notice up close but
    not at ten metres.
    """
    n_changes = 1 if rng.random() < 0.55 else 2
    traits = rng.choice(len(_LOOKALIKE_TRAITS), size=n_changes, replace=False)
    changes: dict[str, object] = {}
    for t in (_LOOKALIKE_TRAITS[int(i)] for i in traits):
        if t == "pattern":
            patterns = [p for p in Pattern if p != a.top_pattern]
            changes["top_pattern"] = patterns[int(rng.integers(len(patterns)))]
            changes["top_pattern_bgr"] = _contrasting(rng, a.top_bgr)
        elif t == "build":
            sign = 1.0 if rng.random() < 0.5 else -1.0
            changes["build"] = float(np.clip(a.build + sign * rng.uniform(0.12, 0.22), 0.8, 1.4))
            changes["shoulder_width_m"] = float(
                np.clip(a.shoulder_width_m + sign * rng.uniform(0.03, 0.06), 0.32, 0.55)
            )
        elif t == "height":
            sign = 1.0 if rng.random() < 0.5 else -1.0
            dh = sign * rng.uniform(0.06, 0.14)
            changes["height_m"] = float(np.clip(a.height_m + dh, 1.48, 2.0))
        elif t == "hair":
            styles = [h for h in HairStyle if h != a.hair_style]
            changes["hair_style"] = styles[int(rng.integers(len(styles)))]
            if rng.random() < 0.5:
                changes["hair_bgr"] = _jitter(rng, _weighted_pick(rng, _HAIR_COLOURS), amount=0.08)
        else:  # bag
            bags = [b for b in BagKind if b != a.bag_kind]
            changes["bag_kind"] = bags[int(rng.integers(len(bags)))]
            changes["bag_bgr"] = _jitter(rng, _weighted_pick(rng, _BAG_COLOURS))
    return dataclasses.replace(a, **changes)  # type: ignore[arg-type]


def lookalike_identity(original: int, k: int) -> int:
    """Identity number of the k-th look-alike of ordinary identity ``original``."""
    if not 0 <= original < IDENTITY_SPACE:
        raise ValueError(f"look-alikes exist for ordinary identities only, got {original}")
    if not 0 <= k < LOOKALIKES_PER_IDENTITY:
        raise ValueError(f"look-alike index must be in [0, {LOOKALIKES_PER_IDENTITY}), got {k}")
    return LOOKALIKE_BASE + original * LOOKALIKES_PER_IDENTITY + k


def is_lookalike(identity: int) -> bool:
    return identity >= LOOKALIKE_BASE


def original_of(identity: int) -> int:
    """The ordinary identity a look-alike imitates (itself for ordinary identities)."""
    if identity < LOOKALIKE_BASE:
        return identity
    return (identity - LOOKALIKE_BASE) // LOOKALIKES_PER_IDENTITY


def split_of(identity: int) -> str:
    """Which identity split ("train", "dev", "test") a person belongs to."""
    base = original_of(identity)
    for name, (start, stop) in IDENTITY_SPLITS.items():
        if start <= base < stop:
            return name
    raise ValueError(f"identity {identity} is outside every split")


def appearance_for(identity: int, seed_space: int = 0) -> Appearance:
    """The appearance of ``identity``, the same on every call and every machine.

    Ordinary identities are 0 .. IDENTITY_SPACE-1; identities from
    ``lookalike_identity`` give that look-alike. ``seed_space`` selects another,
    independent universe of people for the same numbers.
    """
    identity = int(identity)
    if identity < 0:
        raise ValueError(f"identity must be non-negative, got {identity}")
    if identity >= LOOKALIKE_BASE:
        original = original_of(identity)
        k = (identity - LOOKALIKE_BASE) % LOOKALIKES_PER_IDENTITY
        if original >= IDENTITY_SPACE:
            raise ValueError(f"identity {identity} is not a valid look-alike identity")
        rng = _rng_for(original, seed_space, 0x1001 + k)
        return lookalike_of(_ordinary_appearance(original, seed_space), rng)
    if identity >= IDENTITY_SPACE:
        raise ValueError(f"ordinary identities are below {IDENTITY_SPACE}, got {identity}")
    return _ordinary_appearance(identity, seed_space)
