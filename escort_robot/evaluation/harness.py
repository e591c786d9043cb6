"""The evaluation harness: every method on the same frames, one network pass per frame.

Per sequence of the split (docs/evaluation.md has the definitions):

1. enrolment at the first frame that shows the escortee well (visible fraction >= 0.6),
   from their labelled box -- the operator's choice in the real system;
2. every later frame goes once through the network (``EscortPerception.detect``); each
   method then decides on those same detections with its own state:

   - ``escorte``: the paper's rule (nearest to the reference under the threshold), the
     EscortE action head on its subject;
   - ``escorte_gated``: the robot's associator (tracking.associator: the gated rule with
     a gallery), fed the box the robot's own tracker (tracking.SubjectTracker, the robot's
     default configuration, the dataset's camera and the robot's labelled pose) predicts
     from this method's previous answers -- the frame as the robot runs it;
   - ``histogram_reid``: colour histograms instead of the ReID head, EscortE actions;
   - ``box_rule_action`` / ``gru_action``: the paper's subject, another action method.

   Action methods are also run on the ground-truth subject (the escortee's labelled box),
   as the paper evaluates its action head; that is the "action" column.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
from tqdm import tqdm

from escort_robot.config import CameraMount, Config
from escort_robot.evaluation.baselines import (
    HISTOGRAM_THRESHOLD,
    BoxRuleAction,
    GruActionHead,
    HistogramReidentifier,
)
from escort_robot.evaluation.metrics import JointFrame, truth_index
from escort_robot.perception.action_head import ActionHead, ActionStream
from escort_robot.perception.pipeline import EscortPerception, FrameDetections
from escort_robot.tracking.calibration import BoxCalibration
from escort_robot.tracking.tracker import SubjectTracker
from escort_robot.training.metrics import ImageDetections, ImageTruth, ReidFrame
from escort_robot.types import BoxPx, Observation, Odometry

ENROL_MIN_VISIBLE = 0.6  # as training's ReID evaluation
SEEN_FRACTION = 0.3  # the escortee counts as in view from here (training's MIN_SEEN_FRACTION)
HARD_HEIGHT_FRACTION = 0.08  # AP: shorter boxes are "difficult" (training's data.py)


@dataclass(frozen=True)
class EvalConfig:
    split: str = "test"
    ap_min_score: float = 0.05  # detections kept for AP50 (the PR curve's tail)
    histogram_threshold: float = HISTOGRAM_THRESHOLD
    boxes: str = "detected"  # "truth": ReID and actions on the labelled boxes instead
    max_sequences: int | None = None
    max_frames: int | None = None  # per sequence
    show_progress: bool = False


class TrackedBox:
    """The box the robot's associator gates with: the robot's tracker (its configuration's
    ``tracking`` and ``control.max_perception_age_s``, the dataset's camera, the model's
    box calibration), fed the gated method's own subjects, predicted to each frame's
    stamp and projected through the one camera model
    (:meth:`SubjectTracker.predicted_box`), as the robot's perception thread is given it.
    """

    def __init__(
        self,
        camera: CameraMount,
        config: Config | None = None,
        box_calibration: BoxCalibration | None = None,
    ) -> None:
        cfg = config or Config()
        self.tracker = SubjectTracker(
            cfg.tracking, camera, cfg.control.max_perception_age_s, box_calibration
        )

    def predict(self, stamp_s: float, pose: Odometry) -> BoxPx | None:
        """Where the track expects the escortee at ``stamp_s`` (None: not tracking)."""
        return self.tracker.predicted_box(self.tracker.estimate(stamp_s, pose))

    def update(self, obs: Observation, pose: Odometry) -> None:
        """The method's answer for a frame (``pose``: the robot's at its stamp)."""
        self.tracker.observe(obs, pose)


def camera_mount(record: Any, width_px: int, height_px: int) -> CameraMount:
    """The dataset's camera (its manifest's ``camera``), or the robot's default camera at
    the frames' size when the manifest has none."""
    if record is None:
        return CameraMount(width_px=width_px, height_px=height_px)
    return CameraMount(
        width_px=record.width_px,
        height_px=record.height_px,
        hfov_deg=record.hfov_deg,
        fx_px=record.fx_px,
        fy_px=record.fy_px,
        cx_px=record.cx_px,
        cy_px=record.cy_px,
        height_m=record.height_m,
        pitch_deg=record.pitch_deg,
        offset_x_m=record.offset_x_m,
    )


