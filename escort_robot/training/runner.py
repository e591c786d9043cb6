"""From parsed command-line arguments to a finished training run (all three parts).

Kept apart from the command module so the argument parser stays free of torch and the
training code free of argparse details: this is the one place that reads ``args``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
from pathlib import Path
from typing import Any

import torch

from escort_robot.perception.box_features import PersonFeatureSpec
from escort_robot.perception.checkpoint import CheckpointError
from escort_robot.perception.dense_head import DEFAULT_PERSON_SCORE, DensePersonHead
from escort_robot.perception.yolos import YolosBackbone
from escort_robot.training.action import ActionConfig, evaluate_action, subject_tracks, train_action
from escort_robot.training.common import (
    BEST_DIR,
    DistContext,
    init_distributed,
    limit_heap_growth,
    resolve_precision,
    resolve_threads,
    seed_everything,
    teardown_distributed,
    write_json_atomic,
)
from escort_robot.training.detector import (
    DetectorConfig,
    evaluate_detector,
    load_dense_head,
    train_detector,
)
from escort_robot.training.feature_names import EXTRA_FEATURES
from escort_robot.training.features import PersonTable, extract_people
from escort_robot.training.reid import ReidConfig, evaluate_reid, feature_baseline, train_reid
from escort_robot.training.sources import FrameSource, open_source

log = logging.getLogger(__name__)


def train_from_args(
    args: argparse.Namespace, size_hw: tuple[int, int], features: tuple[str, ...]
) -> Any:
    """Train ``args.task`` at ``size_hw`` (height, width) on the person-vector parts
    ``features`` (ignored by the detector); the command line parses and checks both."""
    limit_heap_growth()
    ctx = init_distributed(args.device)
    try:
        threads = resolve_threads(args.threads, ctx.local_world_size)
        torch.set_num_threads(threads)
        seed_everything(args.seed)
        out: Path = args.out
        if ctx.is_main:
            out.mkdir(parents=True, exist_ok=True)
        meta = {"threads": threads, "argv": _argv(args), "data": _data_desc(args)}
        if args.task == "detector":
            return _detector(args, size_hw, ctx, meta)
        if args.task == "reid":
            return _reid(args, size_hw, ctx, features, meta)
        return _action(args, size_hw, ctx, features, meta)
    except CheckpointError as exc:
        raise ValueError(str(exc)) from exc
    finally:
        teardown_distributed()


def _argv(args: argparse.Namespace) -> dict[str, Any]:
    def plain(v: Any) -> Any:
        if isinstance(v, list):
            return [plain(x) for x in v]
        return str(v) if isinstance(v, Path) else v

    return {k: plain(v) for k, v in vars(args).items() if k != "func"}


def _data_desc(args: argparse.Namespace) -> str:
    if args.data:
        return ",".join(str(d) for d in args.data)
    return f"synthetic(seed={args.synthetic_seed})"


def _source(
    args: argparse.Namespace, split: str, size_hw: tuple[int, int], task: str, rank: int = 0
) -> FrameSource:
    return open_source(
        data_dir=args.data[0] if args.data and len(args.data) == 1 else None,
        data_dirs=args.data if args.data and len(args.data) > 1 else None,
        synthetic=bool(args.synthetic),
        split=split,
        size_hw=size_hw,
        seed=args.synthetic_seed,
        sequences=args.synthetic_sequences or None,
        task=task,
        rank=rank,
        refresh_steps=getattr(args, "synthetic_refresh_steps", 0) if split == "train" else 0,
    )


# --- detector ---------------------------------------------------------------------------------


def _detector(
    args: argparse.Namespace, size_hw: tuple[int, int], ctx: DistContext, meta: dict[str, Any]
) -> Any:
    if args.depth is not None and args.depth < 1:
        raise ValueError(f"--depth {args.depth}: a detector needs at least one encoder layer")
    config = DetectorConfig(
        size_hw=size_hw,
        hidden_size=args.hidden,
        num_layers=args.depth or DetectorConfig.num_layers,
        num_heads=args.heads,
        mlp_size=args.mlp,
        det_tokens=args.det_tokens,
        stem_width=args.stem_width,
        batch_size=args.batch_size,
        steps=args.steps,
        lr=args.lr,
        precision=args.precision,
        seed=args.seed,
        eval_every=args.eval_every,
        eval_frames=args.eval_frames,
        checkpoint_every_s=60 * args.checkpoint_minutes,
        stop_at_step=args.stop_at_step,
        augment=0.0 if args.no_augment else 1.0,
        zoom=args.zoom,
        init=str(args.init) if args.init else "",
        keep_layers=(args.depth or 0) if args.init else 0,
        freeze_backbone=args.freeze_backbone,
    )
    train = _source(args, "train", size_hw, "detector", ctx.rank)
    dev = _source(args, "dev", size_hw, "detector") if ctx.is_main else None
    model = train_detector(
        config, train.frames, dev.frames if dev else None, args.out, ctx, args.resume, meta
    )
    if ctx.is_main and dev is not None:
        precision = resolve_precision(config.precision, ctx.device)
        report = {"dev": evaluate_detector(model, dev.frames, size_hw, 0, precision=precision)}
        write_json_atomic(args.out / "report.json", report)
        log.info("detector: %s", json.dumps(report))
    return model


# --- person tables (reid, action) -------------------------------------------------------------


def _backbone(init: Path | None) -> tuple[YolosBackbone | None, str]:
    """The trained detector's backbone (frozen) and a fingerprint of its weights."""
    if init is None:
        return None, "none"
    candidates = [init, init / BEST_DIR / "backbone.safetensors", init / "backbone.safetensors"]
    for c in candidates:
        if c.is_file() and c.suffix == ".safetensors":
            digest = hashlib.sha256(c.read_bytes()).hexdigest()[:16]
            return YolosBackbone.load(c).eval(), digest
    raise ValueError(f"--init {init}: no backbone.safetensors there (nor in {init / BEST_DIR})")


