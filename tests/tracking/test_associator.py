"""The associator (tracking/associator.py): the paper's rule, the gated rule, the motion
and height gates, the track threshold and its memory, on plain embeddings and boxes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from escort_robot.perception.pipeline import PipelineConfig
from escort_robot.tracking.associator import (
    Associator,
    AssociatorConfig,
    choose_gated,
    choose_paper,
    gated_motion_costs,
    motion_costs,
)
from escort_robot.types import BoxPx


def test_paper_rule_picks_the_nearest_under_the_threshold() -> None:
    d = torch.tensor([0.9, 0.4, 2.0])
    assert choose_paper(d, 1.5).index == 1
    assert choose_paper(d, 0.3).index is None
    assert choose_paper(torch.zeros(0), 1.5).index is None


def test_gated_rule_prefers_the_look_alike_near_the_prediction() -> None:
    config = AssociatorConfig()
    appearance = torch.tensor([0.50, 0.45])  # person 1 looks a little more like the reference
    motion = torch.tensor([0.1, 1.2])  # ... but person 0 is where the tracker expects
    choice = choose_gated(appearance, appearance, motion, 1.5, config)
    assert choice.index == 0
    assert choose_paper(appearance, 1.5).index == 1
    assert not choice.confident  # the two are too close in appearance to trust
    alone = choose_gated(torch.tensor([0.3]), torch.tensor([0.3]), torch.tensor([0.1]), 1.5, config)
    assert alone.index == 0 and alone.confident


def test_gated_rule_never_takes_someone_beyond_the_gate_or_the_threshold() -> None:
    config = AssociatorConfig(motion_gate=1.0)
    far = choose_gated(torch.tensor([0.1]), torch.tensor([0.1]), torch.tensor([3.0]), 1.5, config)
    assert far.index is None
    unlike = choose_gated(
        torch.tensor([1.6]), torch.tensor([1.6]), torch.tensor([0.0]), 1.5, config
    )
    assert unlike.index is None


def test_motion_cost_is_zero_on_the_prediction_and_grows_with_offset_and_scale() -> None:
    pred = BoxPx(100.0, 50.0, 140.0, 150.0)  # 100 px tall
    boxes = torch.tensor(
        [[100.0, 50.0, 140.0, 150.0], [150.0, 50.0, 190.0, 150.0], [110.0, 75.0, 130.0, 125.0]]
    )
    cost = motion_costs(boxes, pred)
    assert cost[0] == pytest.approx(0.0)
    assert cost[1] == pytest.approx(0.5)  # 50 px right = half a body height
    assert cost[2] == pytest.approx(float(np.log(2.0)))  # same centre, half the height


def test_gated_rule_does_not_take_a_part_of_the_escortee_for_them() -> None:
    """Too close to be boxed whole, the escortee may be found only as a torso box inside
    the predicted box: half its height, and no measurement of them."""
    config = AssociatorConfig()
    predicted = BoxPx(100.0, 0.0, 260.0, 360.0)
    boxes = torch.tensor([[150.0, 80.0, 220.0, 250.0], [105.0, 5.0, 255.0, 355.0]])
    appearance = torch.tensor([0.4, 0.5])  # the torso even looks a little more like them
    motion = gated_motion_costs(boxes, predicted, config.height_gate)
    assert bool(torch.isinf(motion[0])) and float(motion[1]) < 0.1
    assert choose_gated(appearance, appearance, motion, 2.0, config).index == 1
    part_only = choose_gated(appearance[:1], appearance[:1], motion[:1], 2.0, config)
    assert part_only.index is None
    # Without the height gate (ungated motion) the torso would have been taken.
    ungated = motion_costs(boxes[:1], predicted)
    assert choose_gated(appearance[:1], appearance[:1], ungated, 2.0, config).index == 0


def test_bad_matcher_values_are_refused_by_name_from_either_config() -> None:
    with pytest.raises(ValueError, match="height_gate"):
        AssociatorConfig(height_gate=1.0)
    with pytest.raises(ValueError, match="height_gate"):
        PipelineConfig(height_gate=1.0)  # the perception section carries the values
    with pytest.raises(ValueError, match="track_min_history"):
        PipelineConfig(track_min_history=9, track_history_frames=4)
    with pytest.raises(ValueError, match="threshold"):
        Associator(float("nan"))


def test_the_perception_section_s_values_reach_the_associator() -> None:
    config = PipelineConfig(motion_gate=0.7, gallery_size=3, track_factor=1.5)
    matcher = config.associator_config()
    assert (matcher.motion_gate, matcher.gallery_size, matcher.track_factor) == (0.7, 3, 1.5)
    assert set(AssociatorConfig.names()) <= set(PipelineConfig.__dataclass_fields__)


# Embeddings: the escortee at 0, a look-alike 1.2 away (under the 2.0 threshold, over
# its track_floor of half of it).
ESCORTEE, LOOKALIKE = torch.tensor([0.0, 0.0]), torch.tensor([1.2, 0.0])
BOX_A = torch.tensor([[100.0, 0.0, 140.0, 100.0]])  # 100 px tall
AT_A = BoxPx(100.0, 0.0, 140.0, 100.0)


def _enrolled(**changes: object) -> Associator:
    config = AssociatorConfig(track_min_history=3, track_history_frames=5, **changes)  # type: ignore[arg-type]
    a = Associator(2.0, config)
    a.enrol(ESCORTEE)
    return a


def test_nothing_is_chosen_before_enrolment_or_among_nobody() -> None:
    a = Associator(2.0)
    assert a.choose(ESCORTEE[None], BOX_A, AT_A, 0).index is None
    a.enrol(ESCORTEE)
    assert a.choose(torch.zeros(0, 2), torch.zeros(0, 4), AT_A, 0).index is None


def test_a_look_alike_on_the_prediction_is_refused_once_the_escortee_matched_closely() -> None:
    """The track threshold: the escortee matched at ~0.1 frame after frame, so a look-alike
    at 1.2 (under the 2.0 threshold) stepping onto the predicted box is not taken."""
    a = _enrolled()
    fresh = _enrolled()
    assert fresh.choose(LOOKALIKE[None], BOX_A, AT_A, 0).index == 0  # no match level yet
    for t in range(5):
        assert a.choose((ESCORTEE + 0.1)[None], BOX_A, AT_A, t).index == 0
    bound = a.track_threshold
    assert bound == pytest.approx(1.0)  # the floor: half the threshold
    assert a.choose(LOOKALIKE[None], BOX_A, AT_A, 5).index is None
    # Without a prediction (re-acquisition) the bound holds too, for track_memory_frames.
    assert a.choose(LOOKALIKE[None], BOX_A, None, 6).index is None


def test_the_match_level_is_forgotten_after_track_memory_frames_and_on_reset() -> None:
    a = _enrolled(track_memory_frames=10)
    for t in range(5):
        a.choose((ESCORTEE + 0.1)[None], BOX_A, AT_A, t)
    assert a.choose(LOOKALIKE[None], BOX_A, None, 14).index is None  # 10 frames on: held
    assert a.choose(LOOKALIKE[None], BOX_A, None, 15).index == 0  # 11 on: learnt afresh
    b = _enrolled()
    for t in range(5):
        b.choose((ESCORTEE + 0.1)[None], BOX_A, AT_A, t)
    b.reset(keep_reference=True)
    assert b.enrolled and b.track_threshold is None
    assert b.choose(LOOKALIKE[None], BOX_A, AT_A, 5).index == 0
    b.reset()
    assert not b.enrolled


def test_confident_matches_join_the_gallery_spaced_and_the_paper_rule_keeps_none() -> None:
    a = _enrolled(gallery_every_frames=3)
    for t in range(9):
        a.choose((ESCORTEE + 0.05)[None], BOX_A, AT_A, t)
    assert a.gallery.additions == 3  # frames 0, 3, 6
    paper = _enrolled(use_motion_gate=False)
    for t in range(9):
        assert paper.choose((ESCORTEE + 0.05)[None], BOX_A, AT_A, t).index == 0
    assert paper.gallery.additions == 0 and paper.track_threshold is None


# A look-alike close enough to pass the track threshold (0.8 < its floor of 1.0).
NEAR_LOOKALIKE = torch.tensor([0.8, 0.0])
BOX_B = torch.tensor([[300.0, 0.0, 340.0, 100.0]])  # beside the escortee, clear of BOX_A
TORSO_IN_A = torch.tensor([[105.0, 20.0, 135.0, 70.0]])  # a second box on the escortee


def _watching(**changes: object) -> Associator:
    """An associator with the bystander rule on (off by default), 90 frames' memory."""
    return _enrolled(**{"bystander_memory_frames": 90, **changes})