@dataclass
class Records:
    """Everything the summary needs, appended frame by frame."""

    detections: list[ImageDetections] = field(default_factory=list)
    truths: list[ImageTruth] = field(default_factory=list)
    reid: dict[str, list[ReidFrame]] = field(default_factory=dict)
    nearest: dict[str, list[tuple[float, bool, bool]]] = field(default_factory=dict)
    action: dict[str, list[tuple[tuple[float, float, float], int]]] = field(default_factory=dict)
    action_missing: dict[str, int] = field(default_factory=dict)
    joint: dict[str, list[JointFrame]] = field(default_factory=dict)
    times: dict[str, list[float]] = field(default_factory=dict)
    sequences: int = 0
    frames: int = 0
    skipped_sequences: list[str] = field(default_factory=list)

    def add(self, table: dict[str, list[Any]], key: str, value: Any) -> None:
        table.setdefault(key, []).append(value)

    def time(self, key: str, seconds: float) -> None:
        self.times.setdefault(key, []).append(seconds)


@dataclass
class Truth:
    """One frame's labels as tensors in input pixels."""

    boxes_px: torch.Tensor  # [M, 4] visible people
    visible: torch.Tensor  # [M]
    escortee: int | None  # row of the escortee among them, None: no visible pixel
    escortee_visible: float
    action: int
    ego_speed_mps: float | None = None  # the robot's speed (a dataset may leave it out)
    stamp_s: float = 0.0  # the frame's capture time
    # The robot's pose at the frame (a dataset without one: standing at the origin).
    pose: Odometry = field(default_factory=lambda: Odometry(0.0, 0.0, 0.0, 0.0, 0.0, 0.0))

    @property
    def escortee_in_view(self) -> int | None:
        """The escortee's row when well enough in view to ask for, else None."""
        if self.escortee is None or self.escortee_visible < SEEN_FRACTION:
            return None
        return self.escortee

    @property
    def dont_care(self) -> bool:
        """Barely visible: neither finding nor missing them is scored (VOC's difficult)."""
        return self.escortee is not None and self.escortee_visible < SEEN_FRACTION


def truth_of(frame: Any) -> Truth:
    """From a dataset FrameRecord (escort_robot.world.dataset_format)."""
    from escort_robot.types import ACTION_NAMES

    people = [p for p in frame.people if p.box is not None]
    boxes = torch.tensor([list(p.box) for p in people], dtype=torch.float32).reshape(-1, 4)
    rows = [i for i, p in enumerate(people) if p.is_escortee]
    escortee = rows[0] if rows else None
    robot = frame.robot
    pose = Odometry(frame.stamp_s, 0.0, 0.0, 0.0, 0.0, 0.0)
    if robot is not None:
        pose = Odometry(frame.stamp_s, robot.x_m, robot.y_m, robot.yaw_rad, robot.speed_mps, 0.0)
    return Truth(
        boxes_px=boxes,
        visible=torch.tensor([p.visible_fraction for p in people], dtype=torch.float32),
        escortee=escortee,
        escortee_visible=float(people[escortee].visible_fraction) if escortee is not None else 0.0,
        action=ACTION_NAMES.index(frame.action),
        ego_speed_mps=frame.robot.speed_mps if frame.robot is not None else None,
        stamp_s=frame.stamp_s,
        pose=pose,
    )


