"""`escort-robot export`: a model folder with ONNX files (fp32 and dynamic int8).

    escort-robot export --model DIR --out DIR [--no-int8] [--data DIR [--split S]]
    escort-robot export --detector RUN --reid RUN --action RUN --out DIR ...

The second form first assembles a model folder from three `escort-robot train` runs
(their best/ weights). With ``--data``, the int8 model's accuracy is measured against
torch fp32 on the split (``--max-sequences`` / ``--max-frames`` bound the cost). The
report (ORT-vs-torch output differences, int8 deltas) is printed and written to
OUT/export.json. ``--nms-iou X`` sets how the dense head's maps become people (0: the
heatmap's 3x3 peaks; X in (0, 1): every cell's box through NMS at IoU X) and
``--person-score S`` the heat from which a box is a person; neither changes a weight.
Format: docs/model-format.md.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any

from escort_robot.cli import UsageError
from escort_robot.commands.outputs import output_folder

log = logging.getLogger(__name__)


def register(sub: Any) -> None:
    p = sub.add_parser("export", help="ONNX (fp32 + int8) model folder for the fast CPU path")
    p.add_argument("--model", type=Path, help="model folder (model.json)")
    p.add_argument("--detector", type=Path, help="a `train detector` run (with --reid, --action)")
    p.add_argument("--reid", type=Path, help="a `train reid` run")
    p.add_argument("--action", type=Path, help="a `train action` run")
    p.add_argument("--out", type=output_folder, required=True, help="output model folder")
    p.add_argument("--no-int8", action="store_true", help="skip dynamic int8 quantisation")
    p.add_argument("--data", type=Path, help="dataset: measure int8 accuracy against torch")
    p.add_argument("--split", default="dev", choices=("train", "dev", "test"))
    p.add_argument("--max-sequences", type=int, default=4)
    p.add_argument("--max-frames", type=int, default=None)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument(
        "--nms-iou",
        type=float,
        default=None,
        help="dense head decoding: 0 keeps the heatmap's 3x3 peaks, X in (0, 1) every "
        "cell's box through NMS at IoU X (default: as the model has it)",
    )
    p.add_argument(
        "--person-score",
        type=float,
        default=None,
        help="the heat from which a decoded box is a person at run time, unless a venue "
        "sets perception.min_person_score (default: as the model has it)",
    )
    p.set_defaults(func=run_export)


def run_export(args: argparse.Namespace) -> int:
    from escort_robot.perception.checkpoint import CheckpointError
    from escort_robot.perception.export import assemble_model_dir
    from escort_robot.perception.onnx_backend import export_model_dir
    from escort_robot.world.dataset_format import DatasetFormatError

    runs = (args.detector, args.reid, args.action)
    if args.model is not None and any(r is not None for r in runs):
        raise UsageError("give --model, or --detector/--reid/--action, not both")
    if args.model is None and not all(r is not None for r in runs):
        raise UsageError("give --model DIR, or all of --detector, --reid and --action")
    if args.data is not None and args.no_int8:
        raise UsageError("--data measures the int8 model: drop --no-int8")
    try:
        model = args.model
        if model is None:
            assemble_model_dir(args.out, args.detector, args.reid, args.action)
            model = args.out
        report = export_model_dir(
            model,
            args.out,
            int8=not args.no_int8,
            nms_iou=args.nms_iou,
            person_score=args.person_score,
        )
        if args.data is not None:
            from escort_robot.evaluation.evaluate import compare_backends
            from escort_robot.evaluation.harness import EvalConfig

            config = EvalConfig(
                split=args.split, max_sequences=args.max_sequences, max_frames=args.max_frames
            )
            report["int8_accuracy"] = compare_backends(
                args.out, args.data, config, threads=args.threads
            )
    except (CheckpointError, DatasetFormatError, ValueError, FileNotFoundError) as exc:
        raise UsageError(str(exc)) from exc
    report["box_calibration"] = _carry_box_calibration(args.model, args.out)
    text = json.dumps(report, indent=2)
    (args.out / "export.json").write_text(text + "\n")
    print(text)
    return 0


def _carry_box_calibration(model: Path | None, out: Path) -> str | None:
    """Copy the model folder's box calibration: the same weights draw the same boxes,
    and without it the tracker would range with the configuration's defaults. A model
    assembled from training runs has new boxes, so none is carried: say how to measure
    one."""
    import shutil

    from escort_robot.tracking.calibration import CALIBRATION_FILE

    src, dst = (None if model is None else model / CALIBRATION_FILE), out / CALIBRATION_FILE
    if src is not None and src.is_file():
        if src.resolve() != dst.resolve():
            shutil.copyfile(src, dst)
        return CALIBRATION_FILE
    log.warning(
        "%s has no %s: the tracker ranges its boxes with the configuration's tracking.* "
        "insets; measure them with `escort-robot models calibrate-boxes --model %s --sim 16 "
        "--write`",
        out,
        CALIBRATION_FILE,
        out,
    )
    return None
