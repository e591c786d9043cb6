"""AP50, ReID precision and action precision on cases worked out by hand."""

from __future__ import annotations

import math

import pytest
import torch

from escort_robot.training.features import PersonTable
from escort_robot.training.metrics import (
    ImageDetections,
    ImageTruth,
    ReidFrame,
    action_precision,
    average_precision,
    reid_precision,
)
from escort_robot.training.reid import reid_scores
from escort_robot.world.identity import lookalike_identity


def _det(boxes: list[list[float]], scores: list[float]) -> ImageDetections:
    return ImageDetections(torch.tensor(boxes).reshape(-1, 4), torch.tensor(scores))


def _gt(boxes: list[list[float]], ignore: list[bool] | None = None) -> ImageTruth:
    ig = None if ignore is None else torch.tensor(ignore)
    return ImageTruth(torch.tensor(boxes).reshape(-1, 4), ig)


A = [0.0, 0.0, 10.0, 10.0]
B = [20.0, 20.0, 30.0, 30.0]
FAR = [50.0, 50.0, 60.0, 60.0]


def test_perfect_detections_give_ap_one() -> None:
    result = average_precision([_det([A, B], [0.9, 0.8])], [_gt([A, B])])
    assert result.ap == pytest.approx(1.0)
    assert result.max_recall == pytest.approx(1.0)


def test_ranked_false_positive_costs_what_voc_all_point_says() -> None:
    # Ranking: TP (A), FP (FAR), TP (B). Recall 0.5 at precision 1, recall 1 at 2/3:
    # AP = 0.5 * 1 + 0.5 * 2/3.
    dets = [_det([A, FAR, B], [0.9, 0.8, 0.7])]
    result = average_precision(dets, [_gt([A, B])])
    assert result.ap == pytest.approx(0.5 + 0.5 * 2 / 3)


def test_duplicates_are_false_positives_and_misses_lower_recall() -> None:
    dets = [_det([A, A], [0.9, 0.8]), _det([], [])]
    result = average_precision(dets, [_gt([A]), _gt([B])])
    assert result.max_recall == pytest.approx(0.5)
    assert result.ap == pytest.approx(0.5)


def test_iou_below_half_is_a_miss() -> None:
    shifted = [6.0, 0.0, 16.0, 10.0]  # IoU with A = 4/16 = 0.25
    assert average_precision([_det([shifted], [0.9])], [_gt([A])]).ap == 0.0


def test_ignored_people_neither_reward_nor_punish() -> None:
    truth = [_gt([A, B], ignore=[False, True])]
    with_hit = average_precision([_det([A, B], [0.9, 0.95])], truth)
    without = average_precision([_det([A], [0.9])], truth)
    assert with_hit.ap == pytest.approx(1.0)
    assert without.ap == pytest.approx(1.0)
    assert with_hit.num_positives == 1


def test_reid_precision_counts_correct_absence() -> None:
    frames = [
        ReidFrame(chosen=0, escortee=0),  # right person
        ReidFrame(chosen=1, escortee=0),  # wrong person
        ReidFrame(chosen=None, escortee=None),  # correctly absent
        ReidFrame(chosen=0, escortee=None),  # someone taken for the absent escortee
        ReidFrame(chosen=None, escortee=1),  # missed
    ]
    r = reid_precision(frames)
    assert r.precision == pytest.approx(2 / 5)
    assert (r.wrong_person, r.missed, r.correct_absent) == (2, 1, 1)


def test_action_precision_per_class() -> None:
    truth = [0, 0, 0, 1, 1, 2]
    pred = [0, 0, 1, 1, 0, 2]
    r = action_precision(pred, truth)
    p = r.per_class_precision
    assert p["following"] == pytest.approx(2 / 3)
    assert p["lagging"] == pytest.approx(1 / 2)
    assert p["stopping"] == pytest.approx(1.0)
    assert r.accuracy == pytest.approx(4 / 6)
    assert r.confusion[0].tolist() == [2, 1, 0]


