"""Render a synthetic escort dataset to disk in the format of dataset_format.

Planning is deterministic for a seed: split sizes in the paper's proportions, escortees
drawn from each split's identity range (each escortee in SEQUENCES_PER_ESCORTEE
sequences, in different venues and lighting), and one SequenceSpec per sequence from a
generator seeded by (seed, split, index). The robot in these sequences is the
stand-in policy of sequences.StandInRobot, not the real controller.
"""

from __future__ import annotations

import importlib.metadata
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from escort_robot.world.camera import PinholeCamera
from escort_robot.world.dataset_format import (
    FORMAT_NAME,
    FORMAT_VERSION,
    SPLITS,
    CameraRecord,
    Manifest,
    SegmentRecord,
    SequenceAnnotations,
    SequenceEntry,
    frame_record,
    require_empty_folder,
    split_counts,
    write_json,
)
from escort_robot.world.fingerprint import world_fingerprint
from escort_robot.world.identity import IDENTITY_SPLITS
from escort_robot.world.sequences import WARMUP_S, SequenceSpec, random_spec, run_sequence

SEQUENCES_PER_ESCORTEE = 2
DEFAULT_SIZE_WH = (640, 360)
DEFAULT_FRAMES = 240  # 8 s at 30 fps: room for two or three behaviours and a 60-frame window


def generator_version() -> str:
    """What wrote a dataset: the package and its version."""
    try:
        return f"escort_robot.sim {importlib.metadata.version('escort-robot')}"
    except importlib.metadata.PackageNotFoundError:  # pragma: no cover - source checkout
        return "escort_robot.sim dev"


def render_generator() -> str:
    """What rendered a dataset: :func:`generator_version` and the world's digest
    (:func:`escort_robot.world.fingerprint.world_fingerprint`)."""
    return f"{generator_version()}, world {world_fingerprint()}"


@dataclass(frozen=True, slots=True)
class PlannedSequence:
    name: str
    split: str
    spec: SequenceSpec


