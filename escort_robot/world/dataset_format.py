"""The on-disk escort dataset format: writer, validating reader, manifest.

A real EscortE-style dataset is converted into this format; the simulator writes it
directly (:func:`escort_robot.world.dataset_writer.render_dataset`). Layout::

    DIR/
      manifest.json
      seq_00000/
        annotations.json
        frames/000000.jpg, 000001.jpg, ...
      seq_00001/ ...

``manifest.json``::

    {"format": "escort-robot-sequences", "format_version": 1,
     "generator": "escort_robot.sim 0.1.0, world 5c0e9a1b2d3f4a6e", "seed": 7, "fps": 30.0,
     "width_px": 640, "height_px": 360,
     "camera": {"width_px", "height_px", "fx_px", "fy_px", "cx_px", "cy_px",
                "hfov_deg", "height_m", "pitch_deg", "offset_x_m"},
     "splits": {"train": ["seq_00000", ...], "dev": [...], "test": [...]},
     "identity_ranges": {"train": [0, 800000], "dev": [...], "test": [...]},
     "sequences": [{"name", "split", "frames", "escortee_identity", "venue_kind"}, ...]}

Splits are by identity: every person (escortee or crowd) in a split's sequences has an
identity inside that split's ``identity_ranges`` entry, [start, stop), and the ranges
are disjoint, so no test person ever appears in training. Sequence counts follow the
paper's 250 / 49 / 60 proportions.

``annotations.json`` (one per sequence)::

    {"format": "escort-robot-sequences", "format_version": 1, "sequence": "seq_00000",
     "fps": 30.0, "width_px": 640, "height_px": 360, "escortee_identity": 123,
     "venue_kind": "mall", "script": [{"kind", "duration_s", "speed_factor", "side"}],
     "frames": [{"index": 0, "file": "frames/000000.jpg", "stamp_s": 0.0,
                 "action": "following" | "lagging" | "stopping",
                 "gap_m": 1.43, "escortee_speed_mps": 1.02,
                 "escortee": PERSON or null,
                 "people": [PERSON, ...],
                 "robot": {"x_m", "y_m", "yaw_rad", "speed_mps"}}]}

    PERSON = {"identity": int, "box": [x1, y1, x2, y2] or null,
              "visible_fraction": 0..1, "distance_m": float, "is_escortee": bool,
              "full_box": [x1, y1, x2, y2] or null}

Boxes are image pixels (x right, y down, pixel i covers [i, i+1)); ``box`` bounds the
visible pixels, ``full_box`` the unoccluded, unclipped person. ``people`` includes the
escortee. ``action`` is the paper's rule on gap and escortee speed (labels.action_for).
``script`` and ``robot`` are simulator extras; a converted real dataset may leave
``script`` empty and ``robot`` null. Timestamps count from the sequence's first frame.

Reading validates everything; a missing or garbled file raises ``DatasetFormatError``
naming the file, the key and what was wrong.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from escort_robot.types import ACTION_NAMES, Action, BoxPx
from escort_robot.world.camera import Intrinsics, PinholeCamera
from escort_robot.world.labels import FrameLabels, PersonLabel

FORMAT_NAME = "escort-robot-sequences"
FORMAT_VERSION = 1
SPLITS: tuple[str, ...] = ("train", "dev", "test")
SPLIT_PROPORTIONS = {"train": 250, "dev": 49, "test": 60}  # EscortE's sequence split


class DatasetFormatError(ValueError):
    """A dataset file is missing, unreadable or does not follow the format."""


_Strict = ConfigDict(extra="forbid", frozen=True)
Box = tuple[float, float, float, float]
NonNeg = Annotated[float, Field(ge=0.0)]


class PersonRecord(BaseModel):
    model_config = _Strict
    identity: Annotated[int, Field(ge=0)]
    box: Box | None
    visible_fraction: Annotated[float, Field(ge=0.0, le=1.0)]
    distance_m: NonNeg
    is_escortee: bool
    full_box: Box | None = None
    # Pseudo-labelled footage (`dataset label`): a box only one teacher found, or whose
    # track is too short to trust. Neither found nor missed in training or evaluation.
    doubtful: bool = False

    def to_label(self) -> PersonLabel:
        return PersonLabel(
            identity=self.identity,
            box=BoxPx(*self.box) if self.box is not None else None,
            visible_fraction=self.visible_fraction,
            distance_m=self.distance_m,
            is_escortee=self.is_escortee,
            full_box=BoxPx(*self.full_box) if self.full_box is not None else None,
        )


class RobotRecord(BaseModel):
    model_config = _Strict
    x_m: float
    y_m: float
    yaw_rad: float
    speed_mps: float


class FrameRecord(BaseModel):
    model_config = _Strict
    index: Annotated[int, Field(ge=0)]
    file: str
    stamp_s: NonNeg
    action: Literal["following", "lagging", "stopping"]
    gap_m: NonNeg
    escortee_speed_mps: NonNeg = 0.0
    escortee: PersonRecord | None
    people: list[PersonRecord]
    robot: RobotRecord | None = None
    # Pseudo-labelled footage: the frame holds a doubtful person (see PersonRecord) or the
    # teachers disagree on it; a consumer may skip such frames altogether.
    doubtful: bool = False

    def to_labels(self) -> FrameLabels:
        return FrameLabels(
            stamp_s=self.stamp_s,
            action=Action(ACTION_NAMES.index(self.action)),
            gap_m=self.gap_m,
            escortee=self.escortee.to_label() if self.escortee is not None else None,
            people=tuple(p.to_label() for p in self.people),
            escortee_speed_mps=self.escortee_speed_mps,
        )


class SegmentRecord(BaseModel):
    model_config = _Strict
    kind: str
    duration_s: float
    speed_factor: float
    side: str


class SequenceAnnotations(BaseModel):
    model_config = _Strict
    format: Literal["escort-robot-sequences"]
    format_version: Literal[1]
    sequence: str
    fps: Annotated[float, Field(gt=0.0)]
    width_px: Annotated[int, Field(gt=0)]
    height_px: Annotated[int, Field(gt=0)]
    escortee_identity: Annotated[int, Field(ge=0)]
    venue_kind: str
    script: list[SegmentRecord] = []
    # "full": every label (people, escortee, action, gap); "people": people's boxes and
    # identities only (pseudo-labelled real footage): action, gap and escortee are
    # placeholders that training of the ReID / action heads and their metrics skip.
    labels: Literal["full", "people"] = "full"
    labelled_by: str | None = None  # the teachers, for pseudo-labels
    frames: list[FrameRecord]


class CameraRecord(BaseModel):
    model_config = _Strict
    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    hfov_deg: float
    height_m: float
    pitch_deg: float
    offset_x_m: float

    @classmethod
    def of(cls, cam: PinholeCamera) -> CameraRecord:
        return cls(
            width_px=cam.width_px,
            height_px=cam.height_px,
            fx_px=cam.fx_px,
            fy_px=cam.fy_px,
            cx_px=cam.cx_px,
            cy_px=cam.cy_px,
            hfov_deg=cam.hfov_deg,
            height_m=cam.height_m,
            pitch_deg=cam.pitch_deg,
            offset_x_m=cam.offset_x_m,
        )

    def to_camera(self) -> PinholeCamera:
        """The recorded camera; a recorded intrinsic the field of view does not give
        back was calibrated, and is kept."""
        derived = PinholeCamera(
            self.width_px,
            self.height_px,
            self.hfov_deg,
            self.height_m,
            self.pitch_deg,
            self.offset_x_m,
        )
        recorded = (self.fx_px, self.fy_px, self.cx_px, self.cy_px)
        resolved = (derived.fx_px, derived.fy_px, derived.cx_px, derived.cy_px)
        calibrated = [r if r != d else None for r, d in zip(recorded, resolved, strict=True)]
        return replace(derived, calibration=Intrinsics(*calibrated))


class SequenceEntry(BaseModel):
    model_config = _Strict
    name: str
    split: Literal["train", "dev", "test"]
    frames: Annotated[int, Field(ge=0)]
    escortee_identity: Annotated[int, Field(ge=0)]
    venue_kind: str
    labels: Literal["full", "people"] = "full"  # as the sequence's annotations say


class Manifest(BaseModel):
    model_config = _Strict
    format: Literal["escort-robot-sequences"]
    format_version: Literal[1]
    generator: str
    seed: int | None = None
    fps: Annotated[float, Field(gt=0.0)]
    width_px: Annotated[int, Field(gt=0)]
    height_px: Annotated[int, Field(gt=0)]
    camera: CameraRecord | None = None
    splits: dict[Literal["train", "dev", "test"], list[str]]
    identity_ranges: dict[str, tuple[int, int]] = {}
    sequences: list[SequenceEntry]

    def sequences_in(self, split: str) -> list[str]:
        if split not in SPLITS:
            raise ValueError(f"unknown split {split!r}; choose one of {', '.join(SPLITS)}")
        return list(self.splits.get(split, []))  # type: ignore[call-overload]


def _load_json(path: Path, what: str) -> object:
    if not path.is_file():
        raise DatasetFormatError(f"{path}: {what} is missing")
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise DatasetFormatError(
            f"{path}: not valid JSON ({exc.msg} at line {exc.lineno}, column {exc.colno})"
        ) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DatasetFormatError(f"{path}: cannot be read ({exc})") from None


def _explain(path: Path, exc: ValidationError) -> DatasetFormatError:
    lines = []
    for err in exc.errors()[:5]:
        loc = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in err["loc"]).lstrip(".")
        if err["type"] == "missing":
            lines.append(f"{loc}: missing")
            continue
        value = repr(err.get("input"))
        if len(value) > 60:
            value = value[:57] + "..."
        lines.append(f"{loc or '(top level)'}: {err['msg']} (got {value})")
    more = f" (+{exc.error_count() - 5} more)" if exc.error_count() > 5 else ""
    return DatasetFormatError(f"{path}: " + "; ".join(lines) + more)


def read_manifest(root: str | Path) -> Manifest:
    """Read and check ``root/manifest.json``: every listed sequence must exist once."""
    path = Path(root) / "manifest.json"
    try:
        manifest = Manifest.model_validate(_load_json(path, "the dataset manifest"))
    except ValidationError as exc:
        raise _explain(path, exc) from None
    names = {s.name for s in manifest.sequences}
    seen: set[str] = set()
    for split, members in manifest.splits.items():
        for name in members:
            if name not in names:
                raise DatasetFormatError(
                    f"{path}: splits.{split} lists {name!r}, which is not in sequences"
                )
            if name in seen:
                raise DatasetFormatError(f"{path}: sequence {name!r} is in more than one split")
            seen.add(name)
    return manifest


def read_sequence(root: str | Path, name: str) -> SequenceAnnotations:
    """Read and check ``root/name/annotations.json``."""
    path = Path(root) / name / "annotations.json"
    try:
        ann = SequenceAnnotations.model_validate(_load_json(path, "the sequence's annotations"))
    except ValidationError as exc:
        raise _explain(path, exc) from None
    if ann.sequence != name:
        raise DatasetFormatError(f"{path}: sequence is {ann.sequence!r}, expected {name!r}")
    for i, frame in enumerate(ann.frames):
        if frame.index != i:
            raise DatasetFormatError(f"{path}: frames[{i}].index is {frame.index}, expected {i}")
    return ann


def load_frame(root: str | Path, sequence: str, frame: FrameRecord) -> np.ndarray:
    """The frame's image as [H, W, 3] uint8 BGR."""
    import cv2

    path = Path(root) / sequence / frame.file
    if not path.is_file():
        raise DatasetFormatError(f"{path}: frame image is missing")
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise DatasetFormatError(f"{path}: cannot be decoded as an image")
    return image


