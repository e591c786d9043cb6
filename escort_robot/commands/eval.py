"""`escort-robot eval`: EscortE and its baselines on a labelled split, one JSON table.

    escort-robot eval --data DIR --model DIR --json OUT [--plots DIR] [--split test]
                      [--backend auto|torch|onnx|onnx-int8] [--precision auto|fp32|bf16]
                      [--threads N] [--boxes detected|truth] [--gru PATH | --gru-steps N]
                      [--venue NAME|PATH]

Metrics and methods: docs/evaluation.md.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any

from escort_robot.cli import UsageError
from escort_robot.commands.outputs import output_file

log = logging.getLogger(__name__)


def register(sub: Any) -> None:
    p = sub.add_parser(
        "eval",
        help="detection AP50, ReID, action and joint precision, inference time, baselines",
    )
    p.add_argument("--data", type=Path, required=True, help="dataset folder (manifest.json)")
    p.add_argument("--model", type=Path, required=True, help="model folder (model.json)")
    p.add_argument(
        "--json", dest="json_out", type=output_file, required=True, help="write results here"
    )
    p.add_argument("--plots", type=Path, help="folder for the confusion-matrix PNG")
    p.add_argument("--split", default="test", choices=("train", "dev", "test"))
    p.add_argument("--backend", default="auto", choices=("auto", "torch", "onnx", "onnx-int8"))
    p.add_argument(
        "--precision",
        default="auto",
        choices=("auto", "fp32", "bf16"),
        help="torch only (auto: bf16 where the CPU has it natively)",
    )
    p.add_argument(
        "--threads",
        type=int,
        default=None,
        help="torch / ORT threads (default: the configuration's perception.threads, 1, as "
        "the robot runs; ORT's own pool beside the real detector's thread oversubscribes 2 cores)",
    )
    p.add_argument(
        "--boxes",
        default="detected",
        choices=("detected", "truth"),
        help="people for ReID and actions: the detector's, or the labelled boxes",
    )
    p.add_argument(
        "--venue",
        help="perception settings (ReID threshold, gallery, motion gate, track threshold, "
        "person score) from this venue's configuration (config/venues/NAME.yaml or a path), "
        "as the robot would run there; the flags below override it",
    )
    p.add_argument(
        "--reid-threshold",
        type=float,
        help="L2 (default: the venue's, else the model's calibrated)",
    )
    p.add_argument(
        "--min-person-score",
        type=float,
        help="detector score from which a box is a person (default: the venue's, else 0.3)",
    )
    gru = p.add_mutually_exclusive_group()
    gru.add_argument("--gru", type=Path, help="a trained GRU baseline (gru_action.safetensors)")
    gru.add_argument(
        "--gru-steps",
        type=int,
        default=300,
        help="train the GRU baseline on the train split for this many steps (0: no GRU)",
    )
    p.add_argument(
        "--gru-sequences",
        type=int,
        default=20,
        help="training sequences the GRU baseline learns from (default 20)",
    )
    p.add_argument("--max-sequences", type=int, help="evaluate only the first N sequences")
    p.add_argument("--max-frames", type=int, help="only the first N frames of each sequence")
    p.add_argument("--progress", action="store_true", help="progress bars")
    p.add_argument(
        "--people",
        action="store_true",
        help="person detection only: recall and false boxes a frame at the operating score, "
        "AP50 (automatic on pseudo-labelled footage, whose labels are people only)",
    )
    p.add_argument("--every", type=int, default=1, help="--people: every Nth frame")
    p.add_argument(
        "--as-robot",
        action="store_true",
        help="--people: each sequence's frames in order through the robot's schedule (the "
        "real-image detector every perception.real_detector_every_frames frames, its boxes "
        "one frame late); default: both detectors on every frame (the detector itself)",
    )
    p.add_argument(
        "--review",
        type=Path,
        metavar="DIR",
        help="--people: write every --review-every-th evaluated frame of each sequence "
        "with its boxes coloured by how they counted (found, on a doubtful person, false, "
        "missed) and review.json listing the false boxes, to tell a false box from a "
        "person the labels lack",
    )
    p.add_argument(
        "--review-every",
        type=int,
        default=25,
        help="--review: every Nth evaluated frame (default 25)",
    )
    p.set_defaults(func=run_eval)


def run_eval(args: argparse.Namespace) -> int:
    from escort_robot.evaluation.evaluate import evaluate
    from escort_robot.evaluation.harness import EvalConfig
    from escort_robot.perception.checkpoint import CheckpointError
    from escort_robot.perception.pipeline import EscortPerception
    from escort_robot.tracking.calibration import read_box_calibration
    from escort_robot.world.dataset_format import DatasetFormatError

    for name in ("threads", "max_sequences", "max_frames", "gru_sequences"):
        value = getattr(args, name)
        if value is not None and value < 1:
            raise UsageError(f"--{name.replace('_', '-')} {value}: must be >= 1")
    if args.gru_steps is not None and args.gru_steps < 0:
        raise UsageError(f"--gru-steps {args.gru_steps}: must be >= 0")
    if not (args.data / "manifest.json").is_file():
        raise UsageError(f"--data {args.data}: no manifest.json (not a dataset folder)")
    if args.people or _people_only(args.data, args.split):
        return run_people_eval(args)
    if args.review is not None:
        raise UsageError("--review draws person detection: it needs --people (or footage "
                         "labelled by dataset label)")  # fmt: skip
    try:
        config = _pipeline_config(args)
        perception = EscortPerception.load(args.model, config)
        out_dir = args.json_out.parent
        out_dir.mkdir(parents=True, exist_ok=True)
        result = evaluate(
            perception,
            args.data,
            EvalConfig(
                split=args.split,
                boxes=args.boxes,
                max_sequences=args.max_sequences,
                max_frames=args.max_frames,
                show_progress=args.progress,
            ),
            gru=args.gru,
            gru_steps=0 if args.gru is not None else args.gru_steps,
            gru_sequences=args.gru_sequences,
            work_dir=out_dir,
            plots_dir=args.plots,
            box_calibration=read_box_calibration(args.model),
        )
    except (CheckpointError, DatasetFormatError, ValueError, OSError) as exc:
        raise UsageError(str(exc)) from exc
    result["model"] = str(args.model)
    if args.review is not None:
        result["review"] = str(args.review)
        log.info("review pictures and review.json in %s", args.review)
    result["venue"] = args.venue
    text = json.dumps(result, indent=2)
    args.json_out.write_text(text + "\n")
    print(json.dumps({"table": _headline(result["table"])}, indent=2))
    log.info("wrote %s", args.json_out)
    return 0


def _people_only(root: Path, split: str) -> bool:
    """Every sequence of the split has people labels only (pseudo-labelled footage)."""
    from escort_robot.world.dataset_format import DatasetFormatError, read_manifest

    try:
        manifest = read_manifest(root)
    except DatasetFormatError as exc:
        raise UsageError(str(exc)) from exc
    names = set(manifest.sequences_in(split))
    entries = [e for e in manifest.sequences if e.name in names]
    return bool(entries) and all(e.labels == "people" for e in entries)


def run_people_eval(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from escort_robot.evaluation.people import AP_MIN_SCORE, evaluate_people
    from escort_robot.perception.checkpoint import CheckpointError
    from escort_robot.perception.pipeline import EscortPerception
    from escort_robot.world.dataset_format import DatasetFormatError

    if args.every < 1:
        raise UsageError(f"--every {args.every}: must be >= 1")
    if args.review_every < 1:
        raise UsageError(f"--review-every {args.review_every}: must be >= 1")
    if args.as_robot and args.every != 1:
        raise UsageError(f"--as-robot takes every frame in order, not --every {args.every}")
    try:
        perception = EscortPerception.load(args.model, _pipeline_config(args))

        def detect(image: Any) -> Any:
            found = perception.detect(image, min_score=AP_MIN_SCORE, scheduled=args.as_robot)
            return found.boxes_px, found.scores

        result = evaluate_people(
            detect,
            perception.person_score,
            args.data,
            args.split,
            max_frames=args.max_frames,
            every=args.every,
            start_sequence=perception.forget_frames,
            progress=(lambda it: tqdm(it, unit="frame", desc="eval")) if args.progress else None,
            review=args.review,
            review_every=args.review_every,
        )
    except (CheckpointError, DatasetFormatError, ValueError, OSError) as exc:
        raise UsageError(str(exc)) from exc
    result["model"] = str(args.model)
    if args.review is not None:
        result["review"] = str(args.review)
        log.info("review pictures and review.json in %s", args.review)
    result["real_detector"] = perception.uses_real_detector
    result["schedule"] = (
        f"as the robot runs: every {perception.config.real_detector_every_frames} frame(s), "
        + ("pipelined" if perception.config.real_detector_pipelined else "own frame")
        if args.as_robot
        else "every frame, own frame"
    )
    result["data"] = str(args.data)
    args.json_out.parent.mkdir(parents=True, exist_ok=True)
    args.json_out.write_text(json.dumps({"table": {"people": result}}, indent=2) + "\n")
    headline = {
        k: result[k]
        for k in (
            "frames",
            "sure_people",
            "recall",
            "false_boxes_per_frame",
            "ap50",
            "operating_score",
            "ms_per_frame_p50",
        )
    }
    print(json.dumps({"people": headline}, indent=2))
    log.info("wrote %s", args.json_out)
    return 0


def _pipeline_config(args: argparse.Namespace) -> Any:
    """The pipeline as configured by --venue (or the defaults), then the flags."""
    from escort_robot.config_load import ConfigError, load_config
    from escort_robot.perception.pipeline import PipelineConfig

    engine = {"backend": args.backend, "precision": args.precision, "threads": args.threads}
    flags = {
        name: getattr(args, name)
        for name in ("reid_threshold", "min_person_score")
        if getattr(args, name) is not None
    }
    venue = args.venue
    try:
        perception = load_config(venue=venue).perception
    except ConfigError as exc:
        raise UsageError(f"--venue {venue}: {exc}") from exc
    if args.threads is None:
        engine["threads"] = perception.threads
    if venue is None:
        return PipelineConfig(**engine, **flags)
    return PipelineConfig.from_config(perception, **engine, **flags)


def _headline(table: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """The numbers a reader compares first; the whole table is in the JSON file."""
    from escort_robot.evaluation.evaluate import HEADLINE

    keys = (*HEADLINE, "inference_time_s")
    return {m: {k: row[k] for k in keys if k in row} for m, row in table.items()}