def _dense_head(init: Path | None, required: bool) -> tuple[DensePersonHead, str] | None:
    """The trained detector's dense head (for the boxes it finds) and its fingerprint;
    None when ``init`` has none and it is not ``required``."""
    if init is not None:
        for c in (init / BEST_DIR / "dense_head.safetensors", init / "dense_head.safetensors"):
            if c.is_file():
                digest = hashlib.sha256(c.read_bytes()).hexdigest()[:16]
                return load_dense_head(c).eval(), digest
    if not required:
        return None
    if init is None:
        raise ValueError("--boxes detected needs --init with a trained detector folder")
    raise ValueError(f"--init {init}: no dense_head.safetensors there (nor in {init / BEST_DIR})")


def people_table(
    source: FrameSource,
    backbone: YolosBackbone | None,
    fingerprint: str,
    size_hw: tuple[int, int],
    cache_dir: Path,
    precision: str,
    show_progress: bool,
    extras: bool = False,
    dense_head: DensePersonHead | None = None,
) -> PersonTable:
    """Person-vector parts of every labelled person of a split, cached on disk; with the
    robot's speed per frame where the source has it (read from the labels, never cached)."""
    table = _cached_or_extracted(
        source,
        backbone,
        fingerprint,
        size_hw,
        cache_dir,
        precision,
        show_progress,
        extras,
        dense_head,
    )
    return table if source.ego_speed is None else table.with_ego_speed(source.ego_speed)


def _cached_or_extracted(
    source: FrameSource,
    backbone: YolosBackbone | None,
    fingerprint: str,
    size_hw: tuple[int, int],
    cache_dir: Path,
    precision: str,
    show_progress: bool,
    extras: bool,
    dense_head: DensePersonHead | None,
) -> PersonTable:
    spec = PersonFeatureSpec()
    fields: list[object] = [source.description, fingerprint, list(size_hw), spec.colour_bins]
    if dense_head is not None:
        decoding = [dense_head.spec.nms_iou, dense_head.spec.person_score]
        if decoding != [0.0, DEFAULT_PERSON_SCORE]:
            # Decoded otherwise (other detected boxes); the first decoding's keys unchanged.
            fields.append(decoding)
    if extras:
        fields.append("extras")  # a table with extras serves everything, but costs more
    key = hashlib.sha256(json.dumps(fields).encode()).hexdigest()[:16]
    path = cache_dir / f"people-{source.split}-{key}.pt"
    if path.is_file():
        return PersonTable.load(path)
    if backbone is not None:
        backbone.precompute_position_embeddings(*size_hw)
    table = extract_people(
        backbone,
        source.frames,
        list(range(len(source.frames))),
        source.frame_keys(),
        size_hw,
        spec,
        precision=precision,
        show_progress=show_progress,
        extras=extras,
        dense_head=dense_head,
        min_score=(
            dense_head.spec.person_score if dense_head is not None else DEFAULT_PERSON_SCORE
        ),
    )
    cache_dir.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    table.save(tmp)
    tmp.replace(path)
    return table