def _r(v: float, nd: int = 3) -> float:
    return round(float(v), nd) if math.isfinite(v) else 0.0


def _box(b: BoxPx | None) -> Box | None:
    return None if b is None else (_r(b.x1_px, 2), _r(b.y1_px, 2), _r(b.x2_px, 2), _r(b.y2_px, 2))


def person_record(p: PersonLabel) -> PersonRecord:
    return PersonRecord(
        identity=p.identity,
        box=_box(p.box),
        visible_fraction=_r(p.visible_fraction, 4),
        distance_m=_r(p.distance_m),
        is_escortee=p.is_escortee,
        full_box=_box(p.full_box),
    )


def frame_record(
    index: int,
    labels: FrameLabels,
    robot_pose: tuple[float, float, float] | None = None,
    robot_speed_mps: float = 0.0,
) -> FrameRecord:
    robot = None
    if robot_pose is not None:
        robot = RobotRecord(
            x_m=_r(robot_pose[0]),
            y_m=_r(robot_pose[1]),
            yaw_rad=_r(robot_pose[2], 4),
            speed_mps=_r(robot_speed_mps),
        )
    return FrameRecord(
        index=index,
        file=f"frames/{index:06d}.jpg",
        stamp_s=_r(labels.stamp_s, 4),
        action=ACTION_NAMES[int(labels.action)],
        gap_m=_r(labels.gap_m),
        escortee_speed_mps=_r(labels.escortee_speed_mps),
        escortee=person_record(labels.escortee) if labels.escortee is not None else None,
        people=[person_record(p) for p in labels.people],
        robot=robot,
    )


def write_json(path: Path, model: BaseModel) -> None:
    path.write_text(
        json.dumps(model.model_dump(mode="json"), separators=(",", ":")) + "\n", encoding="utf-8"
    )


def require_empty_folder(path: Path) -> None:
    """A dataset is written into a new or empty folder: refuse a file or a non-empty one."""
    if path.exists() and (not path.is_dir() or any(path.iterdir())):
        raise FileExistsError(f"{path} already exists and is not an empty folder")


def split_counts(n_sequences: int) -> dict[str, int]:
    """Sequences per split in the paper's 250 / 49 / 60 proportions (each >= 1 from 3 up)."""
    if n_sequences < 1:
        raise ValueError(f"need at least one sequence, got {n_sequences}")
    total = sum(SPLIT_PROPORTIONS.values())
    test = round(n_sequences * SPLIT_PROPORTIONS["test"] / total)
    dev = round(n_sequences * SPLIT_PROPORTIONS["dev"] / total)
    if n_sequences >= 2:
        test = max(1, test)
    if n_sequences >= 3:
        dev = max(1, dev)
    return {"train": n_sequences - dev - test, "dev": dev, "test": test}
