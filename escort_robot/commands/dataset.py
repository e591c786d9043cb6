"""`escort-robot dataset render`: write a synthetic escort dataset to disk.

    escort-robot dataset render --out DIR --sequences N --seed S [--size WxH]
                                [--frames-per-sequence N] [--fps F] [--quality Q]
                                [--splits train,dev,test] [--max-per-split N]
    escort-robot dataset merge --out DIR SRC [SRC ...] [--copy]
    escort-robot dataset label --input VIDEO|FOLDER|MCAP --out DIR [--teacher NAME[,NAME...]]
                               [--split train|dev|test] [--test-fraction F] [--every N]

The format is documented in docs/dataset-format.md (escort_robot.world.dataset_format).
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from escort_robot.cli import UsageError
from escort_robot.commands.outputs import output_folder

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
        "--out", required=True, type=output_folder, metavar="DIR", help="new or empty folder"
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
    merge.add_argument(
        "--out", required=True, type=output_folder, metavar="DIR", help="new or empty folder"
    )
    merge.add_argument(
        "sources", nargs="+", type=Path, metavar="SRC", help="dataset folders (manifest.json)"
    )
    merge.add_argument(
        "--copy", action="store_true", help="copy the frames instead of linking to them"
    )
    merge.add_argument("--no-progress", action="store_true", help="no progress bar")
    merge.set_defaults(func=run_merge)

    label = sub.add_parser(
        "label",
        help="real footage -> a dataset, people boxed by the fetched teachers",
        description=(
            "Pseudo-label a team's own footage (a video, an image folder or a recording) "
            "with the real-image detectors fetched by `escort-robot models fetch`: the "
            "teachers fused (a box at least --agree-min of them found is a person, one "
            "fewer found is doubtful), "
            "identities kept along time by an IoU tracker, doubtful people and frames "
            "marked. The dataset has people labels only (docs/venue-adaptation.md)."
        ),
    )
    label.add_argument("--input", required=True, type=Path, help="video, image folder or .mcap")
    label.add_argument(
        "--out", required=True, type=output_folder, metavar="DIR", help="new or empty folder"
    )
    label.add_argument(
        "--teacher",
        default=None,
        help="teacher network(s), comma-separated (default: every fetched one)",
    )
    label.add_argument("--split", default="train", choices=("train", "dev", "test"))
    label.add_argument(
        "--test-fraction",
        type=float,
        default=0.0,
        help="the last sequences (this share of them) go to the test split (default 0)",
    )
    label.add_argument("--every", type=int, default=1, help="every Nth frame (default 1)")
    label.add_argument("--max-frames", type=int, default=None)
    label.add_argument("--sequence-frames", type=int, default=240, help="frames a sequence")
    label.add_argument("--min-score", type=float, default=0.4, help="teacher score (0.4)")
    label.add_argument(
        "--sure-score",
        type=float,
        default=0.7,
        help="one teacher: from this score a box is not doubtful (0.7)",
    )
    label.add_argument(
        "--agree-min",
        type=int,
        default=2,
        help="several teachers: a box this many found is a person (default 2)",
    )
    label.add_argument("--threads", type=int, default=None)
    label.add_argument("--no-progress", action="store_true", help="no progress bar")
    label.set_defaults(func=run_label)


def run_render(args: argparse.Namespace) -> int:
    from escort_robot.world.dataset_format import read_manifest, require_empty_folder
    from escort_robot.world.dataset_writer import render_dataset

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
    from escort_robot.world.dataset_format import DatasetFormatError, read_manifest
    from escort_robot.world.dataset_merge import merge_datasets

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


def load_teachers(names: list[str] | None, min_score: float, threads: int | None) -> dict:
    """Teacher name -> detector; every fetched one when ``names`` is None."""
    from escort_robot.perception.supply import CATALOGUE, SupplyError, is_fetched
    from escort_robot.perception.teachers import detector_for

    if names is None:
        names = [n for n in sorted(CATALOGUE) if is_fetched(n)]
        if not names:
            raise UsageError(
                "--teacher: no teacher is fetched; run `escort-robot models fetch` "
                "(needs: pip install 'escort-robot[convert]')"
            )
    teachers = {}
    for name in names:
        try:
            teachers[name] = detector_for(name, min_score=min_score, threads=threads)
        except (SupplyError, ValueError) as exc:
            raise UsageError(f"--teacher {name}: {exc}") from None
    return teachers


def run_label(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from escort_robot.recording.footage import FootageError, open_footage
    from escort_robot.training.pseudo_label import LabelConfig, label_footage
    from escort_robot.world.dataset_format import require_empty_folder

    try:
        config = LabelConfig(
            sure_score=args.sure_score,
            agree_min=args.agree_min,
            sequence_frames=args.sequence_frames,
            split=args.split,
            test_fraction=args.test_fraction,
        )
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if not 0.0 <= args.min_score <= 1.0:
        raise UsageError(f"--min-score {args.min_score}: must be in [0, 1]")
    try:
        require_empty_folder(args.out)
    except FileExistsError as exc:
        raise UsageError(f"--out {exc}") from None
    names = None
    if args.teacher:
        names = [n.strip() for n in args.teacher.split(",") if n.strip()]
    teachers = load_teachers(names, args.min_score, args.threads)
    try:
        footage = open_footage(args.input, every=args.every, max_frames=args.max_frames)
    except FootageError as exc:
        raise UsageError(f"--input: {exc}") from None

    def bar(frames):
        return tqdm(frames, total=footage.count, unit="frame", desc="label")

    try:
        report = label_footage(
            ((f.index, f.stamp_s, f.image_bgr) for f in footage),
            teachers,
            args.out,
            footage.fps,
            config,
            progress=None if args.no_progress else bar,
        )
    except FootageError as exc:
        raise UsageError(f"--input: {exc}") from None
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    counts = ", ".join(f"{k} {len(v)}" for k, v in report.splits.items() if v)
    print(
        f"wrote {args.out}/manifest.json: {report.frames} frames in {report.sequences} "
        f"sequence(s) ({counts}); {report.people} people boxes, {report.doubtful_people} "
        f"doubtful; {report.doubtful_frames} doubtful frame(s); teachers "
        f"{', '.join(report.teachers)}"
    )
    if footage.ended_early:
        print(f"warning: {args.input}: {footage.ended_early}; labelled what decoded")
    return 0
