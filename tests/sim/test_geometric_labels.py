"""The oracle's labels from geometry agree with the rendered ones (what they replace)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from escort_robot.config_load import load_config
from escort_robot.sim.closed_loop import ORACLE_RENDER_WH, build_world, mount_camera
from escort_robot.sim.oracle import Oracle
from escort_robot.sim.scenario import OraclePerception, load_scenario
from escort_robot.types import BoxPx
from escort_robot.world.geometric_labels import GeometricLabeller
from escort_robot.world.labels import FrameLabels
from escort_robot.world.render import Renderer

MIN_VISIBLE = 0.35


def iou(a: BoxPx, b: BoxPx) -> float:
    ix = max(0.0, min(a.x2_px, b.x2_px) - max(a.x1_px, b.x1_px))
    iy = max(0.0, min(a.y2_px, b.y2_px) - max(a.y1_px, b.y1_px))
    union = (
        (a.x2_px - a.x1_px) * (a.y2_px - a.y1_px) + (b.x2_px - b.x1_px) * (b.y2_px - b.y1_px)
    ) - ix * iy
    return ix * iy / union


@pytest.fixture(scope="module")
def frames() -> list[tuple[FrameLabels, FrameLabels]]:
    """(rendered, geometric) labels of 60 frames of lookalike_crossing (look-alikes and
    passers-by crossing between robot and escortee), the robot driven along the route."""
    scenario, _ = load_scenario("lookalike_crossing")
    cfg = load_config(scenario.venue, scenario.robot)
    world = build_world(scenario)
    camera = mount_camera(cfg).scaled(*ORACLE_RENDER_WH)
    renderer = Renderer(camera, world.venue)
    geometry = GeometricLabeller(camera, world.venue)
    rng = np.random.default_rng(0)
    out = []
    s_m = 0.0
    for k in range(240):
        s_m += 0.9 / 30
        pose = world.route.point_at(s_m)
        world.step(1 / 30, pose, 0.9)
        if k % 4 == 0:
            _, rendered = renderer.render(world, pose, 0.9, rng)
            out.append((rendered, geometry.labels(world, pose)))
    return out


def test_the_escortee_is_seen_when_rendered_and_boxed_alike(
    frames: list[tuple[FrameLabels, FrameLabels]],
) -> None:
    agree, ious, heights = [], [], []
    for rendered, geometric in frames:
        r, g = rendered.escortee, geometric.escortee
        assert r is not None and g is not None
        seen_r = r.box is not None and r.visible_fraction >= MIN_VISIBLE
        seen_g = g.box is not None and g.visible_fraction >= MIN_VISIBLE
        agree.append(seen_r == seen_g)
        if seen_r and seen_g:
            assert r.box is not None and g.box is not None
            ious.append(iou(r.box, g.box))
            heights.append((g.box.y2_px - g.box.y1_px) / (r.box.y2_px - r.box.y1_px))
        assert g.distance_m == pytest.approx(r.distance_m)
        assert geometric.gap_m == pytest.approx(rendered.gap_m)
    assert np.mean(agree) >= 0.97
    assert len(ious) >= 0.8 * len(frames)
    assert np.median(ious) >= 0.85
    # Box height is what the tracker's range comes from: within 3 % (median).
    assert abs(np.median(heights) - 1.0) <= 0.03


def test_who_else_is_visible_mostly_agrees(
    frames: list[tuple[FrameLabels, FrameLabels]],
) -> None:
    agree = []
    for rendered, geometric in frames:
        shown_r = {p.identity for p in rendered.people if p.visible_fraction >= MIN_VISIBLE}
        shown_g = {p.identity for p in geometric.people if p.visible_fraction >= MIN_VISIBLE}
        for identity in shown_r | shown_g:
            agree.append((identity in shown_r) == (identity in shown_g))
    assert len(agree) > 100
    assert np.mean(agree) >= 0.9


def test_the_oracle_observes_the_same_from_either(
    frames: list[tuple[FrameLabels, FrameLabels]],
) -> None:
    """Noise-free oracle: the subject it reports, and its box in the robot camera."""
    spec = OraclePerception(box_noise_px=0.0, miss_probability=0.0, probs_noise=0.0)
    scale = 1280 / ORACLE_RENDER_WH[0]
    from_render, from_geometry = Oracle(spec, scale), Oracle(spec, scale)
    same_subject, ious = [], []
    for k, (rendered, geometric) in enumerate(frames):
        a = from_render.observe(rendered, k / 5, k)
        b = from_geometry.observe(geometric, k / 5, k)
        same_subject.append((a.subject is None) == (b.subject is None))
        if a.subject is not None and b.subject is not None:
            assert a.subject.identity == b.subject.identity
            assert a.action_probs == b.action_probs
            ious.append(iou(a.subject.box, b.subject.box))
    assert np.mean(same_subject) >= 0.97
    assert np.median(ious) >= 0.85


def test_a_person_behind_a_wall_is_hidden() -> None:
    """Looking down a corridor of the venue, someone beyond its end wall is not seen."""
    scenario, _ = load_scenario("lookalike_crossing")
    world = build_world(scenario)
    cfg = load_config(scenario.venue, scenario.robot)
    camera = mount_camera(cfg).scaled(*ORACLE_RENDER_WH)
    geometry = GeometricLabeller(camera, world.venue)
    venue = world.venue
    # The robot at the route's start looks back into the dead-end corridor behind it:
    # the escortee stands there, in view; move them 3 m past the end wall.
    pose = world.route.point_at(0.0)
    seen = geometry.labels(world, pose).escortee
    assert seen is not None and seen.visible_fraction > 0.5
    x, y, h = pose
    back = venue.clearance_m(x, y, -math.cos(h), -math.sin(h), 40.0)
    walker = world._escortee  # a test may place the escortee by hand
    walker.place(x - (back + 3.0) * math.cos(h), y - (back + 3.0) * math.sin(h), h)
    hidden = geometry.labels(world, pose).escortee
    assert hidden is not None and hidden.box is None and hidden.visible_fraction == 0.0
