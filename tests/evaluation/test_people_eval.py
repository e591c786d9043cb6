"""`eval` on pseudo-labelled footage: recall and false boxes as the robot runs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from escort_robot.cli import main
from escort_robot.evaluation.people import match_frame
from escort_robot.training.pseudo_label import LabelConfig, label_footage


def test_hits_false_boxes_and_ignored_people() -> None:
    sure = torch.tensor([[0.0, 0.0, 10.0, 20.0], [50.0, 0.0, 60.0, 20.0]])
    doubtful = torch.tensor([[100.0, 0.0, 110.0, 20.0]])
    boxes = torch.tensor(
        [
            [0.0, 0.0, 10.0, 21.0],  # on the first person
            [0.0, 1.0, 10.0, 20.0],  # a second box on them: false
            [101.0, 0.0, 110.0, 20.0],  # on the doubtful one: neither
            [200.0, 0.0, 210.0, 20.0],  # on nobody: false
        ]
    )
    assert match_frame(boxes, torch.tensor([0.9, 0.8, 0.7, 0.6]), sure, doubtful) == (1, 2)
    assert match_frame(torch.zeros(0, 4), torch.zeros(0), sure, doubtful) == (0, 0)


def _dataset(root: Path) -> Path:
    rng = np.random.default_rng(0)
    frames = [(k, k / 10, rng.integers(0, 256, (120, 160, 3), dtype=np.uint8)) for k in range(4)]

    def teacher(image):  # one sure person on the left
        return torch.tensor([[0.1, 0.1, 0.3, 0.9]]), torch.tensor([0.95])

    label_footage(frames, {"t": teacher}, root, 10.0, LabelConfig(split="test"))
    return root


def test_eval_on_labelled_footage_reports_recall_and_false_boxes(tmp_path, fake_store) -> None:
    data = _dataset(tmp_path / "ds")
    args = [
        "eval",
        "--data",
        str(data),
        "--model",
        "escort_robot/models/default",
        "--min-person-score",
        "0.99",
    ]  # the dense head's own boxes stay out
    # the robot's detector finds the labelled person (y1 x1 y2 x2): recall 1, no false box
    fake_store([[0.1, 0.1, 0.9, 0.3]], [0.995])
    assert main([*args, "--json", str(tmp_path / "a.json")]) == 0
    people = json.loads((tmp_path / "a.json").read_text())["table"]["people"]
    assert people["frames"] == 4 and people["sure_people"] == 4
    assert people["recall"] == 1.0 and people["false_boxes_per_frame"] == 0.0
    # it boxes the right half instead: recall 0, one false box a frame
    fake_store([[0.1, 0.6, 0.9, 0.8]], [0.995])
    assert main([*args, "--json", str(tmp_path / "b.json")]) == 0
    people = json.loads((tmp_path / "b.json").read_text())["table"]["people"]
    assert people["recall"] == 0.0 and people["false_boxes_per_frame"] == 1.0


def test_as_the_robot_runs_takes_every_frame_in_order_and_says_so(
    tmp_path, fake_store, capsys
) -> None:
    data = _dataset(tmp_path / "ds")
    args = ["eval", "--data", str(data), "--model", "escort_robot/models/default"]
    args += ["--min-person-score", "0.99", "--as-robot"]
    fake_store([[0.1, 0.1, 0.9, 0.3]], [0.995])
    assert main([*args, "--json", str(tmp_path / "a.json")]) == 0
    people = json.loads((tmp_path / "a.json").read_text())["table"]["people"]
    assert people["recall"] == 1.0 and people["false_boxes_per_frame"] == 0.0
    assert people["schedule"].startswith("as the robot runs: every 2 frame(s), pipelined")
    # frames skipped are not the robot's stream: refused in one line
    assert main([*args, "--every", "2", "--json", str(tmp_path / "b.json")]) == 2
    assert "--as-robot takes every frame in order" in capsys.readouterr().err


def test_each_sequence_starts_afresh(tmp_path) -> None:
    from escort_robot.evaluation.people import evaluate_people

    rng = np.random.default_rng(0)
    frames = [(k, k / 10, rng.integers(0, 256, (120, 160, 3), dtype=np.uint8)) for k in range(6)]

    def teacher(image):
        return torch.tensor([[0.1, 0.1, 0.3, 0.9]]), torch.tensor([0.95])

    label_footage(
        frames, {"t": teacher}, tmp_path, 10.0, LabelConfig(split="test", sequence_frames=3)
    )
    calls: list[str] = []

    def detect(image):
        calls.append("frame")
        return torch.zeros(0, 4), torch.zeros(0)

    evaluate_people(detect, 0.5, tmp_path, "test", start_sequence=lambda: calls.append("start"))
    assert calls == ["start", "frame", "frame", "frame"] * 2


def test_eval_runs_on_the_configurations_threads_unless_told(tmp_path) -> None:
    """ORT's own pool beside SSDLite's thread oversubscribed two cores (168 against 66 ms a
    frame under load): eval takes the robot's perception.threads, as the robot runs."""
    import argparse

    from escort_robot.commands.eval import _pipeline_config

    def args(threads, venue=None) -> argparse.Namespace:
        return argparse.Namespace(
            backend="auto",
            precision="auto",
            threads=threads,
            reid_threshold=None,
            min_person_score=None,
            venue=venue,
        )

    assert _pipeline_config(args(None)).threads == 1  # config/defaults.yaml
    assert _pipeline_config(args(3)).threads == 3
    venue = tmp_path / "v.yaml"
    venue.write_text("perception:\n  threads: 2\n")
    assert _pipeline_config(args(None, venue)).threads == 2
    assert _pipeline_config(args(4, venue)).threads == 4


