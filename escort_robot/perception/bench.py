"""`escort-robot bench perception`: per-frame cost of the joint network against a two-stage one.

Three measurements in one run, on the same threads:

1. the configured model (a model folder, or random weights of the default spec) through
   ``EscortPerception.process`` on a 640x360 camera frame with four people
   (``min_person_score`` 0, ``max_people`` 4) and an enrolled subject, so the ReID head
   and the action head run every frame: per-frame re-identification latency (resize,
   backbone, dense head, person vectors for 4 people, ReID head) p50/p99, per-window
   action time, and frames per second sustained over the whole loop;
2. the same at the published yolos-tiny shape (12 layers, 100 detection tokens,
   512x864), random weights;
3. a two-stage pipeline (two_stage.py: same detector, ResNet-50 on four 256x128 crops,
   a GRU), per frame, interleaved frame for frame with the joint pipeline so that both
   see the same load; the ratio of their medians is the goal's number (>= 5).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from escort_robot.perception.engine import INT8_GRAPHS, resolve_backend, resolve_precision
from escort_robot.perception.export import ModelParts, random_parts, read_model_dir
from escort_robot.perception.onnx_backend import export_onnx
from escort_robot.perception.pipeline import EscortPerception, PipelineConfig
from escort_robot.perception.two_stage import TwoStagePipeline
from escort_robot.perception.yolos_spec import YolosSpec

CAMERA_HW = (360, 640)
YOLOS_TINY_HW = (512, 864)  # the paper's size
GOAL_RATIO = 5.0  # the joint network at least 5x faster per frame than two-stage
WARMUP_FRAMES = 3
PEOPLE = 4


def _camera_frame(seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, size=(*CAMERA_HW, 3), dtype=np.uint8)


def _stats_ms(values: list[float]) -> dict[str, float]:
    a = np.asarray(values) * 1e3
    return {
        "p50_ms": float(np.percentile(a, 50)),
        "p99_ms": float(np.percentile(a, 99)),
        "mean_ms": float(a.mean()),
        "n": len(values),
    }


def _with_backend(parts: ModelParts, backend: str, work: Path) -> ModelParts:
    """Export the ONNX files the backend needs when the folder has none."""
    need = {"onnx": ("frame", "action"), "onnx-int8": ("frame_int8", "action_int8")}
    if backend in need and not all(k in parts.onnx for k in need[backend]):
        export_onnx(parts, work, int8=backend == "onnx-int8")
    return parts


def _ready_pipeline(
    parts: ModelParts, backend: str, precision: str, threads: int
) -> EscortPerception:
    """Enrolled, with a full action window, so every frame runs ReID and the action head."""
    config = PipelineConfig(
        min_person_score=0.0,
        max_people=PEOPLE,
        backend=backend,
        precision=precision,
        threads=threads,
        reid_threshold=1e6,  # random weights: keep the subject present so actions run
    )
    perception = EscortPerception(parts, config)
    image = _camera_frame()
    if not perception.enrol(image):
        raise RuntimeError("bench: enrolment found nobody (max_people / min score)")
    # Fill the action window first: the head runs from half a window of seen frames.
    for i in range(WARMUP_FRAMES + perception.stream.min_valid_frames):
        perception.process(image, i / 30, i, ego_speed_mps=1.0)
    return perception


def bench_pipeline(
    parts: ModelParts, backend: str, precision: str, threads: int, frames: int
) -> dict[str, Any]:
    """Measurement 1 (or 2) on given parts; see the module docstring."""
    perception = _ready_pipeline(parts, backend, precision, threads)
    image = _camera_frame()
    reid, action, total = [], [], []
    t0 = time.perf_counter()
    for i in range(frames):
        obs = perception.process(image, i / 30, i, ego_speed_mps=1.0)
        timing = perception.last_timing
        reid.append(timing.reidentification_s)
        total.append(timing.total_s)
        if obs.action_probs is not None:
            action.append(timing.action_s)
    wall = time.perf_counter() - t0
    return {
        "input_size_hw": list(perception.input_size_hw),
        "camera_hw": list(CAMERA_HW),
        "people": len(obs.people),
        "backend": backend,
        "precision": precision,
        "layers": parts.backbone.spec.num_layers,
        "detection_tokens": parts.backbone.spec.num_detection_tokens,
        # the fetched real-image detector fused on the robot's schedule, or None
        "real_detector": (
            {
                "name": parts.real_detector.name,
                "every_frames": perception.config.real_detector_every_frames,
                "pipelined": perception.config.real_detector_pipelined,
            }
            if perception.uses_real_detector and parts.real_detector is not None
            else None
        ),
        "per_frame_reid": _stats_ms(reid),
        "per_window_action": _stats_ms(action) if action else None,
        "per_frame_total": _stats_ms(total),
        "fps_sustained": frames / wall,
    }


def bench_two_stage(
    parts: ModelParts, backend: str, precision: str, threads: int, frames: int
) -> dict[str, Any]:
    """The two-stage pipeline, frame for frame interleaved with the joint one, so both
    see the same load on a shared machine; the ratio is of the paired medians."""
    assert parts.dense_head is not None
    pipeline = TwoStagePipeline(parts.backbone, parts.dense_head, parts.input_hw(), precision)
    joint = _ready_pipeline(parts, backend, precision, threads)
    image = _camera_frame(1)
    boxes = torch.tensor([[0.05 + 0.22 * k, 0.2, 0.22 + 0.22 * k, 0.95] for k in range(PEOPLE)])
    for _ in range(WARMUP_FRAMES):
        pipeline.step(image, boxes)
    runs, joint_s = [], []
    for i in range(frames):
        runs.append(pipeline.step(image, boxes))
        joint.process(image, i / 30, i, ego_speed_mps=1.0)
        joint_s.append(joint.last_timing.total_s)
    two_stage_ms = float(np.median([r["total_s"] for r in runs])) * 1e3
    joint_ms = float(np.median(joint_s)) * 1e3
    return {
        "input_size_hw": list(parts.input_hw()),
        "crops": PEOPLE,
        "crop_hw": [256, 128],
        "backend": "torch",
        "precision": precision,
        **{key: _stats_ms([r[key] for r in runs]) for key in runs[0]},
        "joint_interleaved": _stats_ms(joint_s),
        "ratio_p50": two_stage_ms / joint_ms,
    }


def bench_perception(
    model_dir: Path | None = None,
    backend: str = "auto",
    precision: str = "auto",
    threads: int = 2,
    frames: int = 100,
) -> dict[str, Any]:
    """All three measurements (module docstring); JSON-ready. "auto" backend and
    precision resolve as the robot's do (perception.engine); the ONNX graphs a backend
    needs are exported when the model has none."""
    if frames < 1 or threads < 1:
        raise ValueError("frames and threads must be >= 1")
    backend = resolve_backend(backend, INT8_GRAPHS)
    precision = resolve_precision(precision)
    torch.set_num_threads(threads)
    parts = read_model_dir(model_dir) if model_dir is not None else random_parts()
    few = max(5, frames // 5)
    with tempfile.TemporaryDirectory(prefix="escort-bench-") as work:
        configured = bench_pipeline(
            _with_backend(parts, backend, Path(work) / "configured"),
            backend,
            precision,
            threads,
            frames,
        )
        tiny = random_parts(YolosSpec.yolos_tiny(), input_size_hw=YOLOS_TINY_HW)
        published = bench_pipeline(
            _with_backend(tiny, backend, Path(work) / "tiny"),
            backend,
            precision,
            threads,
            max(3, frames // 10),
        )
        two_stage = bench_two_stage(
            _with_backend(parts, backend, Path(work) / "configured"),
            backend,
            precision,
            threads,
            few,
        )
    ratio = two_stage["ratio_p50"]
    return {
        "benchmark": "perception",
        "model": str(model_dir) if model_dir is not None else "random weights, default spec",
        "threads": threads,
        "configured": configured,
        "yolos_tiny_512x864": published,
        "two_stage": two_stage,
        "two_stage_over_joint_p50": ratio,  # interleaved frame for frame
        "goals": {"ratio_at_least": GOAL_RATIO, "ratio_met": ratio >= GOAL_RATIO},
        "notes": (
            "joint per-frame total = resize + backbone + dense head + person vectors (4) + "
            "ReID head + action head over one 60-frame window; two-stage total = the same "
            "detector + ResNet-50 on 4 crops + one GRU step per track"
        ),
    }
