"""Procedural identities: deterministic, numerous, and look-alikes that share colours."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from escort_robot.world.identity import (
    IDENTITY_SPLITS,
    appearance_for,
    is_lookalike,
    lookalike_identity,
    lookalike_of,
    original_of,
    split_of,
)


def test_appearance_is_a_function_of_identity() -> None:
    assert appearance_for(1234) == appearance_for(1234)
    assert appearance_for(1234) != appearance_for(1235)
    assert appearance_for(1234, seed_space=1) != appearance_for(1234)


def test_thousands_of_distinct_people() -> None:
    people = {appearance_for(i) for i in range(0, 300_000, 100)}
    assert len(people) == 3000
    heights = np.array([a.height_m for a in people])
    assert heights.min() >= 1.5 and heights.max() <= 1.98 and heights.std() > 0.06
    assert len({a.top_bgr for a in people}) > 1500  # colours are jittered, not a short list


@pytest.mark.parametrize("seed", range(30))
def test_lookalikes_share_colours_and_differ_in_one_or_two_traits(seed: int) -> None:
    a = appearance_for(seed)
    b = lookalike_of(a, np.random.default_rng(seed))
    assert (b.top_bgr, b.bottom_bgr, b.skin_bgr, b.shoe_bgr) == (
        a.top_bgr,
        a.bottom_bgr,
        a.skin_bgr,
        a.shoe_bgr,
    )
    changed = {f.name for f in dataclasses.fields(a) if getattr(a, f.name) != getattr(b, f.name)}
    groups = {
        "pattern": {"top_pattern", "top_pattern_bgr"},
        "build": {"build", "shoulder_width_m"},
        "height": {"height_m"},
        "hair": {"hair_style", "hair_bgr"},
        "bag": {"bag_kind", "bag_bgr"},
    }
    assert changed <= set().union(*groups.values())
    touched = [g for g, fields in groups.items() if changed & fields]
    assert 1 <= len(touched) <= 2


def test_lookalike_identities_belong_to_their_originals_split() -> None:
    test_person = IDENTITY_SPLITS["test"][0] + 5
    twin = lookalike_identity(test_person, 3)
    assert is_lookalike(twin) and original_of(twin) == test_person
    assert split_of(twin) == "test" and split_of(7) == "train"
    assert appearance_for(twin) == appearance_for(twin)
    assert appearance_for(twin).top_bgr == appearance_for(test_person).top_bgr
    with pytest.raises(ValueError):
        appearance_for(-1)
    with pytest.raises(ValueError):
        lookalike_identity(test_person, 16)
