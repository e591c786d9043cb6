"""A detector's measured box calibration, carried by its model folder.

The range from a box (geometry.py) needs to know where the detector puts its box edges
against a person's head and feet, and how wide it draws a close person
(:class:`~escort_robot.tracking.geometry.BoxBias`). Those are properties of the network,
not of the robot or the venue, so they travel with the network: a model folder may hold
``box_calibration.json``::

    {"format": "escort-robot-box-calibration", "format_version": 2,
     "top_inset_fraction": 0.07, "bottom_inset_fraction": 0.09, "width_m": 0.44,
     "insets_by_height": [[0.25, 0.0, -0.01], [0.45, 0.04, 0.03], [0.75, 0.08, 0.09]],
     "measured_on": "what it was measured on, and how"}

``insets_by_height`` (version 2, optional): the insets by the person's scale, knots of
(person's image height / image height, top, bottom) in ascending height, which the
range interpolates (``BoxBias.by_height``); without it, the two single fractions hold at
every scale. Version 1 files (no knots) are still read.

The ``tracking.box_top_inset_fraction`` / ``box_bottom_inset_fraction`` /
``box_width_m`` keys win when the configuration sets them; left unset (null, the
default), the model's calibration is used, and without one the ideal detector's
(edges on head and feet, :data:`~escort_robot.tracking.geometry.PERSON_WIDTH_M` wide:
what the oracle reports). :func:`box_bias` is that rule.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from escort_robot.config import RANGE_OFFSET_M, TrackingConfig
from escort_robot.tracking.geometry import (
    MAX_INSET_FRACTION,
    MIN_INSET_FRACTION,
    PERSON_WIDTH_M,
    BoxBias,
    GeometryError,
    InsetKnot,
    RearCamera,
)
from escort_robot.types import BoxPx

CALIBRATION_FILE = "box_calibration.json"
FORMAT = "escort-robot-box-calibration"
FORMAT_VERSION = 2
READS_VERSIONS = (1, 2)


class BoxCalibrationError(ValueError):
    """A model folder's box calibration cannot be used: one line naming the file and why."""


@dataclass(frozen=True, slots=True)
class BoxCalibration:
    """Where a detector's box edges lie (fractions of the person's image height T) and
    its box width of a walking adult cut at head and feet (see :class:`BoxBias`)."""

    top_inset_fraction: float
    bottom_inset_fraction: float
    width_m: float
    measured_on: str = ""
    insets_by_height: tuple[InsetKnot, ...] = ()

    def bias(self) -> BoxBias:
        return BoxBias(
            self.top_inset_fraction,
            self.bottom_inset_fraction,
            self.width_m,
            self.insets_by_height,
        )


def read_box_calibration(model_dir: Path | str | None) -> BoxCalibration | None:
    """The calibration in ``model_dir`` (None: no folder, or no calibration file in it).

    Raises :class:`BoxCalibrationError` for a file that is there but unreadable, of
    another format, or with a value outside what :class:`BoxBias` allows.
    """
    if model_dir is None:
        return None
    path = Path(model_dir) / CALIBRATION_FILE
    if not path.is_file():
        return None
    try:
        data: Any = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise BoxCalibrationError(f"{path}: cannot be read as JSON: {exc}") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise BoxCalibrationError(f"{path}: not a box calibration (format must be {FORMAT!r})")
    version = data.get("format_version")
    if isinstance(version, bool) or version not in READS_VERSIONS:
        raise BoxCalibrationError(
            f"{path}: format_version {version!r}, this build reads "
            f"{' and '.join(map(str, READS_VERSIONS))}"
        )
    values: dict[str, float] = {}
    for key in ("top_inset_fraction", "bottom_inset_fraction", "width_m"):
        value = data.get(key)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise BoxCalibrationError(f"{path}: {key} must be a number, got {value!r}")
        if not math.isfinite(value):
            raise BoxCalibrationError(f"{path}: {key} must be finite, got {value!r}")
        values[key] = float(value)
    knots = _knots(path, data.get("insets_by_height", []) if version >= 2 else [])
    allowed = {"format", "format_version", "measured_on", *values}
    if version >= 2:
        allowed.add("insets_by_height")
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise BoxCalibrationError(f"{path}: unknown keys {', '.join(unknown)}")
    cal = BoxCalibration(
        **values, measured_on=str(data.get("measured_on", "")), insets_by_height=knots
    )
    try:
        cal.bias()
    except ValueError as exc:
        raise BoxCalibrationError(f"{path}: {exc}") from None
    return cal


