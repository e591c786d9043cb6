"""'auto' backend and precision: what suits the CPU, never emulated bf16 by default."""

from __future__ import annotations

import logging

import pytest
import torch

from escort_robot.config_load import load_config
from escort_robot.perception import engine
from escort_robot.perception.box_features import PersonFeatureSpec
from escort_robot.perception.export import random_parts
from escort_robot.perception.pipeline import EscortPerception, PipelineConfig
from escort_robot.perception.yolos_spec import YolosSpec

torch.set_num_threads(1)

TINY = YolosSpec(hidden_size=32, num_layers=1, num_heads=2, mlp_size=64, image_size_hw=(64, 96))
FEATURES = PersonFeatureSpec(colour_bins=2, colour_samples_hw=(8, 4), token_samples_hw=(4, 2))


def test_auto_precision_is_bf16_only_with_native_bf16() -> None:
    assert engine.resolve_precision("auto", native_bf16=True) == "bf16"
    assert engine.resolve_precision("auto", native_bf16=False) == "fp32"
    assert engine.resolve_precision("fp32", native_bf16=True) == "fp32"


def test_asking_for_emulated_bf16_keeps_it_but_warns(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING, logger="escort_robot.perception"):
        assert engine.resolve_precision("bf16", native_bf16=False) == "bf16"
    assert "without native bf16" in caplog.text


def test_auto_backend_takes_the_int8_graphs_unless_the_cpu_has_amx() -> None:
    both = ("frame_int8", "action_int8")
    assert engine.resolve_backend("auto", both, amx=False) == "onnx-int8"
    assert engine.resolve_backend("auto", both, amx=True) == "torch"
    assert engine.resolve_backend("auto", ("frame_int8",), amx=False) == "torch"
    assert engine.resolve_backend("onnx", both, amx=True) == "onnx"
    with pytest.raises(ValueError, match="backend 'tensorrt'"):
        engine.resolve_backend("tensorrt", both)


def test_native_bf16_without_amx_still_runs_the_int8_graphs(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """AVX512-BF16 alone (an AMD EPYC): torch bf16 took 29 ms a frame, the int8 graphs 12."""
    monkeypatch.setattr(engine, "cpu_has_native_bf16", lambda: True)
    monkeypatch.setattr(engine, "cpu_has_amx", lambda: False)
    assert engine.resolve_backend("auto", ("frame_int8", "action_int8")) == "onnx-int8"
    assert engine.resolve_precision("auto") == "bf16"  # for training and the torch backend


def test_the_pipeline_records_what_auto_became(monkeypatch: pytest.MonkeyPatch) -> None:
    parts = random_parts(TINY, features=FEATURES, window=8, seed=0)  # no ONNX graphs
    for native, precision in ((False, "fp32"), (True, "bf16")):
        monkeypatch.setattr(engine, "cpu_has_native_bf16", lambda n=native: n)
        perception = EscortPerception(parts, PipelineConfig(backend="auto", precision="auto"))
        assert (perception.config.backend, perception.config.precision) == ("torch", precision)


def test_the_configuration_defaults_to_auto_and_rejects_other_engines() -> None:
    cfg = load_config()
    assert (cfg.perception.backend, cfg.perception.precision) == ("auto", "auto")
    with pytest.raises(Exception, match=r"perception\.backend"):
        load_config(overrides={"perception": {"backend": "tensorrt"}})
