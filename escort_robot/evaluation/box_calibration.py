"""Measure a detector's box calibration on a labelled split (tracking/calibration.py).

A detector's box need not put its edges on a person's head and feet, nor be as wide as
the labels' box of them; the tracker ranges with both (geometry.BoxBias). Per labelled
person the detector found (its box the best match of the label's visible box, IoU >=
MATCH_IOU), over people nobody else hides (their visible box the whole of their amodal
box inside the image, IoU >= UNHIDDEN_IOU):

- insets, from people wholly in view at INSET_RANGE_M (the escortee's following range;
  nearer they are cut, farther the network's edges differ, docs/tracking.md): with the
  amodal box's height T, top = (det.y1 - full.y1) / T, bottom = (full.y2 - det.y2) / T;
- width, from people cut at head and feet but at neither side (the close escortee, whom
  the width range serves): the detector's box width over the width, in pixels, of a
  one-metre-wide box at the person's near side (their position from the label's distance
  and the box's bearing, geometry.RearCamera.position_from_distance);

each the median over its people. Too few of either is an error, not a guess.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from escort_robot.config import RANGE_OFFSET_M
from escort_robot.tracking.calibration import BoxCalibration
from escort_robot.tracking.geometry import BoxBias, GeometryError, RearCamera
from escort_robot.types import BoxPx
from escort_robot.world.dataset_format import load_frame, read_manifest, read_sequence

MATCH_IOU = 0.5
UNHIDDEN_IOU = 0.9
INSET_RANGE_M = (2.5, 3.5)
MIN_PEOPLE = 30  # per figure
ASSUMED_HEIGHT_M = 1.7  # only the mid-height of a person cut at head and feet needs it
EDGE_PX = 2.0  # an amodal edge this far inside the image is in view

Detector = Callable[[np.ndarray], Sequence[BoxPx]]


class CalibrationMeasureError(ValueError):
    """Not enough to measure on, or no camera in the dataset: one line saying why."""


@dataclass(frozen=True)
class Measured:
    calibration: BoxCalibration
    inset_people: int
    width_people: int
    frames: int


def _iou(a: BoxPx, b: BoxPx) -> float:
    ix = max(0.0, min(a.x2_px, b.x2_px) - max(a.x1_px, b.x1_px))
    iy = max(0.0, min(a.y2_px, b.y2_px) - max(a.y1_px, b.y1_px))
    inter = ix * iy
    union = a.width_px * a.height_px + b.width_px * b.height_px - inter
    return inter / union if union > 0 else 0.0


def measure_box_calibration(
    data_root: Path | str,
    detect: Detector,
    split: str = "test",
    max_sequences: int | None = None,
    every: int = 6,
    source: str = "",
    min_people: int = MIN_PEOPLE,
) -> Measured:
    """The calibration of ``detect`` (frame -> boxes in the frame's pixels) on ``split``."""
    manifest = read_manifest(data_root)
    if manifest.camera is None:
        raise CalibrationMeasureError(f"{data_root}: the manifest records no camera")
    rec = manifest.camera
    cam = RearCamera(
        width_px=rec.width_px,
        height_px=rec.height_px,
        fx_px=rec.fx_px,
        fy_px=rec.fy_px,
        cx_px=rec.cx_px,
        cy_px=rec.cy_px,
        height_m=rec.height_m,
        pitch_rad=math.radians(rec.pitch_deg),
        offset_x_m=rec.offset_x_m,
    )
    unit = replace(cam, box_bias=BoxBias(width_m=1.0))  # a one-metre-wide box
    w, h = float(rec.width_px), float(rec.height_px)
    tops: list[float] = []
    bottoms: list[float] = []
    widths: list[float] = []
    frames = 0
    names = manifest.sequences_in(split)[:max_sequences]
    if not names:
        raise CalibrationMeasureError(f"{data_root}: no sequences in the {split!r} split")
    for name in names:
        ann = read_sequence(data_root, name)
        for frame in ann.frames[:: max(every, 1)]:
            labels = frame.to_labels()
            found = list(detect(load_frame(data_root, name, frame)))
            frames += 1
            for person in labels.people:
                if person.box is None or person.full_box is None or not found:
                    continue
                full = person.full_box
                inside = cam.clip(full)
                if inside is None or _iou(person.box, inside) < UNHIDDEN_IOU:
                    continue  # someone (or something) hides part of them
                det = max(found, key=lambda d: _iou(d, person.box))  # type: ignore[arg-type]
                if _iou(det, person.box) < MATCH_IOU:
                    continue
                whole = full.y1_px > EDGE_PX and full.y2_px < h - EDGE_PX
                sides_in = full.x1_px > EDGE_PX and full.x2_px < w - EDGE_PX
                lo, hi = INSET_RANGE_M
                if whole and sides_in and lo <= person.distance_m <= hi:
                    t = full.y2_px - full.y1_px
                    tops.append((det.y1_px - full.y1_px) / t)
                    bottoms.append((full.y2_px - det.y2_px) / t)
                elif full.y1_px < 0.0 and full.y2_px > h and sides_in:
                    try:
                        x, y = cam.position_from_distance(inside, person.distance_m)
                        metre = unit.project_person(x, y, ASSUMED_HEIGHT_M, RANGE_OFFSET_M)
                    except GeometryError:
                        continue
                    widths.append(det.width_px / metre.width_px)
    if len(tops) < min_people or len(widths) < min_people:
        raise CalibrationMeasureError(
            f"{data_root} ({split}, {len(names)} sequences, every {every}th frame): "
            f"{len(tops)} people wholly in view at {INSET_RANGE_M[0]}-{INSET_RANGE_M[1]} m "
            f"and {len(widths)} cut at head and feet were found; at least {min_people} "
            "of each are needed (more sequences, or a smaller --every)"
        )
    # Clamped into what BoxBias takes: a detector drawing past the head reads as 0.
    top = float(np.clip(np.median(tops), 0.0, 0.39))
    bottom = float(np.clip(np.median(bottoms), 0.0, 0.39))
    width = float(np.clip(np.median(widths), 0.1, 1.5))
    cal = BoxCalibration(top, bottom, width, source)
    return Measured(cal, inset_people=len(tops), width_people=len(widths), frames=frames)
