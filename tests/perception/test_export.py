"""ONNX export: ORT matches torch, the pipeline runs on ONNX and int8, the folder loads."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from escort_robot.cli import UsageError
from escort_robot.commands import export as export_command
from escort_robot.perception.box_features import PersonFeatureSpec
from escort_robot.perception.export import (
    random_parts,
    read_model_dir,
    write_model_dir,
)
from escort_robot.perception.onnx_backend import (
    PARITY_ATOL,
    FrameGraph,
    OnnxFrameNet,
    export_model_dir,
    export_onnx,
)
from escort_robot.perception.pipeline import EscortPerception, PipelineConfig
from escort_robot.perception.yolos import normalise_pixels
from escort_robot.perception.yolos_spec import YolosSpec

torch.set_num_threads(1)

TINY = YolosSpec(hidden_size=32, num_layers=2, num_heads=2, mlp_size=64, image_size_hw=(64, 96))
FEATURES = PersonFeatureSpec(colour_bins=2, colour_samples_hw=(8, 4), token_samples_hw=(4, 2))
# Not the backbone's native 64x96: the export must bake the interpolated embeddings.
INPUT_HW = (96, 128)


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, object]]:
    parts = random_parts(TINY, input_size_hw=INPUT_HW, features=FEATURES, window=8, seed=3)
    out = tmp_path_factory.mktemp("exported")
    report = export_model_dir(None, out, int8=True, parts=parts)
    return out, report


def test_export_writes_a_folder_that_loads_with_every_backend(
    exported: tuple[Path, dict[str, object]],
) -> None:
    folder, report = exported
    for name in ("frame.onnx", "action.onnx", "frame.int8.onnx", "action.int8.onnx"):
        assert (folder / name).is_file()
    parts = read_model_dir(folder)
    assert set(parts.onnx) == {"frame", "action", "frame_int8", "action_int8"}
    assert parts.input_hw() == INPUT_HW
    parity = report["parity_fp32"]
    assert isinstance(parity, dict)
    for name, diff in parity.items():
        assert diff <= PARITY_ATOL[name], name


def test_int8_graph_quantises_the_matrix_products_and_keeps_convolutions_fp32(
    exported: tuple[Path, dict[str, object]],
) -> None:
    # ConvInteger is the slow int8 kernel on CPU; the transformer's products are the win.
    import onnx

    folder, _ = exported
    ops = {node.op_type for node in onnx.load(str(folder / "frame.int8.onnx")).graph.node}
    assert "ConvInteger" not in ops
    assert "Conv" in ops
    assert ops & {"MatMulInteger", "DynamicQuantizeMatMul"}


def test_onnx_frame_outputs_match_torch_within_tolerance(
    exported: tuple[Path, dict[str, object]],
) -> None:
    folder, _ = exported
    parts = read_model_dir(folder)
    assert parts.dense_head is not None
    pixels = torch.rand(1, 3, *INPUT_HW, generator=torch.Generator().manual_seed(11))
    with torch.no_grad():
        out = parts.backbone(normalise_pixels(pixels))  # interpolates on the fly
        dense = parts.dense_head(out.patch_tokens)
    spec = parts.backbone.spec
    net = OnnxFrameNet(parts.onnx["frame"], spec.patch_size, 0, INPUT_HW, threads=1)
    got, heat, ltrb = net(pixels)
    assert heat is not None and ltrb is not None
    assert got.patch_tokens.shape == out.patch_tokens.shape
    tol = PARITY_ATOL
    assert (got.patch_tokens - out.patch_tokens).abs().max() <= tol["patch_tokens"]
    assert (heat - dense.heat_logits.sigmoid()).abs().max() <= tol["heat_prob"]
    assert (ltrb - dense.ltrb_cells).abs().max() <= tol["ltrb_cells"]


def test_pipeline_on_onnx_matches_torch_and_int8_stays_close(
    exported: tuple[Path, dict[str, object]],
) -> None:
    folder, report = exported
    image = np.random.default_rng(0).integers(0, 256, size=(192, 256, 3), dtype=np.uint8)
    results = {}
    for backend in ("torch", "onnx", "onnx-int8"):
        # fp32: parity with the fp32 graphs on any CPU ("auto" is bf16 where it is native).
        config = PipelineConfig(
            backend=backend, precision="fp32", min_person_score=0.0, max_people=3, threads=1
        )
        perception = EscortPerception.load(folder, config)
        assert perception.enrol(image)
        observations = [perception.process(image, i / 30, i) for i in range(8)]
        results[backend] = observations
    for a, b in zip(results["torch"], results["onnx"], strict=True):
        assert len(a.people) == len(b.people)
        for pa, pb in zip(a.people, b.people, strict=True):
            assert abs(pa.box.x1_px - pb.box.x1_px) < 0.05
            assert abs(pa.score - pb.score) < 1e-4
        assert (a.subject is None) == (b.subject is None)
        if a.action_probs is not None:
            assert b.action_probs is not None
            assert np.allclose(a.action_probs, b.action_probs, atol=1e-4)
    last = results["onnx-int8"][-1]
    assert last.action_probs is not None and sum(last.action_probs) == pytest.approx(1.0)
    delta = report["delta_int8"]
    assert isinstance(delta, dict) and all(np.isfinite(v) for v in delta.values())


def test_detection_token_graph_exports_and_matches(tmp_path: Path) -> None:
    spec = YolosSpec(
        hidden_size=32,
        num_layers=1,
        num_heads=2,
        mlp_size=64,
        image_size_hw=(64, 96),
        num_detection_tokens=4,
        num_labels=2,
        person_class_index=1,
        use_mid_position_embeddings=True,
    )
    parts = random_parts(spec, dense=False, window=8)
    graph = FrameGraph(parts.backbone, None, (64, 96)).eval()
    assert graph.output_names() == ["patch_tokens", "det_logits", "det_boxes", "det_tokens"]
    pixels = torch.rand(1, 3, 64, 96)
    with torch.no_grad():
        ref = parts.backbone(normalise_pixels(pixels))
        tokens, logits, boxes, det = graph(pixels)
    assert torch.allclose(tokens, ref.patch_tokens, atol=1e-5)
    assert torch.allclose(logits, ref.logits, atol=1e-5)
    assert torch.allclose(boxes, ref.pred_boxes, atol=1e-5)
    assert torch.allclose(det, ref.det_tokens, atol=1e-5)
    report = export_onnx(parts, tmp_path)
    parity = report["parity_fp32"]
    assert set(parity) >= {"det_logits", "det_boxes", "det_tokens", "logits"}
    for name, diff in parity.items():
        assert diff <= PARITY_ATOL[name], name


def _export_args(**values: object) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    export_command.register(parser.add_subparsers())
    args = parser.parse_args(["export", "--out", "OUT"])
    for key, value in values.items():
        setattr(args, key, value)
    return args


def test_export_command_assembles_three_training_runs(tmp_path: Path) -> None:
    parts = random_parts(TINY, features=FEATURES, window=8, seed=5)
    runs = {}
    for name in ("detector", "reid", "action"):
        runs[name] = tmp_path / name
        write_model_dir(runs[name] / "best", parts)  # a run folder holds best/<part> files
    out = tmp_path / "model"
    args = _export_args(out=out, no_int8=True, **runs)
    assert args.func(args) == 0
    report = json.loads((out / "export.json").read_text())
    assert report["parity_fp32"]["heat_prob"] <= PARITY_ATOL["heat_prob"]
    perception = EscortPerception.load(out, PipelineConfig(backend="onnx", threads=1))
    assert perception.input_size_hw == TINY.image_size_hw
    # Runs name no real-image detector: the model gets the shipped model's choice.
    spec = json.loads((out / "model.json").read_text())["real_detector"]
    assert (spec["name"], spec["fallback"]) == ("nanodet-coco", "ssdlite-person")


def test_export_command_refuses_mixed_or_missing_sources(tmp_path: Path) -> None:
    with pytest.raises(UsageError, match="not both"):
        args = _export_args(model=tmp_path, detector=tmp_path)
        args.func(args)
    with pytest.raises(UsageError, match="all of"):
        args = _export_args(detector=tmp_path)
        args.func(args)
    with pytest.raises(UsageError, match=r"no backbone\.safetensors here"):
        args = _export_args(detector=tmp_path, reid=tmp_path, action=tmp_path, out=tmp_path / "o")
        args.func(args)


def test_export_sets_the_decoding_and_changes_no_weight(tmp_path: Path) -> None:
    source = tmp_path / "source"
    write_model_dir(source, random_parts(TINY, features=FEATURES, window=8, seed=5))
    out = tmp_path / "model"
    args = _export_args(model=source, out=out, no_int8=True, nms_iou=0.6, person_score=0.4)
    assert args.func(args) == 0
    saved = json.loads((out / "dense_head.json").read_text())
    assert (saved["spec"]["nms_iou"], saved["spec"]["person_score"]) == (0.6, 0.4)
    perception = EscortPerception.load(out, PipelineConfig(backend="torch", threads=1))
    assert perception.person_score == 0.4  # the model's, where the configuration is silent
    chosen = EscortPerception.load(out, PipelineConfig(min_person_score=0.2, threads=1))
    assert chosen.person_score == 0.2
    before, after = read_model_dir(source), read_model_dir(out)
    assert before.dense_head is not None and after.dense_head is not None
    assert before.dense_head.spec.nms_iou == 0.0  # the source folder is untouched
    assert after.dense_head.spec.nms_iou == 0.6
    for (name, a), (_, b) in zip(
        before.dense_head.state_dict().items(), after.dense_head.state_dict().items(), strict=True
    ):
        assert torch.equal(a, b), name
    with pytest.raises(UsageError, match="nms_iou"):
        args = _export_args(model=source, out=tmp_path / "bad", no_int8=True, nms_iou=1.5)
        args.func(args)
    with pytest.raises(UsageError, match="person_score"):
        args = _export_args(model=source, out=tmp_path / "bad2", no_int8=True, person_score=0)
        args.func(args)


def test_export_carries_the_box_calibration_of_the_same_weights(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    from escort_robot.tracking.calibration import CALIBRATION_FILE, read_box_calibration

    source = tmp_path / "source"
    write_model_dir(source, random_parts(TINY, features=FEATURES, window=8, seed=5))
    shipped = Path(__file__).parents[2] / "escort_robot" / "models" / "default" / CALIBRATION_FILE
    (source / CALIBRATION_FILE).write_bytes(shipped.read_bytes())
    out = tmp_path / "model"
    args = _export_args(model=source, out=out, no_int8=True, nms_iou=0.5)
    assert args.func(args) == 0
    assert read_box_calibration(out) == read_box_calibration(source)  # the tracker ranges alike
    assert json.loads((out / "export.json").read_text())["box_calibration"] == CALIBRATION_FILE
    # new weights from training runs draw new boxes: none carried, and the fix is named
    runs = {name: source for name in ("detector", "reid", "action")}
    fresh = tmp_path / "fresh"
    with caplog.at_level("WARNING"):
        args = _export_args(out=fresh, no_int8=True, **runs)
        assert args.func(args) == 0
    assert not (fresh / CALIBRATION_FILE).exists()
    assert "models calibrate-boxes" in caplog.text
