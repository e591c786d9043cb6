"""How far two real-image teachers agree on footage: the check before trusting their
pseudo-labels (``dataset label`` fuses two teachers where both are fetched).

    python tools/teacher_agreement.py INPUT [INPUT ...] [--teachers A B] [--score S]
        [--iou 0.5] [--every N] [--max-frames N] [--threads N] [--json OUT]

Each INPUT is a video, an image folder or an MCAP recording (as ``escort-robot
detect`` reads them). Per input it prints the frames read, the boxes a frame each
teacher finds (mean, and frames where it finds none), the boxes both find (one-to-one
matches at IoU >= --iou, greedy by IoU), the share of each teacher's boxes the other
confirms, and each teacher's time a frame (p50 / p90, ms). Both teachers must be
fetched (``escort-robot models fetch``) in the store ($ESCORT_ROBOT_MODELS).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from escort_robot.perception.box_ops import pairwise_iou
from escort_robot.perception.supply import SupplyError
from escort_robot.perception.teachers import detector_for
from escort_robot.recording.footage import FootageError, open_footage


def matched(a: torch.Tensor, b: torch.Tensor, iou: float) -> int:
    """One-to-one matches between boxes a [N, 4] and b [M, 4] at IoU >= iou (greedy,
    highest IoU first)."""
    if not len(a) or not len(b):
        return 0
    ious = pairwise_iou(a, b)[0].numpy().copy()
    n = 0
    while True:
        i, j = np.unravel_index(int(ious.argmax()), ious.shape)
        if ious[i, j] < iou:
            return n
        n += 1
        ious[i, :] = -1.0
        ious[:, j] = -1.0


def agreement(path: Path, teachers: dict, iou: float, every: int, max_frames: int | None) -> dict:
    footage = open_footage(path, every=every, max_frames=max_frames)
    names = list(teachers)
    counts: dict[str, list[int]] = {n: [] for n in names}
    times: dict[str, list[float]] = {n: [] for n in names}
    agreed: list[int] = []
    for frame in footage:
        found = {}
        for name, det in teachers.items():
            t0 = time.perf_counter()
            boxes, _ = det(frame.image_bgr)
            times[name].append((time.perf_counter() - t0) * 1e3)
            found[name] = boxes
            counts[name].append(len(boxes))
        agreed.append(matched(found[names[0]], found[names[1]], iou))
    frames = len(agreed)
    both = int(sum(agreed))
    out: dict = {"input": str(path), "frames": frames, "agreed_boxes": both}
    for name in names:
        total = int(sum(counts[name]))
        out[name] = {
            "boxes": total,
            "boxes_per_frame": round(total / max(frames, 1), 2),
            "frames_without_boxes": int(sum(c == 0 for c in counts[name])),
            "confirmed_by_other": round(both / total, 3) if total else None,
            "ms_p50": round(float(np.percentile(times[name], 50)), 1) if frames else None,
            "ms_p90": round(float(np.percentile(times[name], 90)), 1) if frames else None,
        }
    out["agreed_per_frame"] = round(both / max(frames, 1), 2)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("inputs", nargs="+", type=Path)
    p.add_argument("--teachers", nargs=2, default=["ssdlite-person", "centernet-coco"])
    p.add_argument("--score", type=float, default=0.4, help="each teacher's min score")
    p.add_argument("--iou", type=float, default=0.5)
    p.add_argument("--every", type=int, default=1, help="every Nth frame")
    p.add_argument("--max-frames", type=int, default=None)
    p.add_argument("--threads", type=int, default=None, help="ONNX Runtime threads")
    p.add_argument("--json", type=Path, default=None, help="write the figures here too")
    args = p.parse_args(argv)
    try:
        teachers = {n: detector_for(n, args.score, args.threads) for n in args.teachers}
    except (SupplyError, ValueError) as exc:
        print(f"teacher_agreement: {exc}", file=sys.stderr)
        return 2
    a, b = args.teachers
    rows = []
    print(
        f"{'input':44s} {'frames':>6s} {a[:10]:>10s} {b[:10]:>10s} {'agreed':>7s} "
        f"{'%' + a[:8]:>9s} {'%' + b[:8]:>9s} {'ms ' + a[:6]:>10s} {'ms ' + b[:6]:>10s}"
    )
    for path in args.inputs:
        try:
            row = agreement(path, teachers, args.iou, args.every, args.max_frames)
        except FootageError as exc:
            print(f"teacher_agreement: {path}: {exc}", file=sys.stderr)
            return 2
        rows.append(row)

        def pct(v: float | None) -> str:
            return "-" if v is None else f"{100 * v:.0f}%"

        print(
            f"{path.name[:44]:44s} {row['frames']:6d} {row[a]['boxes_per_frame']:10.2f} "
            f"{row[b]['boxes_per_frame']:10.2f} {row['agreed_per_frame']:7.2f} "
            f"{pct(row[a]['confirmed_by_other']):>9s} {pct(row[b]['confirmed_by_other']):>9s} "
            f"{row[a]['ms_p50']:10.1f} {row[b]['ms_p50']:10.1f}",
            flush=True,
        )
    if args.json is not None:
        args.json.write_text(json.dumps({"teachers": args.teachers, "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