class SequenceRun:
    """All methods' state for one sequence."""

    def __init__(
        self,
        perception: EscortPerception,
        gated: EscortPerception,
        gru: GruActionHead | None,
        fy_px: float,
        fps: float,
        config: EvalConfig,
        timer: Callable[[], float],
        tracked: TrackedBox,
    ) -> None:
        head = perception.parts.action_head
        self.perception, self.gated, self.timer = perception, gated, timer
        self.histogram = HistogramReidentifier(config.histogram_threshold)
        self.histogram_stream = ActionStream(head)
        self.tracked = tracked  # the robot's tracker, for the gated method's predicted box
        self.gt_streams = {"escorte": ActionStream(head)}
        self.rules = {"gt": BoxRuleAction(fy_px, fps), "escorte": BoxRuleAction(fy_px, fps)}
        self.gru_streams: dict[str, ActionStream] = {}
        if gru is not None:
            # GruActionHead has ActionHead's interface (spec.window, spec.input_size,
            # forward(vectors, valid) -> ActionHeadOutput): the stream runs it unchanged.
            as_head = cast(ActionHead, gru)
            self.gt_streams["gru_action"] = ActionStream(as_head)
            self.gru_streams["escorte"] = ActionStream(as_head)
        self.warmup_frames = self.gt_streams["escorte"].min_valid_frames - 1

    def enrol(self, found: FrameDetections, box: BoxPx) -> bool:
        index = self.perception.enrol_detections(found, box)
        if index is None:
            return False
        self.gated.enrol_detections(found, box)
        self.histogram.enrol(found.rgb01, found.boxes_n[index])
        return True

    def step(
        self, found: FrameDetections, truth: Truth, t: int, scored: bool, rec: Records
    ) -> None:
        """One frame after enrolment; ``scored``: past the action warm-up."""
        escortee = truth.escortee_in_view
        chosen: dict[str, int | None] = {}
        actions: dict[str, tuple[float, float, float] | None] = {}

        ego = truth.ego_speed_mps
        obs = self.perception.observe(found, 0.0, t, ego_speed_mps=ego)
        rec.time("escorte_reid", self.perception.last_timing.reid_s)
        if obs.action_probs is not None:
            rec.time("escorte_action", self.perception.last_timing.action_s)
        chosen["escorte"], actions["escorte"] = self._index(obs.subject, truth), obs.action_probs
        paper_index = None if obs.subject is None else obs.people.index(obs.subject)

        # As the robot's perception worker: the track's box for this frame, the associator's
        # choice on it (EscortPerception.observe), the answer back into the track.
        predicted = self.tracked.predict(truth.stamp_s, truth.pose)
        gated_obs = self.gated.observe(
            found, truth.stamp_s, t, predicted_box=predicted, ego_speed_mps=ego
        )
        rec.time("escorte_gated_reid", self.gated.last_timing.reid_s)
        self.tracked.update(gated_obs, truth.pose)
        chosen["escorte_gated"] = self._index(gated_obs.subject, truth)
        actions["escorte_gated"] = gated_obs.action_probs

        t0 = self.timer()
        hist = self.histogram.choose(found.rgb01, found.boxes_n)
        rec.time("histogram_reid_reid", self.timer() - t0)
        hist_box = _box(found, hist.index)
        chosen["histogram_reid"] = self._index_box(hist_box, truth)
        vector = (
            self.perception.action_vector(found, hist.index, ego)
            if hist.index is not None
            else None
        )
        probs = self.histogram_stream.push(vector)
        actions["histogram_reid"] = _probs(probs) if hist.index is not None else None

        t0 = self.timer()
        rule = self.rules["escorte"].push(obs.subject.box if obs.subject else None, ego)
        rec.time("box_rule_action_action", self.timer() - t0)
        chosen["box_rule_action"], actions["box_rule_action"] = chosen["escorte"], rule
        if "escorte" in self.gru_streams:
            vector = (
                None
                if paper_index is None
                else self.perception.action_vector(found, paper_index, ego)
            )
            t0 = self.timer()
            probs = self.gru_streams["escorte"].push(vector)
            if probs is not None:
                rec.time("gru_action_action", self.timer() - t0)
            chosen["gru_action"] = chosen["escorte"]
            actions["gru_action"] = _probs(probs) if paper_index is not None else None

        self._ground_truth_actions(found, truth, scored, rec)
        if truth.dont_care:
            return
        for method, index in chosen.items():
            if method in ("escorte", "escorte_gated", "histogram_reid"):
                rec.add(rec.reid, method, ReidFrame(index, escortee))
            if scored:
                probs = actions[method]
                predicted_action = int(np.argmax(probs)) if probs is not None else None
                rec.add(
                    rec.joint, method, JointFrame(index, escortee, predicted_action, truth.action)
                )
        self._nearest(obs.people, truth, "escorte", rec)
        self._nearest_histogram(hist.distances, found, truth, rec)

    def _ground_truth_actions(
        self, found: FrameDetections, truth: Truth, scored: bool, rec: Records
    ) -> None:
        box = None
        vector = None
        escortee = truth.escortee_in_view
        if escortee is not None:
            b = truth.boxes_px[escortee]
            box = BoxPx(*(float(v) for v in b.tolist()))
            box_n = (b / found.scale_px).clamp(0, 1)[None]
            vector = self.perception.vectors_for(
                found, box_n, self.perception.parts.action_features, truth.ego_speed_mps
            )[0]
        results = {name: stream.push(vector) for name, stream in self.gt_streams.items()}
        results["box_rule_action"] = self.rules["gt"].push(box, truth.ego_speed_mps)
        if not scored:
            return
        for name, probs in results.items():
            if probs is None or escortee is None:
                rec.action_missing[name] = rec.action_missing.get(name, 0) + 1
            else:
                rec.add(rec.action, name, (_probs(probs), truth.action))

    def _index(self, subject: Any, truth: Truth) -> int | None:
        return None if subject is None else self._index_box(subject.box, truth)

    def _index_box(self, box: BoxPx | None, truth: Truth) -> int | None:
        if box is None:
            return None
        t = torch.tensor([box.x1_px, box.y1_px, box.x2_px, box.y2_px])
        return truth_index(t, truth.boxes_px)

    def _nearest(self, people: Any, truth: Truth, method: str, rec: Records) -> None:
        """(nearest distance, nearest is the escortee, escortee in view) for thresholds."""
        seen = truth.escortee_in_view is not None
        scored = [(p.reid_distance, p) for p in people if p.reid_distance is not None]
        if not scored:
            rec.add(rec.nearest, method, (float("inf"), False, seen))
            return
        distance, nearest = min(scored, key=lambda item: item[0])
        is_esc = seen and self._index_box(nearest.box, truth) == truth.escortee_in_view
        rec.add(rec.nearest, method, (float(distance), is_esc, seen))

    def _nearest_histogram(
        self, distances: torch.Tensor, found: FrameDetections, truth: Truth, rec: Records
    ) -> None:
        seen = truth.escortee_in_view is not None
        if distances.numel() == 0:
            rec.add(rec.nearest, "histogram_reid", (float("inf"), False, seen))
            return
        best = int(distances.argmin())
        is_esc = seen and self._index_box(_box(found, best), truth) == truth.escortee_in_view
        rec.add(rec.nearest, "histogram_reid", (float(distances[best]), is_esc, seen))