def plan_dataset(
    sequences: int, seed: int, frames_per_sequence: int, fps: float
) -> list[PlannedSequence]:
    counts = split_counts(sequences)
    plan: list[PlannedSequence] = []
    for si, split in enumerate(SPLITS):
        n = counts[split]
        if n == 0:
            continue
        lo, hi = IDENTITY_SPLITS[split]
        rng = np.random.default_rng(np.random.SeedSequence([seed, 0xDA7A, si]))
        n_escortees = math.ceil(n / SEQUENCES_PER_ESCORTEE)
        escortees = lo + rng.choice(hi - lo, size=n_escortees, replace=False)
        for j in range(n):
            seq_rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5E9, si, j]))
            spec = random_spec(
                seq_rng,
                int(escortees[j // SEQUENCES_PER_ESCORTEE]),
                (lo, hi),
                frames_per_sequence,
                fps,
            )
            plan.append(PlannedSequence(f"seq_{len(plan):05d}", split, spec))
    return plan


def _script_records(spec: SequenceSpec) -> list[SegmentRecord]:
    """The script on the sequence's clock: the warm-up before frame 0 is cut off."""
    records = []
    skip = WARMUP_S
    for seg in spec.script.segments:
        duration = seg.duration_s - skip
        skip = max(0.0, -duration)
        if duration > 0:
            records.append(
                SegmentRecord(
                    kind=seg.kind,
                    duration_s=round(duration, 4),
                    speed_factor=seg.speed_factor,
                    side=seg.side,
                )
            )
    return records


def render_dataset(
    out_dir: str | Path,
    sequences: int,
    seed: int,
    size_wh: tuple[int, int] = DEFAULT_SIZE_WH,
    frames_per_sequence: int = DEFAULT_FRAMES,
    fps: float = 30.0,
    progress: bool = True,
    jpeg_quality: int = 90,
    camera: PinholeCamera | None = None,
    splits: tuple[str, ...] | None = None,
    max_per_split: int | None = None,
) -> Path:
    """Render ``sequences`` sequences into ``out_dir``; return the manifest's path.

    ``splits`` (default all) renders only the sequences of those splits, each one
    identical to the same sequence of a full render (same name, frames and labels):
    a test split can be re-rendered for evaluation without the training set.
    ``max_per_split`` keeps only the first that many sequences of each split.
    ``out_dir`` must not exist or be empty. The manifest is written last, so an
    interrupted run leaves a folder the reader rejects rather than a short dataset.
    """
    out = Path(out_dir)
    if sequences < 1:
        raise ValueError(f"sequences must be at least 1, got {sequences}")
    if frames_per_sequence < 1:
        raise ValueError(f"frames_per_sequence must be at least 1, got {frames_per_sequence}")
    if not 1 <= jpeg_quality <= 100:
        raise ValueError(f"jpeg_quality must be in [1, 100], got {jpeg_quality}")
    require_empty_folder(out)
    if splits is not None:
        unknown = sorted(set(splits) - set(SPLITS))
        if unknown or not splits:
            raise ValueError(f"splits must be a non-empty subset of {list(SPLITS)}, got {splits}")
    if max_per_split is not None and max_per_split < 1:
        raise ValueError(f"max_per_split must be at least 1, got {max_per_split}")
    cam = (camera or PinholeCamera()).scaled(*size_wh)
    plan = plan_dataset(sequences, seed, frames_per_sequence, fps)
    if splits is not None:
        plan = [item for item in plan if item.split in splits]
    if max_per_split is not None:
        keep = {
            item.name
            for split in SPLITS
            for item in [p for p in plan if p.split == split][:max_per_split]
        }
        plan = [item for item in plan if item.name in keep]
    out.mkdir(parents=True, exist_ok=True)
    entries: list[SequenceEntry] = []
    bar = tqdm(
        total=len(plan) * frames_per_sequence, unit="frame", desc="rendering", disable=not progress
    )
    encode = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)]
    with bar:
        for item in plan:
            folder = out / item.name
            (folder / "frames").mkdir(parents=True)
            records = []
            for frame in run_sequence(item.spec, cam):
                ok, data = cv2.imencode(".jpg", frame.image, encode)
                if not ok:  # pragma: no cover - OpenCV always encodes uint8 BGR
                    raise RuntimeError(f"JPEG encoding failed for {item.name} frame {frame.index}")
                (folder / f"frames/{frame.index:06d}.jpg").write_bytes(data.tobytes())
                records.append(
                    frame_record(frame.index, frame.labels, frame.robot_pose, frame.robot_speed_mps)
                )
                bar.update(1)
            spec = item.spec
            write_json(
                folder / "annotations.json",
                SequenceAnnotations(
                    format=FORMAT_NAME,
                    format_version=FORMAT_VERSION,
                    sequence=item.name,
                    fps=fps,
                    width_px=cam.width_px,
                    height_px=cam.height_px,
                    escortee_identity=spec.escortee_identity,
                    venue_kind=spec.venue_kind,
                    script=_script_records(spec),
                    frames=records,
                ),
            )
            entries.append(
                SequenceEntry(
                    name=item.name,
                    split=item.split,
                    frames=len(records),
                    escortee_identity=spec.escortee_identity,
                    venue_kind=spec.venue_kind,
                )
            )
    manifest = Manifest(
        format=FORMAT_NAME,
        format_version=FORMAT_VERSION,
        generator=render_generator(),
        seed=seed,
        fps=fps,
        width_px=cam.width_px,
        height_px=cam.height_px,
        camera=CameraRecord.of(cam),
        splits={s: [e.name for e in entries if e.split == s] for s in SPLITS},
        identity_ranges={s: IDENTITY_SPLITS[s] for s in SPLITS},
        sequences=entries,
    )
    path = out / "manifest.json"
    write_json(path, manifest)
    return path
