"""The trained default model that ships in the package: loads, is documented, and finds
and keeps its escortee in a freshly rendered test-split sequence."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from escort_robot.perception.pipeline import EscortPerception, PipelineConfig
from escort_robot.shipped import SHIPPED_MODEL_DIR, shipped_model
from escort_robot.types import BoxPx
from escort_robot.world.camera import PinholeCamera
from escort_robot.world.identity import IDENTITY_SPLITS
from escort_robot.world.sequences import random_spec, run_sequence


def _iou(a: BoxPx, b: BoxPx) -> float:
    ix = max(0.0, min(a.x2_px, b.x2_px) - max(a.x1_px, b.x1_px))
    iy = max(0.0, min(a.y2_px, b.y2_px) - max(a.y1_px, b.y1_px))
    inter = ix * iy
    return inter / (a.width_px * a.height_px + b.width_px * b.height_px - inter)


def test_the_model_ships_with_its_card_and_stays_small() -> None:
    folder = shipped_model()
    assert folder == SHIPPED_MODEL_DIR, "escort_robot/models/default/model.json is missing"
    card = (folder / "MODEL_CARD.md").read_text()
    for needed in ("escort-robot train detector", "escort-robot train reid", "seed", "AP50"):
        assert needed in card
    size_mb = sum(f.stat().st_size for f in folder.iterdir()) / 1e6
    assert size_mb < 40.0


def test_the_shipped_model_keeps_its_escortee_in_an_unseen_sequence() -> None:
    torch.set_num_threads(1)
    folder = shipped_model()
    assert folder is not None
    perception = EscortPerception.load(folder, PipelineConfig(precision="bf16"))
    lo, hi = IDENTITY_SPLITS["test"]  # escortees the model never saw in training
    rng = np.random.default_rng(7)
    spec = random_spec(rng, int(rng.integers(lo, hi)), (lo, hi), frames=150)
    camera = PinholeCamera().scaled(640, 360)
    hits = seen = 0
    probs = None
    for frame in run_sequence(spec, camera):
        e = frame.labels.escortee
        box = e.box if e is not None else None
        if not perception.enrolled:
            if box is not None and e is not None and e.visible_fraction > 0.5:
                assert perception.enrol(frame.image, box)
            continue
        obs = perception.process(
            frame.image, frame.index / 30.0, frame.index, ego_speed_mps=frame.robot_speed_mps
        )
        probs = obs.action_probs or probs
        if box is not None and e is not None and e.visible_fraction > 0.5:
            seen += 1
            hits += obs.subject is not None and _iou(obs.subject.box, box) >= 0.5
    print(f"escortee chosen in {hits} of {seen} frames")
    assert perception.enrolled and seen >= 30
    assert hits / seen >= 0.8
    assert probs is not None and sum(probs) == pytest.approx(1.0, abs=1e-4)
