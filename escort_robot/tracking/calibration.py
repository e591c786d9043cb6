"""A detector's measured box calibration, carried by its model folder.

The range from a box (geometry.py) needs to know where the detector puts its box edges
against a person's head and feet, and how wide it draws a close person
(:class:`~escort_robot.tracking.geometry.BoxBias`). Those are properties of the network,
not of the robot or the venue, so they travel with the network: a model folder may hold
``box_calibration.json``::

    {"format": "escort-robot-box-calibration", "format_version": 1,
     "top_inset_fraction": 0.07, "bottom_inset_fraction": 0.09, "width_m": 0.44,
     "measured_on": "what it was measured on, and how"}

The ``tracking.box_top_inset_fraction`` / ``box_bottom_inset_fraction`` /
``box_width_m`` keys win when the configuration sets them; left unset (null, the
default), the model's calibration is used, and without one the ideal detector's
(edges on head and feet, :data:`~escort_robot.tracking.geometry.PERSON_WIDTH_M` wide:
what the oracle reports). :func:`box_bias` is that rule.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from escort_robot.config import TrackingConfig
from escort_robot.tracking.geometry import PERSON_WIDTH_M, BoxBias

CALIBRATION_FILE = "box_calibration.json"
FORMAT = "escort-robot-box-calibration"
FORMAT_VERSION = 1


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

    def bias(self) -> BoxBias:
        return BoxBias(self.top_inset_fraction, self.bottom_inset_fraction, self.width_m)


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
    if data.get("format_version") != FORMAT_VERSION:
        raise BoxCalibrationError(
            f"{path}: format_version {data.get('format_version')!r}, this build reads "
            f"{FORMAT_VERSION}"
        )
    values: dict[str, float] = {}
    for key in ("top_inset_fraction", "bottom_inset_fraction", "width_m"):
        value = data.get(key)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise BoxCalibrationError(f"{path}: {key} must be a number, got {value!r}")
        if not math.isfinite(value):
            raise BoxCalibrationError(f"{path}: {key} must be finite, got {value!r}")
        values[key] = float(value)
    unknown = sorted(set(data) - {"format", "format_version", "measured_on", *values})
    if unknown:
        raise BoxCalibrationError(f"{path}: unknown keys {', '.join(unknown)}")
    cal = BoxCalibration(**values, measured_on=str(data.get("measured_on", "")))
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
        "measured_on": cal.measured_on,
    }
    path.write_text(json.dumps(body, indent=2) + "\n", encoding="utf-8")
    return path


def box_bias(tracking: TrackingConfig, calibration: BoxCalibration | None = None) -> BoxBias:
    """The box bias the tracker ranges with: each ``tracking.box_*`` key the
    configuration sets, else the model's calibration, else the ideal detector's."""
    top, bottom, width = 0.0, 0.0, PERSON_WIDTH_M
    if calibration is not None:
        top = calibration.top_inset_fraction
        bottom = calibration.bottom_inset_fraction
        width = calibration.width_m
    return BoxBias(
        top if tracking.box_top_inset_fraction is None else tracking.box_top_inset_fraction,
        bottom
        if tracking.box_bottom_inset_fraction is None
        else tracking.box_bottom_inset_fraction,
        width if tracking.box_width_m is None else tracking.box_width_m,
    )
