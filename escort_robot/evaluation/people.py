"""Person detection on a labelled split as the robot runs it: recall, false boxes, AP50.

The metrics a team reads on its own (pseudo-labelled) footage, where only people's
boxes are labels (docs/venue-adaptation.md). Per frame, the detections at the robot's
operating score (the pipeline's person score) are matched greedily, best score first,
to the labelled boxes (IoU >= 0.5):

- a detection on a *sure* person is a hit (one per person; a second one is false);
- a detection on a *doubtful* person (one teacher only, a flicker: docs/dataset-format.md)
  or on a "difficult" one (visible fraction < 0.3, synthetic data) is neither;
- any other detection is a **false box**.

``recall`` = hits / sure people; ``false_boxes_per_frame`` = false boxes / frames;
``ap50`` is VOC's all-point AP over every detection down to score 0.05, the same
definition as training's (``escort_robot.training.metrics``), doubtful people ignored.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from escort_robot.perception.box_ops import pairwise_iou
from escort_robot.training.metrics import ImageDetections, ImageTruth, average_precision

AP_MIN_SCORE = 0.05
MATCH_IOU = 0.5
DIFFICULT_VISIBLE_FRACTION = 0.3


HIT, ON_DOUBTFUL, FALSE = "hit", "doubtful", "false"  # how a detection counts


def frame_kinds(
    boxes: torch.Tensor, scores: torch.Tensor, sure: torch.Tensor, ignored: torch.Tensor
) -> tuple[list[str], torch.Tensor]:
    """How each of one frame's detections [N, 4] counts against sure [S, 4] and ignored
    [D, 4] people (all in the same unit), in the detections' own order (HIT, ON_DOUBTFUL
    or FALSE), and which sure people [S] were found."""
    order = scores.argsort(descending=True).tolist()
    taken = torch.zeros(sure.shape[0], dtype=torch.bool)
    kinds = [FALSE] * boxes.shape[0]
    iou_s = pairwise_iou(boxes, sure)[0] if sure.numel() and boxes.numel() else None
    iou_d = pairwise_iou(boxes, ignored)[0] if ignored.numel() and boxes.numel() else None
    for k in order:
        if iou_s is not None:
            free = torch.where(taken, torch.zeros_like(iou_s[k]), iou_s[k])
            j = int(free.argmax())
            if float(free[j]) >= MATCH_IOU:
                taken[j] = True
                kinds[k] = HIT
                continue
        if iou_d is not None and float(iou_d[k].max()) >= MATCH_IOU:
            kinds[k] = ON_DOUBTFUL
    return kinds, taken


def match_frame(
    boxes: torch.Tensor, scores: torch.Tensor, sure: torch.Tensor, ignored: torch.Tensor
) -> tuple[int, int]:
    """(hits, false boxes) of one frame's detections (see :func:`frame_kinds`)."""
    kinds, _ = frame_kinds(boxes, scores, sure, ignored)
    return kinds.count(HIT), kinds.count(FALSE)


