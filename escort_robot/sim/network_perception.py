"""`sim --perception network`: the EscortE pipeline on the rendered frames.

The reference is captured on the first frame where the escortee is visible, from
their ground-truth box (the operator pointing at the escortee at START). Boxes come
back in render pixels and are scaled to the robot camera's pixel frame, which the
tracker's intrinsics describe. Each detection is matched to the frame's labels by box
overlap only to *score* the run (identity switches, :func:`label_identity`); perception
never sees labels after enrolment.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from escort_robot.perception.pipeline import EscortPerception
from escort_robot.sim.sim_camera import LabelBook
from escort_robot.tracking.calibration import (
    BoxCalibration,
    BoxCalibrationError,
    read_box_calibration,
)
from escort_robot.types import BoxPx, Observation, PersonDetection
from escort_robot.world.labels import FrameLabels

CAMERA_WIDTH_PX = 1280.0  # robot camera frame the tracker works in (config default)


def _clipped(box: BoxPx, width: float, height: float) -> BoxPx:
    return BoxPx(
        min(max(box.x1_px, 0.0), width),
        min(max(box.y1_px, 0.0), height),
        min(max(box.x2_px, 0.0), width),
        min(max(box.y2_px, 0.0), height),
    )


def _inside_fraction(d: BoxPx, p: BoxPx) -> float:
    """Share of box d's area that lies inside box p."""
    ix = max(0.0, min(d.x2_px, p.x2_px) - max(d.x1_px, p.x1_px))
    iy = max(0.0, min(d.y2_px, p.y2_px) - max(d.y1_px, p.y1_px))
    area = d.width_px * d.height_px
    return ix * iy / area if area > 0 else 0.0


MATCH_IOU = 0.3  # a detection overlapping a person's visible box this much is that person
PART_INSIDE = 0.8  # ... else one lying this much inside a single person's box is a part of them
OWN_FILL = 0.25  # pixel rule: the owner's pixels cover at least this share of the box
OWN_DOMINANCE = 1.25  # ... and outnumber anyone else's in it this many times (a box
# on an escortee half hidden by someone crossing in front is still theirs at 831 : 537)
AMODAL_IOU = 0.5  # short of dominance: the most-pixels person, if the box fits their
# unoccluded figure (full_box) this well and better than anyone else's


def label_identity(box: BoxPx, labels: FrameLabels) -> int | None:
    """Whose detection ``box`` is (render pixels), for scoring only; None: nobody's.

    With the renderer's pixel owners (``labels.owners``): the person most of the box's
    pixels show, when they fill at least OWN_FILL of it and outnumber anyone else's
    pixels there OWN_DOMINANCE times. This holds where boxes mislead: a person standing
    right behind a near escortee shows only slivers around them, yet their visible box
    can overlap a box of the escortee's body better than the escortee's own (cut by the
    image edges, widened by a bag). Short of that dominance — two people overlapping,
    one half in front of the other — the person with the most pixels there, when the box
    also fits their unoccluded figure (``full_box``) at IoU >= AMODAL_IOU and better
    than anyone else's figure: a box around the whole of a half-hidden escortee, their
    pixels 4362 to the crosser's 3810 (the demo, crowd seed 14), is theirs. Otherwise
    nobody (a phantom, a box across several people, or pixels and figure disagreeing).

    Without owners (labels read back from a dataset), by boxes: the person whose visible
    box it overlaps best, at IoU >= MATCH_IOU; failing that, the one person whose visible
    box holds at least PART_INSIDE of it (a part of a body); otherwise nobody.
    """
    if labels.owners is not None:
        return _pixel_owner(box, labels)
    visible = [(p.identity, p.box) for p in labels.people if p.box is not None]
    overlaps = [(box.iou(b), identity) for identity, b in visible]
    best = max(overlaps, key=lambda o: o[0], default=None)
    if best is not None and best[0] >= MATCH_IOU:
        return best[1]
    holders = [identity for identity, b in visible if _inside_fraction(box, b) >= PART_INSIDE]
    return holders[0] if len(holders) == 1 else None


def _pixel_owner(box: BoxPx, labels: FrameLabels) -> int | None:
    owners = labels.owners
    assert owners is not None
    h, w = owners.shape
    x1, x2 = max(0, math.floor(box.x1_px)), min(w, math.ceil(box.x2_px))
    y1, y2 = max(0, math.floor(box.y1_px)), min(h, math.ceil(box.y2_px))
    if x2 <= x1 or y2 <= y1:
        return None
    counts = np.bincount(owners[y1:y2, x1:x2].ravel(), minlength=len(labels.people) + 1)
    counts[0] = 0  # nobody's pixels
    slot = int(counts.argmax())
    mine = int(counts[slot])
    counts[slot] = 0
    runner_up = int(counts.max())
    if mine < OWN_FILL * (x2 - x1) * (y2 - y1):
        return None
    owner = labels.people[slot - 1]
    if mine >= OWN_DOMINANCE * runner_up:
        return owner.identity
    if mine == runner_up:
        return None  # a tie: no plurality
    # Figures as far as the image shows them: the detector's boxes stop at its edges.
    figures = [
        (box.iou(_clipped(p.full_box, w, h)), p) for p in labels.people if p.full_box is not None
    ]
    best = max(figures, key=lambda f: f[0], default=None)
    if best is not None and best[1] is owner and best[0] >= AMODAL_IOU:
        return owner.identity
    return None