def write_box_calibration(model_dir: Path | str, cal: BoxCalibration) -> Path:
    """Write ``cal`` into ``model_dir`` (checked first); returns the file's path."""
    cal.bias()  # raises ValueError for values BoxBias does not allow
    path = Path(model_dir) / CALIBRATION_FILE
    body = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "top_inset_fraction": round(cal.top_inset_fraction, 4),
        "bottom_inset_fraction": round(cal.bottom_inset_fraction, 4),
        "width_m": round(cal.width_m, 4),
        "insets_by_height": [[round(v, 4) for v in knot] for knot in cal.insets_by_height],
        "measured_on": cal.measured_on,
    }
    path.write_text(json.dumps(body, indent=2) + "\n", encoding="utf-8")
    return path


def _knots(path: Path, raw: Any) -> tuple[InsetKnot, ...]:
    """``insets_by_height`` as knots; BoxBias checks their order and range."""
    if not isinstance(raw, list):
        raise BoxCalibrationError(f"{path}: insets_by_height must be a list, got {raw!r}")
    knots: list[InsetKnot] = []
    for i, knot in enumerate(raw):
        if (
            not isinstance(knot, list)
            or len(knot) != 3
            or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in knot)
            or not all(math.isfinite(v) for v in knot)
        ):
            raise BoxCalibrationError(
                f"{path}: insets_by_height[{i}] must be [height, top, bottom] "
                f"(three finite numbers), got {knot!r}"
            )
        knots.append((float(knot[0]), float(knot[1]), float(knot[2])))
    return tuple(knots)


def box_bias(tracking: TrackingConfig, calibration: BoxCalibration | None = None) -> BoxBias:
    """The box bias the tracker ranges with: each ``tracking.box_*`` key the
    configuration sets, else the model's calibration, else the ideal detector's. An
    inset the configuration sets holds at every scale: the model's insets by height
    are then left out."""
    top, bottom, width = 0.0, 0.0, PERSON_WIDTH_M
    knots: tuple[InsetKnot, ...] = ()
    if calibration is not None:
        top = calibration.top_inset_fraction
        bottom = calibration.bottom_inset_fraction
        width = calibration.width_m
        knots = calibration.insets_by_height
    if tracking.box_top_inset_fraction is not None:
        top, knots = tracking.box_top_inset_fraction, ()
    if tracking.box_bottom_inset_fraction is not None:
        bottom, knots = tracking.box_bottom_inset_fraction, ()
    return BoxBias(
        top,
        bottom,
        width if tracking.box_width_m is None else tracking.box_width_m,
        knots,
    )


# ------------------------------------------------------------- measuring it

MATCH_IOU = 0.5  # a detector's box is a labelled person's from this IoU with their visible box
UNHIDDEN_IOU = 0.9  # their visible box this much of their amodal box inside the image
INSET_RANGE_M = (2.5, 3.5)  # the single pair: people at the escortee's following range
HEIGHT_BIN = 0.1  # of the image height, for the insets by scale
MIN_PEOPLE = 30  # per figure, and per knot
ASSUMED_HEIGHT_M = 1.7  # only the mid-height of a person cut at head and feet needs it
EDGE_PX = 2.0  # an amodal edge this far inside the image is in view


@dataclass(frozen=True, slots=True)
class LabelledPerson:
    """What the measurement needs of one labelled person (camera pixels)."""

    box: BoxPx  # their visible pixels
    full_box: BoxPx  # their unoccluded, unclipped figure
    distance_m: float  # from the base centre


