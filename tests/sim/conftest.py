"""Shared by the closed-loop tests with the network: a tiny untrained model folder and a
short escort to run it on."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from escort_robot.perception import YolosSpec
from escort_robot.perception.export import random_parts, write_model_dir

SHORT_ESCORT = """
venue: mall
world: {kind: mall, seed: 1, route_length_m: 10}
escortee:
  identity: 910001
  script:
    - {kind: follow, duration_s: 30}
crowd: {count: 2, lookalikes: 0, seed: 1}
duration_s: 4
seed: 1
"""


@pytest.fixture(scope="session")
def untrained_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A model folder with random weights at a tiny shape (one layer, 96x160 input)."""
    torch.set_num_threads(1)
    torch.manual_seed(0)
    spec = YolosSpec(
        hidden_size=32,
        num_layers=1,
        num_heads=2,
        mlp_size=64,
        num_detection_tokens=0,
        image_size_hw=(96, 160),
    )
    folder = tmp_path_factory.mktemp("model")
    write_model_dir(folder, random_parts(spec, window=60))  # the configured w
    return folder


@pytest.fixture
def short_escort(tmp_path: Path) -> Path:
    """A 4 s follow on a 10 m route with two passers-by: too short to arrive."""
    path = tmp_path / "short.yaml"
    path.write_text(SHORT_ESCORT)
    return path