def evaluate_people(
    detect: Callable[[np.ndarray], tuple[torch.Tensor, torch.Tensor]],
    operating_score: float,
    root: Path,
    split: str,
    max_frames: int | None = None,
    every: int = 1,
    progress: Callable[[Any], Any] | None = None,
    start_sequence: Callable[[], None] | None = None,
    review: Path | None = None,
    review_every: int = 25,
) -> dict[str, Any]:
    """The module docstring's metrics; ``detect``: BGR frame -> (boxes px [N, 4], scores
    [N]) down to AP_MIN_SCORE; ``start_sequence`` is called before each sequence's first
    frame (a detector that carries boxes from frame to frame forgets them).

    ``review``: a folder for every ``review_every``-th evaluated frame of each sequence
    drawn with its detections coloured by how they counted (viz.overlay.draw_review),
    and ``review.json`` listing each drawn frame's false boxes and missed people, so
    that a person can tell a false box from a person the teachers did not agree on.
    """
    from escort_robot.world.dataset_format import load_frame, read_manifest, read_sequence

    manifest = read_manifest(root)
    names = manifest.sequences_in(split)
    if not names:
        raise ValueError(f"{root}: the {split!r} split has no sequences")
    todo: list[tuple[str, Any]] = []
    for name in names:
        seq = read_sequence(root, name)
        todo.extend((name, frame) for frame in seq.frames[::every])
    todo = todo[:max_frames]
    dets: list[ImageDetections] = []
    truths: list[ImageTruth] = []
    hits = false = sure_total = 0
    per_sequence: dict[str, dict[str, int]] = {}
    times: list[float] = []
    if review_every < 1:
        raise ValueError(f"review_every {review_every}: must be >= 1")
    seen: dict[str, int] = {}
    reviewed: list[dict[str, Any]] = []
    if review is not None:
        review.mkdir(parents=True, exist_ok=True)
    iterable = progress(todo) if progress is not None else todo
    current: str | None = None
    for name, frame in iterable:
        if name != current and start_sequence is not None:
            start_sequence()
        current = name
        image = load_frame(root, name, frame)
        t0 = time.perf_counter()
        boxes, scores = detect(image)
        times.append(time.perf_counter() - t0)
        people = [p for p in frame.people if p.box is not None]
        gt = torch.tensor([p.box for p in people], dtype=torch.float32).reshape(-1, 4)
        ignore = torch.tensor(
            [p.doubtful or p.visible_fraction < DIFFICULT_VISIBLE_FRACTION for p in people],
            dtype=torch.bool,
        )
        dets.append(ImageDetections(boxes, scores))
        truths.append(ImageTruth(gt, ignore))
        keep = scores >= operating_score
        kinds, found = frame_kinds(boxes[keep], scores[keep], gt[~ignore], gt[ignore])
        h, f = kinds.count(HIT), kinds.count(FALSE)
        n_sure = int((~ignore).sum())
        if review is not None and seen.get(name, 0) % review_every == 0:
            reviewed.append(
                _review_frame(
                    review, name, frame.index, image, boxes[keep], scores[keep], kinds,
                    gt[~ignore][~found], gt[ignore],
                )
            )  # fmt: skip
        seen[name] = seen.get(name, 0) + 1
        hits, false, sure_total = hits + h, false + f, sure_total + n_sure
        row = per_sequence.setdefault(name, {"frames": 0, "sure": 0, "hits": 0, "false": 0})
        row["frames"] += 1
        row["sure"] += n_sure
        row["hits"] += h
        row["false"] += f
    ap = average_precision(dets, truths, MATCH_IOU)
    if review is not None:
        (review / "review.json").write_text(
            json.dumps({"operating_score": operating_score, "frames": reviewed}, indent=1) + "\n"
        )
    n = len(todo)
    ms = np.array(times) * 1000
    return {
        "split": split,
        "frames": n,
        "sure_people": sure_total,
        "recall": hits / sure_total if sure_total else None,
        "false_boxes_per_frame": false / n if n else None,
        "ap50": ap.ap,
        "operating_score": operating_score,
        "ms_per_frame_p50": float(np.percentile(ms, 50)) if n else None,
        "per_sequence": per_sequence,
    }


def _review_frame(
    folder: Path,
    sequence: str,
    index: int,
    image: np.ndarray,
    boxes: torch.Tensor,
    scores: torch.Tensor,
    kinds: list[str],
    missed: torch.Tensor,
    doubtful: torch.Tensor,
) -> dict[str, Any]:
    """Write one reviewed frame's picture; its row of review.json."""
    import cv2

    from escort_robot.viz.overlay import draw_review

    name = f"{sequence}_{index:06d}.png"
    picture = draw_review(image, boxes.tolist(), kinds, missed.tolist(), doubtful.tolist())
    if not cv2.imwrite(str(folder / name), picture):
        raise OSError(f"{folder / name}: could not be written")
    false = [
        [*(round(v, 1) for v in box), round(float(score), 3)]
        for box, score, kind in zip(boxes.tolist(), scores.tolist(), kinds, strict=True)
        if kind == FALSE
    ]
    return {
        "image": name,
        "sequence": sequence,
        "frame": index,
        "false_boxes": false,  # numbered 1.. in the picture, in this order
        "missed_people": [[round(v, 1) for v in box] for box in missed.tolist()],
        "hits": kinds.count(HIT),
    }