def _box(found: FrameDetections, index: int | None) -> BoxPx | None:
    if index is None:
        return None
    return BoxPx(*(float(v) for v in found.boxes_px[index].tolist()))


def _probs(p: tuple[float, ...] | None) -> tuple[float, float, float] | None:
    return None if p is None else (float(p[0]), float(p[1]), float(p[2]))


def iterate_split(root: Path, split: str, config: EvalConfig) -> Iterator[tuple[str, Any, Any]]:
    """(sequence name, annotations, manifest) for every sequence of the split."""
    from escort_robot.world.dataset_format import read_manifest, read_sequence

    manifest = read_manifest(root)
    names = manifest.sequences_in(split)
    if not names:
        raise ValueError(f"{root}: the {split!r} split has no sequences")
    for name in names[: config.max_sequences]:
        yield name, read_sequence(root, name), manifest


def run_split(
    perception: EscortPerception,
    data_root: Path | str,
    config: EvalConfig,
    gru: GruActionHead | None = None,
    timer: Callable[[], float] = time.perf_counter,
    box_calibration: BoxCalibration | None = None,
) -> Records:
    """Run every method over ``config.split`` of a dataset in the escort format.
    ``box_calibration``: the model folder's (the robot's tracker ranges with it)."""
    from escort_robot.world.dataset_format import load_frame

    if config.boxes not in ("detected", "truth"):
        raise ValueError(f"boxes {config.boxes!r}: choose 'detected' or 'truth'")
    root = Path(data_root)
    rec = Records()
    gated = perception.with_config(use_motion_gate=True)
    paper = perception.with_config(use_motion_gate=False)
    for name, ann, manifest in iterate_split(root, config.split, config):
        fy = manifest.camera.fy_px if manifest.camera is not None else 0.5 * ann.width_px
        mount = camera_mount(manifest.camera, ann.width_px, ann.height_px)
        tracked = TrackedBox(mount, box_calibration=box_calibration)
        run = SequenceRun(paper, gated, gru, fy, ann.fps, config, timer, tracked)
        paper.reset()
        gated.reset()
        frames = ann.frames[: config.max_frames]
        enrolled_at: int | None = None
        bar = tqdm(frames, desc=name, unit="frame", disable=not config.show_progress, leave=False)
        for t, frame in enumerate(bar):
            image = load_frame(root, name, frame)
            truth = truth_of(frame)
            t0 = timer()
            found = paper.detect(image, min_score=config.ap_min_score, scheduled=True)
            rec.time("network", timer() - t0)
            height = float(image.shape[0])
            hard = (truth.visible < SEEN_FRACTION) | (
                (truth.boxes_px[:, 3] - truth.boxes_px[:, 1]) < HARD_HEIGHT_FRACTION * height
            )
            rec.detections.append(ImageDetections(found.boxes_px, found.scores))
            rec.truths.append(ImageTruth(truth.boxes_px, hard))
            rec.frames += 1
            if config.boxes == "truth":
                people = paper.at_boxes(found, truth.boxes_px)
            else:
                people = found.above(paper.person_score)
            if enrolled_at is None:
                e = truth.escortee
                if e is not None and truth.escortee_visible >= ENROL_MIN_VISIBLE:
                    box = BoxPx(*(float(v) for v in truth.boxes_px[e].tolist()))
                    # the labelled box is the operator's: each detector's boxes from its
                    # own threshold (EscortPerception.enrol_min_score)
                    candidates = (
                        people if config.boxes == "truth" else found.above(paper.enrol_min_score)
                    )
                    if run.enrol(candidates, box):
                        enrolled_at = t
                continue
            scored = t - enrolled_at >= run.warmup_frames
            run.step(people, truth, t, scored, rec)
        if enrolled_at is None:
            rec.skipped_sequences.append(name)
        else:
            rec.sequences += 1
    return rec