def test_action_precision_of_a_never_predicted_class_is_undefined() -> None:
    r = action_precision([0, 0], [0, 1])
    assert math.isnan(r.per_class_precision["stopping"])
    assert r.mean_precision == pytest.approx(0.5)  # following 1/2; lagging never predicted


def test_action_precision_rejects_out_of_range_classes() -> None:
    with pytest.raises(ValueError, match="class indices"):
        action_precision([3], [0])


def _table(rows: list[tuple[int, int, bool]], frames: int) -> PersonTable:
    """rows: (frame, identity, is_escortee); everyone fully visible and 40 % of the height."""
    m = len(rows)
    return PersonTable(
        tokens=torch.zeros(m, 2).half(),
        colour=torch.zeros(m, 2).half(),
        boxes=torch.tensor([[0.1, 0.1, 0.3, 0.5]] * m),
        frame=torch.tensor([r[0] for r in rows]),
        identity=torch.tensor([r[1] for r in rows]),
        is_escortee=torch.tensor([r[2] for r in rows]),
        visible_fraction=torch.ones(m),
        sequence=torch.zeros(frames, dtype=torch.long),
        time_index=torch.arange(frames),
        action=torch.zeros(frames, dtype=torch.long),
        gap_m=torch.ones(frames),
    )


def test_reid_scores_enrol_on_the_first_frame_then_judge_the_rest() -> None:
    escortee, other = 5, lookalike_identity(5, 0)
    table = _table(
        [
            (0, escortee, True),  # enrolment
            (1, escortee, True),
            (1, other, False),  # escortee nearest: correct
            (2, escortee, True),
            (2, other, False),  # look-alike nearer: wrong person
            (3, other, False),  # escortee gone, look-alike far: "absent" is correct
        ],
        frames=4,
    )
    emb = torch.tensor([[0.0], [0.1], [1.0], [0.9], [0.2], [3.0]])
    scores = reid_scores(emb, table)
    assert scores.escortee_seen.tolist() == [True, True, False]
    assert scores.nearest_is_escortee.tolist() == [True, False, False]
    assert scores.precision(threshold=1.5) == pytest.approx(2 / 3)
    assert scores.rank1() == pytest.approx(0.5)
    assert scores.lookalike_seen.tolist() == [True, True, True]
    # A threshold under the escortee's own distance says "absent" everywhere: 1/3.
    assert scores.precision(threshold=0.05) == pytest.approx(1 / 3)
    threshold, best = scores.best_threshold()
    assert best == pytest.approx(2 / 3)
    assert 0.1 < threshold <= 3.0  # any threshold in (0.1, 3] gets frames 1 and 3 right


def test_a_costlier_wrong_person_calibrates_a_stricter_threshold() -> None:
    import numpy as np

    from escort_robot.training.reid import ReidScores

    # 10 frames: the escortee nearest at 1.0 in 6, at 2.5 in 2 (hard views); someone
    # else nearest at 2.0 in 2 (a look-alike while the escortee is hidden).
    distance = np.array([1.0] * 6 + [2.5] * 2 + [2.0] * 2)
    is_escortee = np.array([True] * 8 + [False] * 2)
    seen = np.array([True] * 8 + [False] * 2)
    scores = ReidScores(distance, is_escortee, seen, np.zeros(10, dtype=bool))
    lenient = scores.calibrated_threshold(1.0)  # 2 misses vs 2 wrong: precision ties...
    strict = scores.calibrated_threshold(4.0)  # ...a wrong person costs 4 misses
    assert strict <= 2.0  # not above the look-alike
    assert scores.wrong_person(strict).sum() == 0 and scores.correct(strict)[:6].all()
    assert scores.wrong_person(2.6).sum() == 2
    assert scores.precision(lenient) == pytest.approx(scores.best_threshold()[1])
    with pytest.raises(ValueError, match="must be > 0"):
        scores.calibrated_threshold(0.0)