def test_review_draws_how_each_box_counted_and_lists_the_false_ones(tmp_path) -> None:
    """A team looks at the frames to tell a false box from a person the labels lack."""
    import cv2

    from escort_robot.evaluation.people import evaluate_people
    from escort_robot.viz.overlay import REVIEW_BGR

    data = _dataset(tmp_path / "ds")  # 4 frames of 160x120, one sure person on the left
    found = [16.0, 12.0, 48.0, 108.0]  # on the person
    false = [100.0, 20.0, 140.0, 100.0]  # on nobody

    def detect(image):
        return torch.tensor([found, false]), torch.tensor([0.9, 0.8])

    review = tmp_path / "review"
    result = evaluate_people(detect, 0.5, data, "test", review=review, review_every=2)
    assert result["false_boxes_per_frame"] == 1.0
    listed = json.loads((review / "review.json").read_text())
    assert [f["frame"] for f in listed["frames"]] == [0, 2]  # every 2nd frame
    first = listed["frames"][0]
    assert first["hits"] == 1 and first["missed_people"] == []
    assert first["false_boxes"] == [[*false, 0.8]]
    picture = cv2.imread(str(review / first["image"]))
    assert picture.shape == (120, 160, 3)
    # each box's left edge, halfway down, in its colour: red false, green found
    assert tuple(picture[60, 100]) == REVIEW_BGR["false"]
    assert tuple(picture[60, 16]) == REVIEW_BGR["hit"]


def test_review_of_a_missed_person_and_bad_review_flags(tmp_path, capsys) -> None:
    import cv2

    from escort_robot.evaluation.people import evaluate_people
    from escort_robot.viz.overlay import REVIEW_BGR

    data = _dataset(tmp_path / "ds")
    review = tmp_path / "review"
    evaluate_people(
        lambda image: (torch.zeros(0, 4), torch.zeros(0)), 0.5, data, "test", review=review
    )
    listed = json.loads((review / "review.json").read_text())
    (frame,) = listed["frames"]  # every 25th: the first of 4
    assert frame["false_boxes"] == [] and len(frame["missed_people"]) == 1
    x1, y1, _, y2 = (round(v) for v in frame["missed_people"][0])
    picture = cv2.imread(str(review / frame["image"]))
    assert tuple(picture[(y1 + y2) // 2, x1]) == REVIEW_BGR["missed"]
    args = ["eval", "--data", str(data), "--model", "escort_robot/models/default"]
    assert main([*args, "--review-every", "0", "--json", str(tmp_path / "a.json")]) == 2
    assert "--review-every 0" in capsys.readouterr().err
