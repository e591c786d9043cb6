"""The evaluation harness: every method on the same frames, one network pass per frame.

Per sequence of the split (docs/evaluation.md has the definitions):

1. enrolment at the first frame that shows the escortee well (visible fraction >= 0.6),
   from their labelled box -- the operator's choice in the real system;
2. every later frame goes once through the network (``EscortPerception.detect``); each
   method then decides on those same detections with its own state:

   - ``escorte``: the paper's rule (nearest to the reference under the threshold), the
     EscortE action head on its subject;
   - ``escorte_gated``: the gated rule with a gallery, fed the box a constant-velocity
     Kalman filter expects from its own previous answers (standing in for the tracker);
   - ``histogram_reid``: colour histograms instead of the ReID head, EscortE actions;
   - ``box_rule_action`` / ``gru_action``: the paper's subject, another action method.

   Action methods are also run on the ground-truth subject (the escortee's labelled box),
   as the paper evaluates its action head; that is the "action" column.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
from tqdm import tqdm

from escort_robot.evaluation.baselines import (
    HISTOGRAM_THRESHOLD,
    BoxRuleAction,
    GruActionHead,
    HistogramReidentifier,
)
from escort_robot.evaluation.metrics import JointFrame, truth_index
from escort_robot.perception.action_head import ActionHead, ActionStream
from escort_robot.perception.pipeline import EscortPerception, FrameDetections
from escort_robot.training.metrics import ImageDetections, ImageTruth, ReidFrame
from escort_robot.types import BoxPx

ENROL_MIN_VISIBLE = 0.6  # as training's ReID evaluation
SEEN_FRACTION = 0.3  # the escortee counts as in view from here (training's MIN_SEEN_FRACTION)
HARD_HEIGHT_FRACTION = 0.08  # AP: shorter boxes are "difficult" (training's data.py)


@dataclass(frozen=True)
class EvalConfig:
    split: str = "test"
    ap_min_score: float = 0.05  # detections kept for AP50 (the PR curve's tail)
    histogram_threshold: float = HISTOGRAM_THRESHOLD
    boxes: str = "detected"  # "truth": ReID and actions on the labelled boxes instead
    lost_after_frames: int = 15  # the box predictor gives up after this many misses
    max_sequences: int | None = None
    max_frames: int | None = None  # per sequence
    show_progress: bool = False


class BoxPredictor:
    """Where the method's subject box should be next: a constant-velocity Kalman filter
    (filterpy) on the box centre and log size, frame by frame, fed the method's own
    subject boxes; None before the first and more than ``lost_after_frames`` after the
    last.

    A stand-in for the robot's tracker, which smooths the escortee's floor position the
    same way (tracking.kalman). Extrapolating the last two boxes instead turned one
    loose box into a size trend: a few frames on, the escortee's own box was more than
    the height gate away from the prediction (97 of the 270 misses on dev).
    """

    CENTRE_SIGMA = 0.05  # measurement noise of the centre, in box heights
    LOG_SIZE_SIGMA = 0.08  # ... of log height and log width (~8 %)
    CENTRE_ACCEL = 0.01  # process noise: centre acceleration, box heights per frame^2
    LOG_SIZE_ACCEL = 0.002  # ... of log size per frame^2
    CENTRE_SPEED = 0.05  # initial velocity uncertainty, box heights per frame
    LOG_SIZE_SPEED = 0.01  # ... log size per frame

    def __init__(self, lost_after_frames: int) -> None:
        from filterpy.kalman import KalmanFilter

        self.lost_after_frames = lost_after_frames
        self._kf = KalmanFilter(dim_x=8, dim_z=4)
        self._kf.H = np.hstack([np.eye(4), np.zeros((4, 4))])
        self._last_seen: int | None = None  # the frame of the last box, the state's time

    def predict(self, frame_index: int) -> BoxPx | None:
        dt = self._elapsed(frame_index)
        if dt is None:
            return None
        x = self._transition(dt) @ self._kf.x
        return self._box(x.reshape(8))

    def update(self, frame_index: int, box: BoxPx | None) -> None:
        if box is None:
            return
        z = self._measurement(box)
        height = math.exp(float(z[2]))
        dt = self._elapsed(frame_index)
        if dt is None:
            self._start(z, height, frame_index)
            return
        if dt > 0:
            self._kf.predict(F=self._transition(dt), Q=self._process_noise(dt, height))
        self._kf.update(z.reshape(4, 1), R=self._measurement_noise(height))
        self._last_seen = frame_index

    def _elapsed(self, frame_index: int) -> int | None:
        """Frames since the last box; None before the first or past lost_after_frames."""
        if self._last_seen is None or frame_index - self._last_seen > self.lost_after_frames:
            return None
        return frame_index - self._last_seen

    # --- the model ---------------------------------------------------------------------

    def _start(self, z: np.ndarray, height: float, frame_index: int) -> None:
        self._kf.x = np.concatenate([z, np.zeros(4)]).reshape(8, 1)
        speeds = np.array([self.CENTRE_SPEED * height] * 2 + [self.LOG_SIZE_SPEED] * 2)
        self._kf.P = np.diag(np.concatenate([np.diag(self._measurement_noise(height)), speeds**2]))
        self._last_seen = frame_index

    @staticmethod
    def _transition(dt: int) -> np.ndarray:
        f = np.eye(8)
        f[:4, 4:] = dt * np.eye(4)
        return f

    def _process_noise(self, dt: int, height: float) -> np.ndarray:
        """White acceleration (as tracking.kalman), per coordinate."""
        accel = np.array([self.CENTRE_ACCEL * height] * 2 + [self.LOG_SIZE_ACCEL] * 2)
        q = np.diag(accel**2)
        return np.block([[dt**3 / 3.0 * q, dt**2 / 2.0 * q], [dt**2 / 2.0 * q, dt * q]])

    def _measurement_noise(self, height: float) -> np.ndarray:
        sigma = np.array([self.CENTRE_SIGMA * height] * 2 + [self.LOG_SIZE_SIGMA] * 2)
        return np.diag(sigma**2)

    @staticmethod
    def _measurement(box: BoxPx) -> np.ndarray:
        w = max(box.x2_px - box.x1_px, 1.0)
        h = max(box.y2_px - box.y1_px, 1.0)
        cx, cy = 0.5 * (box.x1_px + box.x2_px), 0.5 * (box.y1_px + box.y2_px)
        return np.array([cx, cy, math.log(h), math.log(w)])

    @staticmethod
    def _box(x: np.ndarray) -> BoxPx:
        cx, cy = float(x[0]), float(x[1])
        h, w = math.exp(float(x[2])), math.exp(float(x[3]))
        return BoxPx(cx - 0.5 * w, cy - 0.5 * h, cx + 0.5 * w, cy + 0.5 * h)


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
    return Truth(
        boxes_px=boxes,
        visible=torch.tensor([p.visible_fraction for p in people], dtype=torch.float32),
        escortee=escortee,
        escortee_visible=float(people[escortee].visible_fraction) if escortee is not None else 0.0,
        action=ACTION_NAMES.index(frame.action),
        ego_speed_mps=frame.robot.speed_mps if frame.robot is not None else None,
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
    ) -> None:
        head = perception.parts.action_head
        self.perception, self.gated, self.timer = perception, gated, timer
        self.histogram = HistogramReidentifier(config.histogram_threshold)
        self.histogram_stream = ActionStream(head)
        self.predictor = BoxPredictor(config.lost_after_frames)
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

        predicted = self.predictor.predict(t)
        gated_obs = self.gated.observe(found, 0.0, t, predicted_box=predicted, ego_speed_mps=ego)
        rec.time("escorte_gated_reid", self.gated.last_timing.reid_s)
        self.predictor.update(t, gated_obs.subject.box if gated_obs.subject else None)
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
) -> Records:
    """Run every method over ``config.split`` of a dataset in the escort format."""
    from escort_robot.world.dataset_format import load_frame

    if config.boxes not in ("detected", "truth"):
        raise ValueError(f"boxes {config.boxes!r}: choose 'detected' or 'truth'")
    root = Path(data_root)
    rec = Records()
    gated = perception.with_config(use_motion_gate=True)
    paper = perception.with_config(use_motion_gate=False)
    for name, ann, manifest in iterate_split(root, config.split, config):
        fy = manifest.camera.fy_px if manifest.camera is not None else 0.5 * ann.width_px
        run = SequenceRun(paper, gated, gru, fy, ann.fps, config, timer)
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