def _beside(a: Associator, frames: range, other: torch.Tensor, other_box: torch.Tensor) -> None:
    """The escortee matched confidently on the prediction, ``other`` in the same frames."""
    for t in frames:
        people = torch.stack((ESCORTEE + 0.05, other))
        choice = a.choose(people, torch.cat((BOX_A, other_box)), AT_A, t)
        assert choice.index == 0 and choice.confident


def test_someone_seen_beside_the_escortee_is_not_taken_for_them_when_they_vanish() -> None:
    """The look-alike walked beside the escortee; the escortee is hidden and the look-alike
    steps onto the predicted box. On appearance (0.78, under the track threshold of 1.0)
    they would be taken; they look more like the bystander they were a moment ago."""
    # Off (memory 0), or asked to be surer than this (a margin of 1.0), they are taken.
    for memory, margin, taken in ((90, 0.0, None), (0, 0.0, 0), (90, 1.0, 0)):  # 0: off
        a = _watching(bystander_memory_frames=memory, bystander_margin=margin)
        _beside(a, range(5), NEAR_LOOKALIKE, BOX_B)
        step_in = (NEAR_LOOKALIKE - torch.tensor([0.02, 0.0]))[None]
        assert a.choose(step_in, BOX_A, AT_A, 5).index == taken
        assert a.choose(step_in, BOX_A, None, 6).index == taken  # re-acquiring: the same
    # The escortee coming back is taken at once: nearer their gallery than any bystander.
    a = _watching()
    _beside(a, range(5), NEAR_LOOKALIKE, BOX_B)
    assert a.choose(step_in, BOX_A, AT_A, 5).index is None
    assert a.choose((ESCORTEE + 0.1)[None], BOX_A, AT_A, 6).index == 0


