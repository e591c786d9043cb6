"""`escort-robot detect`: the people the robot's perception sees in a team's own footage.

    escort-robot detect --input VIDEO|FOLDER|MCAP --out DIR [--model DIR] [--every N]
                        [--max-frames N] [--score S] [--real-detector auto|on|off]
                        [--no-video] [--no-progress]

Writes ``DIR/detections.json``::

    {"frames": {"<index>": [[x1, y1, x2, y2, score], ...], ...},   # the input's pixels
     "input": ..., "model": ..., "real_detector": true, "summary": {...}}

and the frames with their boxes drawn: ``DIR/annotated.mp4`` for a video or a
recording, ``DIR/frames/<name>`` for an image folder. An image file or a recorded frame
that will not decode is left out, named with a warning and listed in the report's
``skipped`` (name -> why); its index has no entry in ``frames``. This is how a team checks the
robot's eyes at their venue before it drives.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from escort_robot.cli import UsageError
from escort_robot.commands.outputs import output_folder


def register(sub: Any) -> None:
    p = sub.add_parser("detect", help="people in each frame of a video / image folder / MCAP")
    p.add_argument("--input", type=Path, required=True, help="video file, image folder or .mcap")
    p.add_argument("--out", type=output_folder, required=True, help="output folder")
    p.add_argument("--model", default=None, help="model folder (default: the shipped model)")
    p.add_argument("--every", type=int, default=1, help="every Nth frame (default 1)")
    p.add_argument("--max-frames", type=int, default=None, help="stop after N frames")
    p.add_argument("--score", type=float, default=None, help="person score (default: model's)")
    p.add_argument(
        "--real-detector",
        choices=("auto", "on", "off"),
        default="on",
        help="the fetched real-image detector: on (default; an error when it is not "
        "fetched), auto (use it when fetched), off (the synthetic-trained head alone)",
    )
    p.add_argument("--backend", default="auto", help="auto | torch | onnx | onnx-int8")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--no-video", action="store_true", help="write detections.json only")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run_detect)


def draw(image_bgr: np.ndarray, boxes: list[list[float]]) -> np.ndarray:
    """A copy of the frame with each box and its score."""
    import cv2

    out = image_bgr.copy()
    for x1, y1, x2, y2, score in boxes:
        p1, p2 = (round(x1), round(y1)), (round(x2), round(y2))
        cv2.rectangle(out, p1, p2, (0, 200, 255), 2)
        cv2.putText(out, f"{score:.2f}", (p1[0], max(12, p1[1] - 4)), 0, 0.45, (0, 200, 255), 1)
    return out


def run_detect(args: argparse.Namespace) -> int:
    import cv2
    from tqdm import tqdm

    from escort_robot.perception.checkpoint import CheckpointError
    from escort_robot.perception.pipeline import EscortPerception, PipelineConfig
    from escort_robot.recording.footage import FootageError, open_footage
    from escort_robot.shipped import resolve_model

    model = resolve_model(args.model)
    if model is None:
        raise UsageError("--model: no model given and this installation ships none")
    if args.max_frames is not None and args.max_frames < 1:
        raise UsageError(f"--max-frames {args.max_frames}: must be >= 1")
    if args.out.exists() and not args.out.is_dir():
        raise UsageError(f"--out {args.out}: exists and is not a folder")
    try:
        footage = open_footage(
            args.input, every=args.every, max_frames=args.max_frames, skip_bad=True
        )
        config = PipelineConfig(
            backend=args.backend,
            threads=args.threads,
            min_person_score=args.score,
            real_detector=args.real_detector,
        )
        perception = EscortPerception.load(model, config)
    except FootageError as exc:
        raise UsageError(f"--input: {exc}") from exc
    except (CheckpointError, ValueError) as exc:
        raise UsageError(f"--model {model}: {exc}") from exc

    args.out.mkdir(parents=True, exist_ok=True)
    frames: dict[str, list[list[float]]] = {}
    writer: Any = None
    frame_dir = args.out / "frames"
    times: list[float] = []
    warned = 0

    def warn_skipped(write: Any) -> None:  # the frames left out since the last call
        nonlocal warned
        for name in list(footage.skipped)[warned:]:
            write(f"warning: {args.input}: {name}: {footage.skipped[name]}; skipped")
        warned = len(footage.skipped)

    try:
        bar = tqdm(
            footage, total=footage.count, unit="frame", disable=args.no_progress, desc="detect"
        )
        for frame in bar:
            warn_skipped(tqdm.write)
            t0 = time.perf_counter()
            found = perception.detect(frame.image_bgr)
            times.append(time.perf_counter() - t0)
            boxes = [
                [*(round(float(v), 1) for v in box), round(float(score), 4)]
                for box, score in zip(found.boxes_px.tolist(), found.scores.tolist(), strict=True)
            ]
            frames[str(frame.index)] = boxes
            if args.no_video:
                continue
            drawn = draw(frame.image_bgr, boxes)
            if footage.kind == "folder":
                frame_dir.mkdir(exist_ok=True)
                cv2.imwrite(str(frame_dir / frame.name), drawn)
            else:
                if writer is None:
                    h, w = drawn.shape[:2]
                    path = str(args.out / "annotated.mp4")
                    writer = cv2.VideoWriter(
                        path, cv2.VideoWriter.fourcc(*"mp4v"), footage.fps, (w, h)
                    )
                writer.write(drawn)
    except FootageError as exc:
        raise UsageError(f"--input: {exc}") from exc
    finally:
        if writer is not None:
            writer.release()
        # Whatever was detected before a bad frame is kept.
        counts = [len(b) for b in frames.values()]
        ms = np.array(times) * 1000.0 if times else np.zeros(1)
        summary = {
            "frames": len(frames),
            "people_per_frame_mean": float(np.mean(counts)) if counts else 0.0,
            "ms_per_frame_p50": float(np.percentile(ms, 50)),
            "ms_per_frame_p95": float(np.percentile(ms, 95)),
            "skipped": len(footage.skipped),
        }
        report = {
            "input": str(args.input),
            "input_kind": footage.kind,
            "model": str(model),
            "real_detector": perception.uses_real_detector,
            "person_score": perception.person_score,
            "every": args.every,
            "summary": summary,
            "frames": frames,
            "skipped": dict(footage.skipped),
            "ended_early": footage.ended_early,
        }
        (args.out / "detections.json").write_text(json.dumps(report) + "\n")
    warn_skipped(print)  # those after the last frame read
    if footage.ended_early:
        print(f"warning: {args.input}: {footage.ended_early}")
    skipped = f", {len(footage.skipped)} skipped (see 'skipped')" if footage.skipped else ""
    print(
        f"{summary['frames']} frames{skipped}, "
        f"{summary['people_per_frame_mean']:.2f} people a frame, "
        f"{summary['ms_per_frame_p50']:.1f} ms a frame (p50); real-image detector "
        f"{'on' if perception.uses_real_detector else 'OFF'}; wrote {args.out}/detections.json"
    )
    return 0
