"""A shallower detector started from a deeper one (``train detector --init ... --depth N``)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from escort_robot.perception.checkpoint import CheckpointError
from escort_robot.perception.dense_head import DenseHeadSpec, DensePersonHead
from escort_robot.perception.yolos import YolosBackbone, normalise_pixels
from escort_robot.perception.yolos_spec import YolosSpec
from escort_robot.training.detector import DetectorConfig, build_detector, save_dense_head

torch.set_num_threads(1)

DEEP = YolosSpec(
    hidden_size=32,
    num_layers=4,
    num_heads=2,
    mlp_size=64,
    image_size_hw=(64, 96),
    use_mid_position_embeddings=True,
)


def _first_layers(backbone: YolosBackbone, pixels: torch.Tensor, n: int) -> torch.Tensor:
    """The deep backbone's hidden states after its first ``n`` layers, final norm applied."""
    captured: list[torch.Tensor] = []
    layers = backbone.vit.encoder.layer
    handle = layers[n - 1].register_forward_hook(lambda _m, _i, out: captured.append(out))
    with torch.no_grad():
        backbone(normalise_pixels(pixels))
    handle.remove()
    return backbone.vit.layernorm(captured[0])


def test_a_shallower_copy_computes_what_the_first_layers_of_the_deep_one_did() -> None:
    deep = YolosBackbone.from_config(DEEP, seed=3).eval()
    with torch.no_grad():  # mid-layer embeddings are zero at init: make them count
        deep.vit.encoder.mid_position_embeddings.normal_(std=0.1)
    shallow = deep.with_depth(2).eval()
    assert shallow.spec.num_layers == 2
    assert len(shallow.vit.encoder.layer) == 2
    assert shallow.vit.encoder.mid_position_embeddings.shape[0] == 1
    pixels = torch.rand(1, 3, 64, 96, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        tokens = shallow(normalise_pixels(pixels)).patch_tokens
    n_patch = tokens.shape[1] * tokens.shape[2]
    expected = _first_layers(deep, pixels, 2)[:, 1 : 1 + n_patch]
    torch.testing.assert_close(tokens.reshape(expected.shape), expected, atol=1e-5, rtol=1e-5)
    # The deep backbone is untouched.
    assert deep.spec.num_layers == 4 and len(deep.vit.encoder.layer) == 4


@pytest.mark.parametrize("layers", [0, 5])
def test_a_depth_the_backbone_cannot_give_is_refused(layers: int) -> None:
    deep = YolosBackbone.from_config(DEEP, seed=3)
    with pytest.raises(ValueError, match=f"cannot keep {layers} of the backbone's 4"):
        deep.with_depth(layers)


def test_training_from_a_deeper_detector_keeps_its_first_layers_and_its_head(
    tmp_path: Path,
) -> None:
    deep = YolosBackbone.from_config(DEEP, seed=4)
    head = DensePersonHead(DenseHeadSpec(in_size=32, channels=8))
    deep.save(tmp_path / "backbone.safetensors")
    save_dense_head(tmp_path / "dense_head.safetensors", head)
    config = DetectorConfig(size_hw=(64, 96), head_channels=8, init=str(tmp_path), keep_layers=3)
    model = build_detector(config)
    assert model.backbone.spec.num_layers == 3
    kept = model.backbone.state_dict()
    for key, value in deep.state_dict().items():
        if key.startswith("vit.encoder.layer.3."):
            assert key not in kept
        elif key != "vit.encoder.mid_position_embeddings":
            torch.testing.assert_close(kept[key], value)
    for key, value in head.state_dict().items():
        torch.testing.assert_close(model.head.state_dict()[key], value)
    deeper = DetectorConfig(size_hw=(64, 96), head_channels=8, init=str(tmp_path), keep_layers=6)
    with pytest.raises(CheckpointError, match="has 4 encoder layers, the run asks for 6"):
        build_detector(deeper)
