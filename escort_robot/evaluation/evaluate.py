"""One call from a model folder and a dataset to the evaluation JSON (and plots)."""

from __future__ import annotations

import hashlib
import logging
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch

from escort_robot.evaluation.baselines import (
    GruActionHead,
    GruActionSpec,
    GruTrainConfig,
    load_gru_action,
    save_gru_action,
    train_gru_action,
)
from escort_robot.evaluation.harness import EvalConfig, run_split
from escort_robot.evaluation.plots import plot_confusions
from escort_robot.evaluation.summary import ACTION_METHODS, summarise
from escort_robot.perception.export import ModelParts
from escort_robot.perception.pipeline import EscortPerception
from escort_robot.tracking.calibration import BoxCalibration, read_box_calibration
from escort_robot.world.dataset_format import read_manifest

log = logging.getLogger(__name__)

PAPER_WINDOW = 60  # w of the paper's inference-time equation: 2 s ...
PAPER_FPS = 30.0  # ... at 30 fps
GRU_SEQUENCES = 20  # training sequences the GRU baseline learns from (2 min of vectors)


def backbone_fingerprint(parts: ModelParts) -> str:
    """A short hash of the backbone's weights: the key of cached person vectors."""
    digest = hashlib.sha256()
    for name, tensor in parts.backbone.state_dict().items():
        digest.update(name.encode())
        digest.update(tensor.detach().float().contiguous().numpy().tobytes())
    return digest.hexdigest()[:16]


def prepare_gru(
    parts: ModelParts,
    data_root: Path,
    steps: int,
    cache_dir: Path,
    show_progress: bool = False,
    max_sequences: int | None = GRU_SEQUENCES,
) -> GruActionHead:
    """Train the miniROAD-style head on the train split's ground-truth subject vectors,
    computed by this model's backbone (cached like training's person tables) over the
    first ``max_sequences`` training sequences (None: all)."""
    from torch.utils.data import Subset

    from escort_robot.training.action import subject_tracks
    from escort_robot.training.runner import people_table
    from escort_robot.training.sources import FrameSource, open_source

    features = parts.action_features
    if features.colour_bins != 4 or features.colour_samples_hw != (32, 16):
        raise ValueError(
            "the GRU baseline trains on training's person tables (4 colour bins, 32x16 "
            f"samples); this model's action head uses {features}"
        )
    if parts.dense_head is None:
        raise ValueError("the GRU baseline needs the dense path's person vectors")
    size_hw = parts.input_hw()
    source = open_source(data_root, False, "train", size_hw, task="action")
    if max_sequences is not None:
        rows = [i for i, (seq, _) in enumerate(source.keys) if seq < max_sequences]
        source = FrameSource(
            frames=Subset(source.frames, rows),  # type: ignore[arg-type]
            split=source.split,
            description=f"{source.description}:first{max_sequences}",
            keys=[source.keys[i] for i in rows],
            ego_speed=None if source.ego_speed is None else [source.ego_speed[i] for i in rows],
        )
    table = people_table(
        source,
        parts.backbone,
        backbone_fingerprint(parts),
        size_hw,
        cache_dir,
        "fp32",
        show_progress,
    )
    tracks = subject_tracks(table, features)
    spec = GruActionSpec(input_size=tracks.vectors.shape[-1], window=parts.action_head.spec.window)
    return train_gru_action(tracks, spec, GruTrainConfig(steps=steps))


def evaluate(
    perception: EscortPerception,
    data_root: Path | str,
    config: EvalConfig,
    gru: GruActionHead | Path | None = None,
    gru_steps: int = 0,
    gru_sequences: int | None = GRU_SEQUENCES,
    work_dir: Path | None = None,
    plots_dir: Path | None = None,
    box_calibration: BoxCalibration | None = None,
) -> dict[str, Any]:
    """Run the harness; returns the JSON-ready result (see docs/evaluation.md).
    ``box_calibration``: the model folder's, which the robot's tracker ranges with (the
    gated method's predicted box).

    ``gru``: a trained GRU head or its checkpoint; without one, ``gru_steps`` > 0 trains
    it on the train split first (saved to ``work_dir/gru_action.safetensors``).
    """
    root = Path(data_root)
    head: GruActionHead | None
    gru_info: dict[str, Any] = {}
    if isinstance(gru, Path):
        head, _ = load_gru_action(gru)
        gru_info = {"gru": str(gru)}
    elif gru is not None:
        head = gru
    elif gru_steps > 0:
        cache = (work_dir or root) / "eval-cache"
        head = prepare_gru(
            perception.parts, root, gru_steps, cache, config.show_progress, gru_sequences
        )
        gru_info = {"gru_trained_steps": gru_steps}
        if work_dir is not None:
            path = work_dir / "gru_action.safetensors"
            save_gru_action(path, head, perception.parts.action_features)
            gru_info["gru"] = str(path)
    else:
        head = None
    with torch.no_grad():
        records = run_split(perception, root, config, head, box_calibration=box_calibration)
    result = summarise(records, PAPER_WINDOW, PAPER_FPS)
    manifest = read_manifest(root)
    result.update(
        {
            "data": str(root),
            # which render (or labelled footage) these figures are of: the same model on
            # another render of the world scores otherwise (world/fingerprint.py)
            "data_generator": manifest.generator,
            "data_seed": manifest.seed,
            "split": config.split,
            "backend": perception.config.backend,
            "precision": perception.config.precision,
            "reid_threshold": perception.threshold,
            "pipeline": asdict(perception.config),
            "eval": asdict(config),
            **gru_info,
        }
    )
    if plots_dir is not None:
        matrices = {
            m: result["table"][m]["confusion"]
            for m in ACTION_METHODS
            if m in result["table"] and "confusion" in result["table"][m]
        }
        if matrices:
            path = plot_confusions(matrices, Path(plots_dir) / "action_confusion.png")
            result["plots"] = [str(path)]
    return result


# The figures a reader compares first (eval's printed headline, the backend comparison).
HEADLINE = (
    "detection_ap50",
    "reid_precision",
    "action_mean_precision",
    "action_map",
    "joint_precision",
)


def compare_backends(
    model_dir: Path,
    data_root: Path,
    config: EvalConfig,
    backends: tuple[str, ...] = ("torch", "onnx-int8"),
    threads: int | None = None,
) -> dict[str, Any]:
    """The EscortE row's headline metrics on each backend, and each one's difference from
    the first (the accuracy cost of, e.g., int8 quantisation)."""
    from escort_robot.perception.pipeline import PipelineConfig

    rows: dict[str, dict[str, Any]] = {}
    for backend in backends:
        # fp32 for the torch row: the deltas are against the unquantised network.
        settings = PipelineConfig(backend=backend, precision="fp32", threads=threads)
        perception = EscortPerception.load(model_dir, settings)
        calibration = read_box_calibration(model_dir)
        result = evaluate(perception, data_root, config, box_calibration=calibration)
        row = result["table"].get("escorte", {})
        rows[backend] = {k: row.get(k) for k in (*HEADLINE, "t_r_s", "t_a_s")}
    base = rows[backends[0]]
    delta = {
        b: {
            k: (rows[b][k] - base[k])
            if isinstance(rows[b][k], float) and isinstance(base[k], float)
            else None
            for k in HEADLINE
        }
        for b in backends[1:]
    }
    return {"split": config.split, "metrics": rows, f"delta_vs_{backends[0]}": delta}
