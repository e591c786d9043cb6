"""`escort-robot dataset render`: write a synthetic escort dataset to disk.

    escort-robot dataset render --out DIR --sequences N --seed S [--size WxH]
                                [--frames-per-sequence N] [--fps F] [--quality Q]
                                [--splits train,dev,test] [--max-per-split N]
    escort-robot dataset merge --out DIR SRC [SRC ...] [--copy]

The format is documented in docs/dataset-format.md (escort_robot.sim.dataset_format).
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from escort_robot.cli import UsageError

_SIZE = re.compile(r"^\s*(\d+)\s*[xX]\s*(\d+)\s*$")


def parse_size(text: str) -> tuple[int, int]:
    """'640x360' -> (640, 360); a clear UsageError otherwise."""
    m = _SIZE.match(text)
    if m is None:
        raise UsageError(f"--size must be WIDTHxHEIGHT in pixels, e.g. 640x360 (got {text!r})")
    w, h = int(m.group(1)), int(m.group(2))
    if not (32 <= w <= 4096 and 32 <= h <= 4096):
        raise UsageError(f"--size {w}x{h}: width and height must each be between 32 and 4096")
    return w, h


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "dataset",
        help="render synthetic escort datasets",
        description="Synthetic escort datasets in the on-disk format of docs/dataset-format.md.",
    )
    sub = parser.add_subparsers(dest="dataset_command", metavar="ACTION")
    sub.required = True
    render = sub.add_parser(
        "render",
        help="render sequences (JPEG frames + annotations.json) and a manifest",
        description=(
            "Render N sequences of a robot escorting a person through a synthetic venue, "
            "split 250/49/60 by identity into train/dev/test."
        ),
    )
    render.add_argument(
        "--out", required=True, type=Path, metavar="DIR", help="new or empty folder"
    )
    render.add_argument(
        "--sequences", required=True, type=int, metavar="N", help="number of sequences"
    )
    render.add_argument(
        "--seed", required=True, type=int, metavar="S", help="same seed, same dataset"
    )
    render.add_argument(
        "--size", default="640x360", metavar="WxH", help="frame size (default 640x360)"
    )
    render.add_argument(
        "--frames-per-sequence",
        type=int,
        default=240,
        metavar="N",
        help="frames per sequence (default 240)",
    )
    render.add_argument("--fps", type=float, default=30.0, help="frame rate (default 30)")
    render.add_argument(
        "--quality", type=int, default=90, metavar="Q", help="JPEG quality 1-100 (default 90)"
    )
    render.add_argument(
        "--splits",
        default=None,
        metavar="LIST",
        help=(
            "render only these splits, comma-separated (e.g. test); each sequence is "
            "the same as in a full render (default: all)"
        ),
    )
    render.add_argument(
        "--max-per-split",
        type=int,
        default=None,
        metavar="N",
        help="render only the first N sequences of each split (same as in a full render)",
    )
    render.add_argument("--no-progress", action="store_true", help="no progress bar")
    render.set_defaults(func=run_render)

    merge = sub.add_parser(
        "merge",
        help="merge dataset folders into one (frames linked, not copied)",
        description=(
            "Merge datasets of this format into one: the union of their splits (e.g. renders "
            "with other seeds as more training data for the same test split). Frames are "
            "linked to the sources' folders unless --copy; the first source's sequences keep "
            "their names, source k's are prefixed srcK_. Refused: different frame rates, "
            "sizes, cameras or identity ranges, and an escortee in two splits."
        ),
    )
    merge.add_argument("--out", required=True, type=Path, metavar="DIR", help="new or empty folder")
    merge.add_argument(
        "sources", nargs="+", type=Path, metavar="SRC", help="dataset folders (manifest.json)"
    )
    merge.add_argument(
        "--copy", action="store_true", help="copy the frames instead of linking to them"
    )
    merge.add_argument("--no-progress", action="store_true", help="no progress bar")
    merge.set_defaults(func=run_merge)


def run_render(args: argparse.Namespace) -> int:
    from escort_robot.sim.dataset_format import read_manifest, require_empty_folder
    from escort_robot.sim.dataset_writer import render_dataset

    size = parse_size(args.size)
    if args.sequences < 1:
        raise UsageError(f"--sequences must be at least 1 (got {args.sequences})")
    if args.frames_per_sequence < 1:
        raise UsageError(
            f"--frames-per-sequence must be at least 1 (got {args.frames_per_sequence})"
        )
    if not 1 <= args.quality <= 100:
        raise UsageError(f"--quality must be between 1 and 100 (got {args.quality})")
    if not 1.0 <= args.fps <= 240.0:
        raise UsageError(f"--fps must be between 1 and 240 (got {args.fps})")
    splits = None
    if args.splits is not None:
        splits = tuple(s.strip() for s in args.splits.split(",") if s.strip())
        bad = [s for s in splits if s not in ("train", "dev", "test")]
        if bad or not splits:
            raise UsageError(
                f"--splits must list train, dev and/or test, comma-separated (got {args.splits!r})"
            )
    if args.max_per_split is not None and args.max_per_split < 1:
        raise UsageError(f"--max-per-split must be at least 1 (got {args.max_per_split})")
    out: Path = args.out
    try:
        require_empty_folder(out)
    except FileExistsError as exc:
        raise UsageError(f"--out {exc}") from None
    manifest_path = render_dataset(
        out,
        sequences=args.sequences,
        seed=args.seed,
        size_wh=size,
        frames_per_sequence=args.frames_per_sequence,
        fps=args.fps,
        progress=not args.no_progress,
        jpeg_quality=args.quality,
        splits=splits,
        max_per_split=args.max_per_split,
    )
    manifest = read_manifest(out)
    counts = ", ".join(f"{s} {len(v)}" for s, v in manifest.splits.items())
    print(f"wrote {manifest_path} ({counts} sequences, {size[0]}x{size[1]})")
    return 0


def run_merge(args: argparse.Namespace) -> int:
    from escort_robot.sim.dataset_format import DatasetFormatError, read_manifest
    from escort_robot.sim.dataset_merge import merge_datasets

    try:  # a non-empty --out (every source is one) is refused before anything is written
        manifest_path = merge_datasets(
            args.out, args.sources, copy=args.copy, progress=not args.no_progress
        )
    except (DatasetFormatError, FileExistsError) as exc:
        raise UsageError(str(exc)) from None
    manifest = read_manifest(args.out)
    counts = ", ".join(f"{s} {len(v)}" for s, v in manifest.splits.items())
    print(f"wrote {manifest_path} ({counts} sequences from {len(args.sources)} datasets)")
    return 0
