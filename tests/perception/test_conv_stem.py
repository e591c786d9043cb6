"""The convolutional stem beside the patch projection, and the dense head's stride-8 input."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from escort_robot.perception.dense_head import DenseHeadSpec, DensePersonHead
from escort_robot.perception.export import (
    random_parts,
    read_model_dir,
    write_model_dir,
)
from escort_robot.perception.onnx_backend import PARITY_ATOL, OnnxFrameNet, export_model_dir
from escort_robot.perception.yolos import YolosBackbone, normalise_pixels
from escort_robot.perception.yolos_spec import YolosSpec
from escort_robot.training.detector import (
    DetectorConfig,
    PersonDetector,
    build_detector,
    load_detector,
)

torch.set_num_threads(1)

TINY = YolosSpec(hidden_size=32, num_layers=2, num_heads=2, mlp_size=64, image_size_hw=(64, 96))


def _pixels(h: int, w: int, seed: int = 0) -> torch.Tensor:
    return torch.rand(2, 3, h, w, generator=torch.Generator().manual_seed(seed))


def test_the_stem_hands_the_dense_head_a_stride_8_map_at_any_input_size() -> None:
    spec = YolosSpec(**{**TINY.to_dict(), "image_size_hw": (64, 96), "conv_stem_width": 4})
    backbone = YolosBackbone.from_config(spec, seed=1).eval()
    head = DensePersonHead(DenseHeadSpec(in_size=32, channels=8, fine_channels=16)).eval()
    for h, w in ((64, 96), (72, 100)):  # 72x100 is no multiple of 16: the projection floors
        with torch.no_grad():
            out = backbone(normalise_pixels(_pixels(h, w)))
            dense = head(out.patch_tokens, out.fine_features)
        gh, gw = h // 16, w // 16
        assert out.patch_tokens.shape == (2, gh, gw, 32)
        assert out.fine_features is not None
        assert out.fine_features.shape == (2, 16, 2 * gh, 2 * gw)
        assert dense.heat_logits.shape == (2, 1, 2 * gh, 2 * gw)


def test_a_stemless_backbone_gives_no_fine_map_and_published_shapes_are_unchanged() -> None:
    backbone = YolosBackbone.from_config(TINY, seed=0).eval()
    with torch.no_grad():
        out = backbone(normalise_pixels(_pixels(64, 96)))
    assert out.fine_features is None
    assert not any("conv_stem" in k for k in backbone.state_dict())
    assert YolosSpec.yolos_tiny().conv_stem_width == 0


def test_adding_a_stem_to_a_trained_detector_keeps_its_outputs_until_it_trains(
    tmp_path: Path,
) -> None:
    torch.manual_seed(0)
    old_backbone = YolosBackbone.from_config(TINY, seed=2)
    old_head = DensePersonHead(DenseHeadSpec(in_size=32, channels=8))
    # Give the head non-trivial weights everywhere (a trained one has them).
    for p in old_head.parameters():
        torch.nn.init.normal_(p, std=0.1)
    old = PersonDetector(old_backbone, old_head).eval()
    folder = tmp_path / "best"
    folder.mkdir()
    old_backbone.save(folder / "backbone.safetensors")
    from escort_robot.training.detector import save_dense_head

    save_dense_head(folder / "dense_head.safetensors", old_head)
    config = DetectorConfig(
        size_hw=(64, 96), hidden_size=32, num_layers=2, num_heads=2, mlp_size=64,
        head_channels=8, stem_width=4, init=str(folder),
    )  # fmt: skip
    new = build_detector(config).eval()
    assert new.backbone.spec.conv_stem_width == 4
    assert new.head.spec.fine_channels == 16
    x = _pixels(64, 96, seed=5)
    with torch.no_grad():
        a, da = old(x)
        b, db = new(x)
    assert torch.equal(a.patch_tokens, b.patch_tokens)
    assert torch.allclose(da.heat_logits, db.heat_logits, atol=1e-5)
    assert torch.allclose(da.ltrb_cells, db.ltrb_cells, atol=1e-5)
    # ... and the stem does learn: its output layer gets a gradient.
    new.train()
    _, dense = new(x)
    dense.heat_logits.sum().backward()
    stem = new.backbone.vit.embeddings.conv_stem
    assert stem is not None and stem.to_tokens.weight.grad is not None
    assert float(stem.to_tokens.weight.grad.abs().sum()) > 0
    # A stem of another width on a stem backbone is refused, naming both widths.
    out = tmp_path / "stem4"
    out.mkdir()
    new.backbone.save(out / "backbone.safetensors")
    save_dense_head(out / "dense_head.safetensors", new.head)
    reloaded = load_detector(out)
    assert reloaded.backbone.spec.conv_stem_width == 4
    with pytest.raises(Exception, match=r"width 4.*asks for 8"):
        build_detector(DetectorConfig(**{**config.__dict__, "stem_width": 8, "init": str(out)}))


def test_a_head_built_for_the_stem_map_refuses_to_run_without_it() -> None:
    head = DensePersonHead(DenseHeadSpec(in_size=32, channels=8, fine_channels=16))
    with pytest.raises(ValueError, match="16-channel stem map, got none"):
        head(torch.zeros(1, 4, 6, 32))
    with pytest.raises(ValueError, match="must be >= 0"):
        DenseHeadSpec(fine_channels=-1)
    with pytest.raises(ValueError, match="8 px cells"):
        DenseHeadSpec(fine_channels=16, upsample=1)
    with pytest.raises(ValueError, match="conv_stem_width"):
        YolosSpec(patch_size=8, conv_stem_width=16)


def test_a_stem_model_folder_round_trips_and_exports_to_onnx(tmp_path: Path) -> None:
    spec = YolosSpec(**{**TINY.to_dict(), "conv_stem_width": 4})
    parts = random_parts(spec, input_size_hw=(96, 128), window=8, seed=4)
    assert parts.dense_head is not None and parts.dense_head.spec.fine_channels == 16
    write_model_dir(tmp_path / "torch", parts)
    again = read_model_dir(tmp_path / "torch")
    assert again.backbone.spec.conv_stem_width == 4
    report = export_model_dir(None, tmp_path / "onnx", int8=False, parts=parts)
    parity = report["parity_fp32"]
    assert isinstance(parity, dict)
    for name, diff in parity.items():
        assert diff <= PARITY_ATOL[name], name
    pixels = torch.rand(1, 3, 96, 128, generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        out = parts.backbone(normalise_pixels(pixels))
        dense = parts.dense_head(out.patch_tokens, out.fine_features)
    exported = read_model_dir(tmp_path / "onnx")
    net = OnnxFrameNet(exported.onnx["frame"], 16, 0, (96, 128), threads=1)
    _, heat, _ = net(pixels)
    assert heat is not None
    assert (heat - dense.heat_logits.sigmoid()).abs().max() <= PARITY_ATOL["heat_prob"]
