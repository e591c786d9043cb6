"""The tracker's range of a rendered person is to the person's centre, as the gap is."""

from __future__ import annotations

import math

import numpy as np

from escort_robot.config import CameraMount, TrackingConfig
from escort_robot.tracking.geometry import RearCamera
from escort_robot.world.camera import PinholeCamera
from escort_robot.world.identity import IDENTITY_SPLITS
from escort_robot.world.sequences import random_spec, run_sequence


def _range_errors(seed: int) -> tuple[list[float], list[float]]:
    """(with the offset, without): measured minus labelled distance, fully visible boxes."""
    lo, hi = IDENTITY_SPLITS["dev"]
    rng = np.random.default_rng(seed)
    spec = random_spec(rng, int(rng.integers(lo, hi)), (lo, hi), frames=240)
    camera = PinholeCamera().scaled(640, 360)
    rear = RearCamera.from_mount(CameraMount(width_px=640, height_px=360))
    offset = TrackingConfig().range_offset_m
    with_offset, without = [], []
    for frame in run_sequence(spec, camera, render_every=6):
        e = frame.labels.escortee
        if e is None or e.box is None or e.visible_fraction < 0.99:
            continue
        x, y, _ = rear.ground_position_from_box(e.box, 1.7)
        without.append(math.hypot(x, y) - e.distance_m)
        x, y, _ = rear.ground_position_from_box(e.box, 1.7, offset)
        with_offset.append(math.hypot(x, y) - e.distance_m)
    return with_offset, without


def test_a_rendered_escortee_is_ranged_to_its_centre() -> None:
    with_offset: list[float] = []
    without: list[float] = []
    for seed in (0, 1):
        a, b = _range_errors(seed)
        with_offset += a
        without += b
    assert len(with_offset) >= 20
    # Without the offset every box reads short (its range is to the near foot).
    assert np.median(without) < -0.1
    assert abs(float(np.median(with_offset))) < 0.08
