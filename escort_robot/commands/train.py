"""`escort-robot train detector|reid|action`: train the EscortE network's parts.

    escort-robot train detector --data DIR | --synthetic  --out DIR  [--steps N ...]
    escort-robot train reid     --data DIR | --synthetic  --out DIR  --init DETECTOR_DIR
    escort-robot train action   --data DIR | --synthetic  --out DIR  --init DETECTOR_DIR

Every run writes ``OUT/best/`` (the weights with the best dev evaluation), ``OUT/last/``
(resumable: weights, optimizer, step, RNG states), ``OUT/curve.json`` (evaluations
against CPU-minutes), ``OUT/log.jsonl`` and ``OUT/run.json``. ``--resume`` continues a
killed run to the same ``--steps``. The same command runs under ``torchrun
--nproc-per-node N`` with DistributedDataParallel (gloo on CPU, nccl on CUDA).
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from escort_robot.cli import UsageError
from escort_robot.commands.outputs import output_folder
from escort_robot.training.feature_names import ACTION_FEATURES, EXTRA_FEATURES, FEATURES

log = logging.getLogger(__name__)

TASKS = ("detector", "reid", "action")


def register(sub: Any) -> None:
    parser = sub.add_parser("train", help="train the detector, the ReID head or the action head")
    tsub = parser.add_subparsers(dest="train_command", metavar="PART")
    tsub.required = True
    det = tsub.add_parser("detector", help="backbone + dense person head (AP50 on dev)")
    _common(det, steps=2000, batch=8, lr=1e-3, eval_every=200)
    det.add_argument(
        "--depth",
        type=int,
        default=None,
        help="encoder layers (default 6; with --init the init's, or fewer: keep its first N)",
    )
    det.add_argument("--hidden", type=int, default=192, help="token width (default 192)")
    det.add_argument("--heads", type=int, default=3, help="attention heads (default 3)")
    det.add_argument("--mlp", type=int, default=768, help="MLP width of each layer")
    det.add_argument(
        "--det-tokens",
        type=int,
        default=0,
        help="YOLOS detection tokens trained with the Hungarian set loss (default 0: dense only)",
    )
    det.add_argument(
        "--stem-width",
        type=int,
        default=0,
        help="convolutional stem beside the patch projection, W/2W/4W channels (default 0: "
        "none); with --init of a stem-less detector the stem is added, starting at zero",
    )
    det.add_argument("--eval-frames", type=int, default=300, help="dev frames per evaluation")
    det.add_argument(
        "--synthetic-refresh-steps",
        type=int,
        default=1000,
        help="--synthetic: render fresh training sequences every this many steps (0: never)",
    )
    det.add_argument(
        "--freeze-backbone",
        action="store_true",
        help="with --init: train the dense head alone, the init's backbone unchanged, so its "
        "ReID and action heads still fit (a venue detector; docs/venue-adaptation.md)",
    )
    det.add_argument("--no-augment", action="store_true", help="no flips or lighting jitter")
    det.add_argument(
        "--zoom", type=float, default=0.0, help="scale jitter: zoom by 1/(1+Z)..1+Z (default 0)"
    )
    det.set_defaults(func=run_train, task="detector")

    reid = tsub.add_parser("reid", help="ReID embedding head, batch-hard triplet loss")
    _common(reid, steps=2000, batch=0, lr=1e-3, eval_every=250)
    _features(reid, "tokens,colour")
    reid.add_argument("-P", "--identities-per-batch", type=int, default=16)
    reid.add_argument("-K", "--crops-per-identity", type=int, default=4)
    reid.add_argument("--margin", type=float, default=1.0, help="triplet margin (default 1)")
    reid.add_argument(
        "--wrong-person-cost",
        type=float,
        default=1.0,
        help="calibrate the threshold so a wrong person costs this many misses (default 1: "
        "the paper's precision)",
    )
    reid.set_defaults(func=run_train, task="reid")

    action = tsub.add_parser("action", help="action head on ground-truth subject windows")
    _common(action, steps=2000, batch=32, lr=5e-4, eval_every=250)
    _features(action, "tokens,colour,geometry")
    action.add_argument("--window", type=int, default=60, help="frames per window (w = 60)")
    action.add_argument(
        "--boxes",
        choices=("truth", "detected"),
        default="truth",
        help="geometry from the labels' boxes or from the --init detector's (default truth)",
    )
    action.add_argument(
        "--geometry-filter",
        type=_alpha_beta,
        default=None,
        metavar="ALPHA,BETA",
        help="the head smooths the box part of its inputs with this alpha-beta filter "
        "(training and run time alike; default: raw boxes)",
    )
    action.set_defaults(func=run_train, task="action")

    report = tsub.add_parser(
        "report", help="curves (vs CPU-minutes) and a table of finished or running runs"
    )
    report.add_argument("runs", nargs="+", type=Path, help="`train ... --out` folders")
    report.add_argument(
        "--out", type=output_folder, required=True, help="folder for the PNG and table"
    )
    report.add_argument("--name", default="training-curves", help="file stem (default %(default)s)")
    report.set_defaults(func=run_report)


def run_report(args: argparse.Namespace) -> int:
    from escort_robot.training.report import ReportError, load_run, markdown_table, plot_runs

    try:
        runs = [load_run(folder) for folder in args.runs]
    except ReportError as exc:
        raise UsageError(str(exc)) from None
    png = plot_runs(runs, args.out / f"{args.name}.png")
    table = markdown_table(runs)
    (args.out / f"{args.name}.md").write_text(table)
    print(table, end="")
    print(f"wrote {png} and {args.out / (args.name + '.md')}")
    return 0


def _alpha_beta(text: str) -> tuple[float, float]:
    """ALPHA,BETA text ("0.2,0.01") -> (0.2, 0.01), checked as the head's spec checks it."""
    from escort_robot.perception.action_head import geometry_filter_values

    try:
        return geometry_filter_values(text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _common(p: argparse.ArgumentParser, steps: int, batch: int, lr: float, eval_every: int) -> None:
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument(
        "--data",
        type=Path,
        action="append",
        help="a dataset folder (manifest.json, splits); detector: repeat it to train on "
        "several (pseudo-labelled venue footage beside synthetic data)",
    )
    src.add_argument("--synthetic", action="store_true", help="render frames on the fly")
    p.add_argument("--synthetic-seed", type=int, default=0, help="seed of the synthetic world")
    p.add_argument(
        "--synthetic-sequences",
        type=int,
        default=0,
        help="sequences per split to render (0: the task's default)",
    )
    p.add_argument("--size", default="320x192", help="model input WxH (default 320x192)")
    p.add_argument("--out", type=output_folder, required=True, help="output folder")
    p.add_argument("--steps", type=int, default=steps, help=f"optimizer steps (default {steps})")
    if batch:
        p.add_argument("--batch-size", type=int, default=batch, help=f"per process ({batch})")
    p.add_argument("--lr", type=float, default=lr, help=f"peak learning rate ({lr:g})")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--eval-every", type=int, default=eval_every, help="steps between evaluations")
    p.add_argument("--checkpoint-minutes", type=float, default=5.0)
    p.add_argument("--resume", action="store_true", help="continue OUT/last")
    p.add_argument(
        "--stop-at-step",
        type=int,
        default=0,
        help="end after this step, the schedule still that of --steps (resume later)",
    )
    p.add_argument("--threads", type=int, help="torch threads (default: free cores)")
    p.add_argument("--precision", default="auto", choices=("auto", "bf16", "fp32"))
    p.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"))
    p.add_argument(
        "--init",
        type=Path,
        help="detector: a Hugging Face YOLOS folder or our checkpoint; reid/action: the "
        "trained detector folder whose backbone gives the person vectors",
    )


def _features(p: argparse.ArgumentParser, default: str) -> None:
    p.add_argument(
        "--cache",
        type=Path,
        help="folder for the person vectors computed once per split (default OUT/cache)",
    )
    p.add_argument(
        "--features",
        default=default,
        help=f"person-vector parts, comma-separated from {','.join(FEATURES)} (default {default})",
    )


def parse_size(text: str) -> tuple[int, int]:
    """'320x192' -> (height, width)."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise UsageError(f"--size {text!r}: expected WIDTHxHEIGHT, e.g. 320x192") from None
    if w < 16 or h < 16:
        raise UsageError(f"--size {text!r}: both sides must be at least 16 pixels")
    return h, w


def parse_features(text: str, extras_allowed: bool = False) -> tuple[str, ...]:
    parts = tuple(p.strip() for p in text.split(",") if p.strip())
    allowed = FEATURES + (ACTION_FEATURES + EXTRA_FEATURES if extras_allowed else ())
    bad = [p for p in parts if p not in allowed]
    if bad or not any(p in FEATURES for p in parts):
        raise UsageError(
            f"--features {text!r}: choose from {', '.join(allowed)} (at least one of "
            f"{', '.join(FEATURES)})"
        )
    return parts


def run_train(args: argparse.Namespace) -> int:
    run(args)
    return 0


def run(args: argparse.Namespace) -> Any:
    """Train what ``args`` asks for; returns the trained module (for tests and launchers)."""
    from escort_robot.training.runner import train_from_args

    size_hw = parse_size(args.size)
    features: tuple[str, ...] = ()
    if args.task != "detector":
        features = parse_features(args.features, extras_allowed=args.task == "action")
    try:
        return train_from_args(args, size_hw, features)
    except (ValueError, FileNotFoundError) as exc:
        raise UsageError(str(exc)) from exc


def build_parser() -> argparse.ArgumentParser:
    """A parser with just `train` (``python -m escort_robot.commands.train ...``)."""
    parser = argparse.ArgumentParser(prog="escort-robot")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(["train", *(argv if argv is not None else sys.argv[1:])])
    logging.basicConfig(
        level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    try:
        return run_train(args)
    except UsageError as exc:
        print(f"escort-robot train: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