def _tables(
    args: argparse.Namespace,
    size_hw: tuple[int, int],
    ctx: DistContext,
    task: str,
    extras: bool = False,
    detections: bool = False,
) -> tuple[PersonTable, dict[str, PersonTable], int]:
    backbone, fingerprint = _backbone(args.init)
    # The detector's boxes cost one small head per frame on top of the backbone, so every
    # table from a detector folder records them: ReID and action runs share one cache.
    found = _dense_head(args.init, required=detections)
    dense_head = None
    if found is not None:
        dense_head, head_print = found
        fingerprint = f"{fingerprint}+detections:{head_print}"
    if backbone is None and "tokens" in args.features:
        raise ValueError("--features uses tokens: give --init with a trained detector folder")
    precision = resolve_precision(args.precision, ctx.device)
    cache = args.cache or (args.out / "cache")
    tables = {}
    for split in ("train", "dev", "test"):
        if split != "train" and not ctx.is_main:
            continue
        try:
            source = _source(args, split, size_hw, task, ctx.rank if split == "train" else 0)
        except FileNotFoundError:
            if split == "train":
                raise
            continue  # a dataset without dev or test: train without evaluation
        tables[split] = people_table(
            source,
            backbone,
            fingerprint,
            size_hw,
            cache,
            precision,
            ctx.is_main,
            extras,
            dense_head,
        )
    hidden = backbone.spec.hidden_size if backbone is not None else 0
    return tables.pop("train"), tables, hidden


def _reid(
    args: argparse.Namespace,
    size_hw: tuple[int, int],
    ctx: DistContext,
    features: tuple[str, ...],
    meta: dict[str, Any],
) -> Any:
    train, held_out, hidden = _tables(args, size_hw, ctx, "reid")
    config = ReidConfig(
        features=features,
        margin=args.margin,
        identities_per_batch=args.identities_per_batch,
        crops_per_identity=args.crops_per_identity,
        steps=args.steps,
        lr=args.lr,
        seed=args.seed,
        eval_every=args.eval_every,
        checkpoint_every_s=60 * args.checkpoint_minutes,
        stop_at_step=args.stop_at_step,
        wrong_person_cost=args.wrong_person_cost,
    )
    head, threshold = train_reid(
        config, train, held_out.get("dev"), args.out, ctx, hidden, args.resume, meta
    )
    if ctx.is_main:
        spec = config.feature_spec()
        report: dict[str, Any] = {"features": list(features), "threshold": threshold}
        for split, table in held_out.items():
            report[split] = {
                "head": evaluate_reid(
                    head, table, spec, threshold, wrong_person_cost=config.wrong_person_cost
                ),
                "no_head": feature_baseline(table, spec),
            }
        write_json_atomic(args.out / "report.json", report)
        log.info("reid: %s", json.dumps(report))
    return head


def _action(
    args: argparse.Namespace,
    size_hw: tuple[int, int],
    ctx: DistContext,
    features: tuple[str, ...],
    meta: dict[str, Any],
) -> Any:
    extras = tuple(f for f in features if f in EXTRA_FEATURES)
    features = tuple(f for f in features if f not in EXTRA_FEATURES)
    boxes = getattr(args, "boxes", "truth")
    train, held_out, _ = _tables(
        args, size_hw, ctx, "action", bool(extras), detections=boxes == "detected"
    )
    config = ActionConfig(
        features=features,
        extras=extras,
        boxes=boxes,
        window=args.window,
        geometry_filter=getattr(args, "geometry_filter", None),
        batch_size=args.batch_size,
        steps=args.steps,
        lr=args.lr,
        seed=args.seed,
        eval_every=args.eval_every,
        checkpoint_every_s=60 * args.checkpoint_minutes,
        stop_at_step=args.stop_at_step,
    )
    head = train_action(config, train, held_out.get("dev"), args.out, ctx, args.resume, meta)
    if ctx.is_main:
        spec = config.feature_spec()
        detected = boxes == "detected"
        report = {
            split: evaluate_action(
                head, subject_tracks(t, spec, extras, detected), config.window, 1
            )
            for split, t in held_out.items()
        }
        write_json_atomic(args.out / "report.json", {"features": list(features), **report})
        log.info("action: %s", json.dumps(report))
    return head
