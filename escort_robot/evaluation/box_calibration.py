"""Measure a detector's box calibration on a labelled split (tracking/calibration.py).

A detector's box need not put its edges on a person's head and feet, nor be as wide as
the labels' box of them; the tracker ranges with both (geometry.BoxBias). Per labelled
person the detector found (its box the best match of the label's visible box, IoU >=
MATCH_IOU), over people nobody else hides (their visible box the whole of their amodal
box inside the image, IoU >= UNHIDDEN_IOU):

- insets, from people wholly in view: with the amodal box's height T, top = (det.y1 -
  full.y1) / T, bottom = (full.y2 - det.y2) / T. The single pair from those at
  INSET_RANGE_M (the escortee's following range); the insets by scale
  (``insets_by_height``) from all of them, binned by T over the image height in bins of
  HEIGHT_BIN, one knot (median T, median top, median bottom) per bin holding at least
  min_people of them: a network's edges lie past a far person's head and inside a near
  one's (docs/tracking.md, "Insets by scale");
- width, from people cut at head and feet but at neither side (the close escortee, whom
  the width range serves): the detector's box width over the width, in pixels, of a
  one-metre-wide box at the person's near side (their position from the label's distance
  and the box's bearing, geometry.RearCamera.position_from_distance);

each the median over its people. Too few of either is an error, not a guess.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from escort_robot.tracking.calibration import (
    INSET_RANGE_M,
    MIN_PEOPLE,
    BoxCalibration,
    BoxTally,
    LabelledPerson,
)
from escort_robot.tracking.geometry import RearCamera
from escort_robot.types import BoxPx
from escort_robot.world.dataset_format import load_frame, read_manifest, read_sequence

Detector = Callable[[np.ndarray], Sequence[BoxPx]]


class CalibrationMeasureError(ValueError):
    """Not enough to measure on, or no camera in the dataset: one line saying why."""


@dataclass(frozen=True)
class Measured:
    calibration: BoxCalibration
    inset_people: int
    width_people: int
    frames: int

    @classmethod
    def of(cls, tally: BoxTally, source: str, min_people: int = MIN_PEOPLE) -> Measured:
        """The tally's calibration (ValueError when it holds too few people)."""
        cal = tally.calibration(source, min_people)
        return cls(cal, len(tally.tops), len(tally.widths), tally.frames)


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
    tally = BoxTally(cam)
    names = manifest.sequences_in(split)[:max_sequences]
    if not names:
        raise CalibrationMeasureError(f"{data_root}: no sequences in the {split!r} split")
    for name in names:
        ann = read_sequence(data_root, name)
        for frame in ann.frames[:: max(every, 1)]:
            labels = frame.to_labels()
            found = list(detect(load_frame(data_root, name, frame)))
            tally.add(
                found,
                (
                    LabelledPerson(p.box, p.full_box, p.distance_m)
                    for p in labels.people
                    if p.box is not None and p.full_box is not None
                ),
            )
    if not tally.enough(min_people):
        raise CalibrationMeasureError(
            f"{data_root} ({split}, {len(names)} sequences, every {every}th frame): "
            f"{len(tally.tops)} people wholly in view at {INSET_RANGE_M[0]}-"
            f"{INSET_RANGE_M[1]} m and {len(tally.widths)} cut at head and feet were "
            f"found; at least {min_people} of each are needed (more sequences, or a "
            "smaller --every)"
        )
    return Measured.of(tally, source, min_people)
