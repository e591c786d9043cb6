"""Baselines: colour-histogram ReID, the box rule for actions, the miniROAD-style GRU."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from escort_robot.evaluation.baselines import (
    BoxRuleAction,
    GruActionHead,
    GruActionSpec,
    GruTrainConfig,
    HistogramReidentifier,
    load_gru_action,
    save_gru_action,
    train_gru_action,
)
from escort_robot.perception.action_head import ActionStream
from escort_robot.perception.box_features import PersonFeatureSpec
from escort_robot.training.action import SubjectTracks
from escort_robot.types import Action, BoxPx

torch.set_num_threads(1)


def _three_people() -> tuple[torch.Tensor, torch.Tensor]:
    """A [1, 3, 60, 90] frame with red, green and blue people side by side."""
    frame = torch.zeros(1, 3, 60, 90)
    for k in range(3):
        frame[0, k, 10:55, 5 + 30 * k : 25 + 30 * k] = 0.9
    boxes = torch.tensor(
        [[(5 + 30 * k) / 90, 10 / 60, (25 + 30 * k) / 90, 55 / 60] for k in range(3)]
    )
    return frame, boxes


def test_histogram_reid_finds_the_enrolled_colour_and_says_absent_for_strangers() -> None:
    frame, boxes = _three_people()
    reid = HistogramReidentifier()
    reid.enrol(frame, boxes[1])
    assert reid.choose(frame, boxes).index == 1
    assert reid.choose(frame, boxes[[0, 2]]).index is None  # only strangers in view
    assert reid.choose(frame, torch.zeros(0, 4)).index is None
    reid.reset()
    with pytest.raises(RuntimeError, match="enrol"):
        reid.distances(frame, boxes)


def _box_of_height(h_px: float) -> BoxPx:
    return BoxPx(100.0, 300.0 - h_px, 100.0 + 0.3 * h_px, 300.0)


def test_box_rule_tells_following_lagging_and_stopping_apart() -> None:
    fy, height = 160.0, 1.7  # gap_m = 272 / box height
    near = BoxRuleAction(fy, person_height_m=height)
    assert all(near.push(_box_of_height(200.0)) == (1.0, 0.0, 0.0) for _ in range(10))

    steady_far = BoxRuleAction(fy, person_height_m=height)
    out = [steady_far.push(_box_of_height(272.0 / 2.8)) for _ in range(30)]
    assert out[-1] is not None and out[-1][int(Action.LAGGING)] == 1.0

    left_behind = BoxRuleAction(fy, person_height_m=height)  # gap grows at 1 m/s
    out = [left_behind.push(_box_of_height(272.0 / (2.5 + t / 30))) for t in range(30)]
    assert out[-1] is not None and out[-1][int(Action.STOPPING)] == 1.0
    assert left_behind.push(None) is None


def test_box_rule_with_the_robot_speed_tells_a_slow_walker_from_a_stopped_one() -> None:
    fy, height = 160.0, 1.7  # gap_m = 272 / box height
    # The robot at 1.2 m/s; the gap grows at 0.8 m/s: the escortee still walks at 0.4 m/s.
    # Without the robot's speed the rule calls that stopping; with it, lagging.
    boxes = [_box_of_height(272.0 / (2.5 + 0.8 * t / 30)) for t in range(30)]
    blind, told = (
        BoxRuleAction(fy, person_height_m=height),
        BoxRuleAction(fy, person_height_m=height),
    )
    assert [blind.push(b) for b in boxes][-1] == (0.0, 0.0, 1.0)
    assert [told.push(b, ego_speed_mps=1.2) for b in boxes][-1] == (0.0, 1.0, 0.0)
    # The robot halted, the escortee standing 1.5 m behind: stopping, whatever the gap.
    still = BoxRuleAction(fy, person_height_m=height)
    out = [still.push(_box_of_height(272.0 / 1.5), ego_speed_mps=0.0) for _ in range(10)]
    assert out[-1] == (0.0, 0.0, 1.0)


def _tracks(sequences: int, frames: int, d: int, seed: int) -> SubjectTracks:
    """Each sequence holds one action; the vectors carry it (plus noise)."""
    g = torch.Generator().manual_seed(seed)
    actions = torch.arange(sequences) % 3
    vectors = torch.randn(sequences, frames, d, generator=g) * 0.5
    vectors[torch.arange(sequences), :, actions] += 2.0
    valid = torch.rand(sequences, frames, generator=g) > 0.1
    return SubjectTracks(
        vectors=vectors,
        valid=valid,
        actions=actions[:, None].expand(-1, frames).clone(),
        lengths=torch.full((sequences,), frames),
    )


def test_gru_baseline_learns_a_separable_task_and_streams(tmp_path: Path) -> None:
    spec = GruActionSpec(input_size=6, embed_size=16, hidden_size=16, window=8)
    head = train_gru_action(_tracks(9, 20, 6, 0), spec, GruTrainConfig(steps=60, batch_size=16))
    test = _tracks(6, 8, 6, 1)
    with torch.no_grad():
        pred = head(test.vectors, test.valid).logits.argmax(-1)
    assert (pred == test.actions[:, -1]).float().mean() >= 5 / 6

    stream = ActionStream(head)
    probs = None
    for t in range(8):
        probs = stream.push(test.vectors[2, t])
    assert probs is not None and sum(probs) == pytest.approx(1.0)

    path = tmp_path / "gru_action.safetensors"
    save_gru_action(path, head, PersonFeatureSpec())
    loaded, features = load_gru_action(path)
    assert features == PersonFeatureSpec()
    with torch.no_grad():
        assert torch.allclose(
            loaded(test.vectors, test.valid).logits, head(test.vectors, test.valid).logits
        )


def test_gru_ignores_masked_frames_contents() -> None:
    head = GruActionHead(GruActionSpec(input_size=4, window=5)).eval()
    v = torch.randn(1, 5, 4)
    valid = torch.tensor([[True, False, True, True, False]])
    noisy = v.clone()
    noisy[~valid] = 100.0
    with torch.no_grad():
        assert torch.allclose(head(v, valid).logits, head(noisy, valid).logits)


def test_the_gru_baseline_streams_like_the_escorte_head() -> None:
    """The harness runs the GRU through ActionStream; its spec has no geometry filter,
    so the boxes go in as given."""
    from typing import cast

    from escort_robot.perception.action_head import ActionHead, ActionStream

    head = GruActionHead(GruActionSpec(input_size=4, window=5)).eval()
    stream = ActionStream(cast(ActionHead, head), min_valid_frames=1)
    v = torch.randn(5, 4)
    probs = None
    for row in v:
        probs = stream.push(row)
    assert probs is not None and sum(probs) == pytest.approx(1.0)
    assert torch.equal(stream.window_tensors()[0], v)
