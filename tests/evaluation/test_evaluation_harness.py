"""The harness and `escort-robot eval` on three tiny rendered sequences, random weights."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest
import torch

from escort_robot.cli import UsageError
from escort_robot.commands import eval as eval_command
from escort_robot.evaluation import EvalConfig, evaluate, inference_time_s
from escort_robot.evaluation.evaluate import compare_backends
from escort_robot.evaluation.harness import (
    ENROL_MIN_VISIBLE,
    SEEN_FRACTION,
    iterate_split,
)
from escort_robot.perception.box_features import PersonFeatureSpec
from escort_robot.perception.export import random_parts, write_model_dir
from escort_robot.perception.onnx_backend import export_model_dir
from escort_robot.perception.pipeline import EscortPerception, PipelineConfig
from escort_robot.perception.yolos_spec import YolosSpec
from escort_robot.world.dataset_format import read_manifest
from escort_robot.world.dataset_writer import render_dataset

torch.set_num_threads(1)

TINY = YolosSpec(hidden_size=32, num_layers=1, num_heads=2, mlp_size=64, image_size_hw=(64, 96))
FRAMES = 36
ABSENT_FRAMES = (20, 28)  # test frames relabelled as escortee out of view
WINDOW = 8


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("escort") / "data"
    render_dataset(
        root, sequences=3, seed=5, size_wh=(192, 112), frames_per_sequence=FRAMES, progress=False
    )
    _label_escortee_absent(root, range(*ABSENT_FRAMES))
    return root


def _label_escortee_absent(root: Path, frames: range) -> None:
    """Relabel some test frames as "escortee out of view" (the pixels do not matter to
    the bookkeeping checked here; short rendered clips rarely lose the escortee)."""
    manifest = json.loads((root / "manifest.json").read_text())
    for name in manifest["splits"]["test"]:
        path = root / name / "annotations.json"
        ann = json.loads(path.read_text())
        for i in frames:
            frame = ann["frames"][i]
            for person in [frame["escortee"], *frame["people"]]:
                if person is not None and person["is_escortee"]:
                    person["box"], person["visible_fraction"] = None, 0.0
        path.write_text(json.dumps(ann))


def _perception(**config: object) -> EscortPerception:
    # Training's person tables use 4 colour bins and 32x16 samples: the GRU baseline
    # trains on them, so the tiny model keeps those.
    parts = random_parts(TINY, features=PersonFeatureSpec(), window=WINDOW, seed=1)
    return EscortPerception(parts, PipelineConfig(**config))  # type: ignore[arg-type]


def _expected_absent_fraction(root: Path) -> float:
    """ReID frames where the escortee is out of view, counted from the labels."""
    absent = total = 0
    for _, ann, _ in iterate_split(root, "test", EvalConfig()):
        enrolled = False
        for frame in ann.frames:
            e = frame.escortee
            in_image = e is not None and e.box is not None
            vis = e.visible_fraction if e is not None and in_image else 0.0
            if not enrolled:
                enrolled = vis >= ENROL_MIN_VISIBLE
                continue
            if in_image and vis < SEEN_FRACTION:
                continue  # barely visible: not scored
            total += 1
            absent += not in_image
    return absent / total


def test_every_method_is_scored_on_the_same_frames(dataset: Path, tmp_path: Path) -> None:
    result = evaluate(
        _perception(),
        dataset,
        EvalConfig(split="test", boxes="truth"),
        gru_steps=10,
        work_dir=tmp_path,
        plots_dir=tmp_path / "plots",
    )
    json.dumps(result, allow_nan=False)  # valid JSON: no NaN anywhere
    table = result["table"]
    assert set(table) == {
        "escorte",
        "escorte_gated",
        "histogram_reid",
        "box_rule_action",
        "gru_action",
    }
    assert result["sequences"] == 1 and result["frames"] == FRAMES
    reid_frames = {table[m]["reid_frames"] for m in ("escorte", "escorte_gated", "histogram_reid")}
    assert len(reid_frames) == 1 and reid_frames.pop() > 0
    joint_frames = {row["joint_frames"] for row in table.values()}
    assert len(joint_frames) == 1  # one scored frame set for every system
    for row in table.values():
        assert 0.0 <= row["joint_precision"] <= 1.0
        if row["t_a_s"] is not None:
            assert row["inference_time_s"] == pytest.approx(
                inference_time_s(row["t_r_s"], row["t_a_s"])
            )
    escorte = table["escorte"]
    assert 0.0 <= escorte["detection_ap50"] <= 1.0
    assert sum(map(sum, escorte["confusion"])) == escorte["action_windows"]
    assert (tmp_path / "plots" / "action_confusion.png").stat().st_size > 1000
    assert (tmp_path / "gru_action.safetensors").is_file()


def test_threshold_zero_scores_exactly_the_frames_without_the_escortee(dataset: Path) -> None:
    result = evaluate(
        _perception(reid_threshold=0.0),
        dataset,
        EvalConfig(split="test", boxes="truth", histogram_threshold=0.0),
    )
    expected = _expected_absent_fraction(dataset)
    assert expected > 0.2
    for method in ("escorte", "escorte_gated", "histogram_reid"):
        assert result["table"][method]["reid_precision"] == pytest.approx(expected)
        assert result["table"][method]["reid_wrong_person"] == 0
    anyone = evaluate(
        _perception(reid_threshold=1e9),
        dataset,
        EvalConfig(split="test", boxes="truth", histogram_threshold=1e9),
    )
    for method in ("escorte", "histogram_reid"):  # the gated rule may still gate people out
        row = anyone["table"][method]
        # Someone is always chosen when anyone is in view: never a miss, and an absent
        # escortee is only "found absent" in frames that show nobody at all.
        absent = ABSENT_FRAMES[1] - ABSENT_FRAMES[0]
        assert row["reid_missed"] == 0
        assert row["reid_correct_absent"] + row["reid_wrong_person"] >= absent
        assert row["reid_correct_absent"] <= absent


def _eval_args(**overrides: object) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    eval_command.register(parser.add_subparsers())
    args = parser.parse_args(["eval", "--data", "D", "--model", "M", "--json", "J"])
    for key, value in overrides.items():
        setattr(args, key, value)
    return args


def test_eval_command_writes_the_table(
    dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    model = tmp_path / "model"
    write_model_dir(model, random_parts(TINY, features=PersonFeatureSpec(), window=WINDOW))
    out = tmp_path / "out" / "eval.json"
    args = _eval_args(
        data=dataset,
        model=model,
        json_out=out,
        gru_steps=0,
        max_frames=12,
        threads=1,
        boxes="truth",
    )
    assert args.func(args) == 0
    result = json.loads(out.read_text())
    assert result["model"] == str(model)
    assert result["frames"] == 12
    # which render the figures are of (the same model scores otherwise on another)
    assert result["data_generator"] == read_manifest(dataset).generator
    assert "world " in result["data_generator"]
    assert {"escorte", "escorte_gated", "histogram_reid", "box_rule_action"} <= set(result["table"])
    assert "gru_action" not in result["table"]
    out_text = capsys.readouterr().out
    headline = json.loads(out_text[out_text.index("{") :])["table"]
    assert headline["escorte"]["reid_precision"] == result["table"]["escorte"]["reid_precision"]
    assert "inference_time_s" in headline["escorte"]


def test_eval_command_measures_a_venue_s_perception_settings(dataset: Path, tmp_path: Path) -> None:
    """A team tuning a venue evaluates the settings the robot will run with there."""
    model = tmp_path / "model"
    write_model_dir(model, random_parts(TINY, features=PersonFeatureSpec(), window=WINDOW))
    venue = tmp_path / "venue.yaml"
    venue.write_text(
        "perception:\n"
        f"  window_frames: {WINDOW}\n"
        "  gallery_size: 3\n"
        "  track_reid_factor: 0.0\n"
        "  reid_threshold: 0.8\n"
    )
    out = tmp_path / "eval.json"
    args = _eval_args(
        data=dataset, model=model, json_out=out, gru_steps=0, max_frames=12, threads=1
    )
    args.venue = str(venue)
    args.min_person_score = 0.2  # a flag overrides the venue
    assert args.func(args) == 0
    result = json.loads(out.read_text())
    pipeline = result["pipeline"]
    assert (pipeline["gallery_size"], pipeline["track_factor"]) == (3, 0.0)
    assert (pipeline["reid_threshold"], pipeline["min_person_score"]) == (0.8, 0.2)
    assert result["venue"] == str(venue)
    # Without --venue: the defaults (the robot's when no venue overrides them).
    args = _eval_args(
        data=dataset, model=model, json_out=out, gru_steps=0, max_frames=12, threads=1
    )
    assert args.func(args) == 0
    assert json.loads(out.read_text())["pipeline"]["track_factor"] == 3.0
    venue.write_text("perception:\n  track_reid_factor: -1\n")
    args.venue = str(venue)
    with pytest.raises(UsageError, match="track_reid_factor"):
        args.func(args)


def test_eval_command_rejects_bad_input_with_one_line(dataset: Path, tmp_path: Path) -> None:
    args = _eval_args(data=tmp_path, model=tmp_path, json_out=tmp_path / "e.json")
    with pytest.raises(UsageError, match=r"manifest\.json"):
        args.func(args)
    args = _eval_args(data=dataset, model=tmp_path / "nothing", json_out=tmp_path / "e.json")
    with pytest.raises(UsageError, match=r"model\.json"):
        args.func(args)


def test_int8_accuracy_delta_is_reported_per_metric(dataset: Path, tmp_path: Path) -> None:
    parts = random_parts(TINY, features=PersonFeatureSpec(), window=WINDOW, seed=2)
    export_model_dir(None, tmp_path / "model", int8=True, parts=parts)
    result = compare_backends(
        tmp_path / "model",
        dataset,
        EvalConfig(split="test", boxes="truth", max_frames=16),
        backends=("torch", "onnx", "onnx-int8"),
        threads=1,
    )
    metrics, delta = result["metrics"], result["delta_vs_torch"]
    assert set(metrics) == {"torch", "onnx", "onnx-int8"}
    assert set(delta) == {"onnx", "onnx-int8"}
    for key, value in delta["onnx"].items():  # fp32 ONNX decides as torch (a frame at most)
        assert value is None or abs(value) <= 0.1, key
    for key, value in delta["onnx-int8"].items():
        torch_value, int8_value = metrics["torch"][key], metrics["onnx-int8"][key]
        if value is not None:
            assert value == pytest.approx(int8_value - torch_value)