def _scaled(box: BoxPx, s: float) -> BoxPx:
    return BoxPx(box.x1_px * s, box.y1_px * s, box.x2_px * s, box.y2_px * s)


class NetworkFramePerception:
    """EscortE on the simulated camera's frames, behind the robot's perception interface.

    It sees pixels only; the camera's labels (``use_labels``) give the escortee's box
    for the reference (the operator pointing) and each detection's identity, for scoring.
    """

    def __init__(
        self,
        perception: EscortPerception,
        camera_width_px: float = CAMERA_WIDTH_PX,
        box_calibration: BoxCalibration | None = None,
    ):
        self.perception = perception
        self.camera_width_px = camera_width_px
        # The model folder's measured box calibration: the closed loop's tracker ranges
        # with it (where the configuration leaves tracking.box_* unset), as the robot's.
        self.box_calibration = box_calibration
        self.book: LabelBook | None = None

    @classmethod
    def load(cls, model_dir: Path | str) -> NetworkFramePerception:
        return cls(
            EscortPerception.load(model_dir), box_calibration=read_box_calibration(model_dir)
        )

    def use_labels(self, book: LabelBook) -> None:
        self.book = book

    def _book(self) -> LabelBook:
        if self.book is None:
            raise RuntimeError("the simulator's network perception needs the camera's labels")
        return self.book

    def enrol(self, image_bgr: np.ndarray, box: BoxPx | None = None) -> bool:
        """The reference from the escortee's true box (``box``: in render pixels)."""
        if box is None:
            esc = self._book().of(image_bgr).escortee
            if esc is None or esc.box is None:
                return False
            box = esc.box
        return bool(self.perception.enrol(image_bgr, box))

    def process(
        self,
        image_bgr: np.ndarray,
        stamp_s: float,
        frame_index: int,
        predicted_box: BoxPx | None = None,
        ego_speed_mps: float | None = None,
    ) -> Observation:
        labels = self._book().of(image_bgr)
        scale = self.camera_width_px / image_bgr.shape[1]
        predicted = _scaled(predicted_box, 1.0 / scale) if predicted_box is not None else None
        obs = self.perception.process(
            image_bgr, stamp_s, frame_index, predicted_box=predicted, ego_speed_mps=ego_speed_mps
        )

        def identify(d: PersonDetection) -> PersonDetection:
            identity = label_identity(d.box, labels)
            real = _scaled(d.real_box, scale) if d.real_box is not None else None
            return PersonDetection(
                _scaled(d.box, scale), d.score, d.reid_distance, identity, real_box=real
            )

        people = tuple(identify(d) for d in obs.people)
        subject = identify(obs.subject) if obs.subject is not None else None
        return Observation(
            stamp_s=obs.stamp_s,
            frame_index=obs.frame_index,
            subject=subject,
            people=people,
            subject_distance_m=obs.subject_distance_m,
            action_probs=obs.action_probs,
            latency_s=obs.latency_s,
        )


class NetworkPerceptionError(ValueError):
    """The network cannot be set up for the simulator: one line saying why."""


def load_network_perception(model: Path | None, venue: str | None = None) -> NetworkFramePerception:
    """The EscortE pipeline for ``--perception network``, configured by the venue's
    ``perception`` section as on the robot (the shipped model when ``model`` is None).

    Raises :class:`NetworkPerceptionError` when no model is found, the configuration is
    invalid or the model does not load. It lives here, not in the command, so that the
    sweep's worker processes build the same perception without importing the CLI.
    """
    from escort_robot.config_load import ConfigError, load_config
    from escort_robot.perception.checkpoint import CheckpointError
    from escort_robot.perception.pipeline import PipelineConfig
    from escort_robot.shipped import resolve_model

    folder = resolve_model(model)
    if folder is None:
        raise NetworkPerceptionError("--perception network needs --model DIR (no model is shipped)")
    try:
        # One thread: the simulator renders the next frame on the other core meanwhile
        # (closed_loop.run_scenario). Measured on the demo's first 15 s, 2 cores: 48.5 ms
        # a frame, against 67 ms with perception on both cores and 104 ms in turn.
        settings = PipelineConfig.from_config(load_config(venue).perception, threads=1)
    except ConfigError as exc:
        raise NetworkPerceptionError(f"bad configuration:\n  {exc}") from None
    try:
        return NetworkFramePerception(
            EscortPerception.load(folder, settings), box_calibration=read_box_calibration(folder)
        )
    except BoxCalibrationError as exc:
        raise NetworkPerceptionError(str(exc)) from None
    except (CheckpointError, ValueError, OSError) as exc:
        raise NetworkPerceptionError(f"--model {folder}: cannot load the model: {exc}") from None