def test_bystanders_are_forgotten_after_their_memory_and_on_reset() -> None:
    a = _watching(bystander_memory_frames=10, track_memory_frames=100)
    _beside(a, range(5), NEAR_LOOKALIKE, BOX_B)
    step_in = NEAR_LOOKALIKE[None]
    assert a.choose(step_in, BOX_A, AT_A, 14).index is None  # 10 frames after frame 4: held
    assert a.choose(step_in, BOX_A, AT_A, 15).index == 0  # 11 after: forgotten
    b = _watching()
    _beside(b, range(5), NEAR_LOOKALIKE, BOX_B)
    b.reset(keep_reference=True)
    assert b.choose(step_in, BOX_A, AT_A, 5).index == 0


def test_a_second_box_on_the_escortee_never_becomes_a_bystander() -> None:
    """A torso boxed inside the escortee's box looks like them: remembered as a bystander
    it would refuse the escortee next time they look a little different."""
    turned = torch.tensor([0.6, 0.0])  # the escortee, seen from another side
    for overlap, taken in ((0.2, 0), (1.0, None)):
        a = _watching(bystander_max_overlap=overlap)
        _beside(a, range(5), torch.tensor([0.5, 0.0]), TORSO_IN_A)
        assert a.choose(turned[None], BOX_A, AT_A, 5).index == taken


def test_bad_bystander_values_are_refused_by_name() -> None:
    with pytest.raises(ValueError, match="bystander_memory_frames"):
        AssociatorConfig(bystander_memory_frames=-1)
    with pytest.raises(ValueError, match="bystander_max_overlap"):
        PipelineConfig(bystander_max_overlap=1.5)