class BoxTally:
    """A detector's boxes against the labels, person by person, frame by frame; the
    calibration is the medians (evaluation/box_calibration.py says which people count
    for what). The same tally serves a labelled split and the simulator's closed loop."""

    def __init__(self, camera: RearCamera) -> None:
        self.camera = camera
        self._unit = replace(camera, box_bias=BoxBias(width_m=1.0))  # a one-metre-wide box
        self.tops: list[float] = []  # wholly in view at INSET_RANGE_M
        self.bottoms: list[float] = []
        self.scaled: list[tuple[float, float, float]] = []  # (T / image height, top, bottom)
        self.widths: list[float] = []  # box width over a one-metre box's, cut at head and feet
        self.frames = 0

    def add(self, found: Sequence[BoxPx], people: Iterable[LabelledPerson]) -> None:
        """One frame: the detector's boxes and the labelled people (camera pixels)."""
        cam = self.camera
        w, h = float(cam.width_px), float(cam.height_px)
        self.frames += 1
        if not found:
            return
        for person in people:
            full = person.full_box
            inside = cam.clip(full)
            if inside is None or person.box.iou(inside) < UNHIDDEN_IOU:
                continue  # someone (or something) hides part of them
            det = max(found, key=person.box.iou)
            if det.iou(person.box) < MATCH_IOU:
                continue
            whole = full.y1_px > EDGE_PX and full.y2_px < h - EDGE_PX
            sides_in = full.x1_px > EDGE_PX and full.x2_px < w - EDGE_PX
            if whole and sides_in:
                t = full.y2_px - full.y1_px
                top, bottom = (det.y1_px - full.y1_px) / t, (full.y2_px - det.y2_px) / t
                self.scaled.append((t / h, top, bottom))
                if INSET_RANGE_M[0] <= person.distance_m <= INSET_RANGE_M[1]:
                    self.tops.append(top)
                    self.bottoms.append(bottom)
            elif full.y1_px < 0.0 and full.y2_px > h and sides_in:
                try:
                    x, y = cam.position_from_distance(inside, person.distance_m)
                    metre = self._unit.project_person(x, y, ASSUMED_HEIGHT_M, RANGE_OFFSET_M)
                except GeometryError:
                    continue
                self.widths.append(det.width_px / metre.width_px)

    def merge(self, other: BoxTally) -> None:
        """Add another tally's people (one per worker process) to this one."""
        self.tops += other.tops
        self.bottoms += other.bottoms
        self.scaled += other.scaled
        self.widths += other.widths
        self.frames += other.frames

    def enough(self, min_people: int = MIN_PEOPLE) -> bool:
        return len(self.tops) >= min_people and len(self.widths) >= min_people

    def calibration(self, source: str, min_people: int = MIN_PEOPLE) -> BoxCalibration:
        """The medians; ValueError when :meth:`enough` is not."""
        if not self.enough(min_people):
            raise ValueError(
                f"{len(self.tops)} people wholly in view at {INSET_RANGE_M[0]}-"
                f"{INSET_RANGE_M[1]} m and {len(self.widths)} cut at head and feet; at "
                f"least {min_people} of each are needed"
            )
        return BoxCalibration(
            clamp_inset(float(np.median(self.tops))),
            clamp_inset(float(np.median(self.bottoms))),
            float(np.clip(np.median(self.widths), 0.1, 1.5)),
            source,
            insets_by_height(self.scaled, min_people),
        )


def clamp_inset(value: float) -> float:
    """Clamped into what BoxBias takes."""
    return float(np.clip(value, MIN_INSET_FRACTION, MAX_INSET_FRACTION - 0.01))


def insets_by_height(
    scaled: Sequence[tuple[float, float, float]], min_people: int = MIN_PEOPLE
) -> tuple[InsetKnot, ...]:
    """Knots (median T, median top, median bottom) of the HEIGHT_BIN bins of ``scaled``
    ((T / image height, top, bottom) per person) holding at least ``min_people``; none
    when fewer than two bins do (the single pair then holds at every scale)."""
    if not scaled:
        return ()
    rows = np.asarray(scaled, dtype=float)
    bins = np.floor(rows[:, 0] / HEIGHT_BIN).astype(int)
    knots: list[InsetKnot] = []
    for k in np.unique(bins):
        sel = rows[bins == k]
        if len(sel) >= min_people:
            med = np.median(sel, axis=0)
            knots.append((float(med[0]), clamp_inset(med[1]), clamp_inset(med[2])))
    return tuple(knots) if len(knots) >= 2 else ()
