"""EscortPerception: one camera frame in, one Observation out (the run-time path).

Per frame (docs/model-format.md has the model folder it loads):

1. resize the BGR frame to the model's input size, RGB in [0, 1];
2. one network pass: YOLOS backbone + dense person head (or detection tokens);
3. people = the decoded boxes (docs/model-format.md) scoring at least the person score
   (the model's, or ``min_person_score``); their person vectors;
4. ReID: each person's embedding; the subject is chosen by the associator
   (:class:`escort_robot.tracking.associator.Associator`: the appearance gallery, the
   paper's rule or, given the tracker's predicted box for the frame, the gated rule),
   which this object holds for its escort;
5. the subject's action vector (None when absent) goes into the action window
   (ActionStream, w frames), whose head gives the action probabilities;
6. boxes are mapped back to the input frame's pixels.

What stays here is what belongs to the network: the person vectors, the ReID head, the
action window on the chosen subject's vectors, the real-image detector's schedule and
the vote on which detector leads the fusion (:class:`PrimaryVote`, fed whether the
chosen subject's box came from the real detector: it steers the fusion of the next
frames' boxes, a perception decision). The matching itself, and its state, live in
``tracking/``, so that the evaluation harness runs the robot's associator.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from escort_robot.config import PerceptionConfig
from escort_robot.perception.action_head import ActionStream
from escort_robot.perception.box_features import (
    PersonFeatureSpec,
    people_from_tokens,
    person_vectors,
)
from escort_robot.perception.dense_head import DEFAULT_PERSON_SCORE, decode_maps
from escort_robot.perception.engine import (
    BACKENDS,
    PRECISIONS,
    resolve_backend,
    resolve_precision,
)
from escort_robot.perception.export import ModelParts, read_model_dir
from escort_robot.perception.imaging import shrink_area
from escort_robot.perception.real_detector import (
    PrimaryVote,
    dense_only_factor,
    fuse_boxes,
)
from escort_robot.perception.reid import choose_reference_person
from escort_robot.perception.supply import SupplyError
from escort_robot.perception.teachers import PersonDetector, real_detector_for
from escort_robot.perception.yolos import YolosOutput, normalise_pixels
from escort_robot.tracking.associator import Associator, AssociatorConfig, SubjectChoice
from escort_robot.tracking.gallery import AppearanceGallery
from escort_robot.types import BoxPx, Observation, PersonDetection

REAL_DETECTOR_MODES = ("auto", "on", "off")
log = logging.getLogger(__name__)
# The configuration's defaults are the pipeline's: written once, in escort_robot.config.
_SECTION = PerceptionConfig()
_SECTION_KEYS = tuple(PerceptionConfig.model_fields)


@dataclass(frozen=True)
class PipelineConfig:
    """The perception section as the pipeline reads it. Every default is the typed
    configuration's (:class:`escort_robot.config.PerceptionConfig`, which documents each
    value with its unit and range; ``config/defaults.yaml`` repeats them and a test keeps
    the two equal): written once, there."""

    reid_threshold: float | None = _SECTION.reid_threshold  # L2; None: the model's (paper 1.5)
    # Heat (or token probability) from which a box is a person; None: the model's own
    # (its dense head's person_score, DEFAULT_PERSON_SCORE for detection tokens).
    min_person_score: float | None = _SECTION.min_person_score
    max_people: int = _SECTION.max_people
    # The matcher's values, carried for tracking.associator.AssociatorConfig (which says
    # what each does): the section keeps them so that `replay --set perception.KEY` and
    # the YAML stay as they were.
    use_motion_gate: bool = _SECTION.use_motion_gate  # use the tracker's predicted box if given
    gallery_size: int = _SECTION.gallery_size
    motion_weight: float = _SECTION.motion_weight
    motion_gate: float = _SECTION.motion_gate
    height_gate: float = _SECTION.height_gate
    confident_fraction: float = _SECTION.confident_fraction
    confident_margin: float = _SECTION.confident_margin
    confident_motion: float = _SECTION.confident_motion
    gallery_anchor_factor: float = _SECTION.gallery_anchor_factor
    gallery_every_frames: int = _SECTION.gallery_every_frames
    track_factor: float = _SECTION.track_reid_factor  # the section's track_reid_factor
    track_floor: float = _SECTION.track_floor
    track_history_frames: int = _SECTION.track_history_frames
    track_min_history: int = _SECTION.track_min_history
    track_memory_frames: int = _SECTION.track_memory_frames
    bystander_memory_frames: int = _SECTION.bystander_memory_frames
    bystander_size: int = _SECTION.bystander_size
    bystander_margin: float = _SECTION.bystander_margin
    bystander_max_overlap: float = _SECTION.bystander_max_overlap
    action_min_valid_frames: int | None = _SECTION.action_min_valid_frames  # None: half of w
    # The expected action window w, checked against the model's; None: the model's,
    # unchecked (the configuration's perception.window_frames is what a robot checks).
    window_frames: int | None = None
    backend: str = _SECTION.backend  # auto | torch | onnx | onnx-int8 (perception.engine)
    precision: str = _SECTION.precision  # torch backend: auto | fp32 | bf16 (autocast)
    threads: int | None = _SECTION.threads  # torch / ORT / OpenCV threads; None: leave as is
    # The model's real-image detector (perception.real_detector), fused with the dense
    # head: "auto" uses it when it has been fetched (a warning once when not), "on"
    # requires it (an error naming the fetch command), "off" runs the dense head alone.
    real_detector: str = _SECTION.real_detector
    # It starts on every n-th network pass; the passes between fuse the boxes it found last.
    real_detector_every_frames: int = _SECTION.real_detector_every_frames
    # Its boxes join the next pass (one frame late) so it never holds a frame up; the first
    # pass after a reset waits for its own. False: every pass it starts on waits for it.
    real_detector_pipelined: bool = _SECTION.real_detector_pipelined

    def __post_init__(self) -> None:
        if self.reid_threshold is not None and not (
            math.isfinite(self.reid_threshold) and self.reid_threshold >= 0
        ):
            raise ValueError(f"reid_threshold = {self.reid_threshold}: must be finite and >= 0")
        if self.backend not in BACKENDS:
            raise ValueError(f"backend {self.backend!r}: choose one of {', '.join(BACKENDS)}")
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision {self.precision!r}: choose auto, fp32 or bf16")
        if self.max_people < 1:
            raise ValueError(f"max_people = {self.max_people}: must be >= 1")
        if self.min_person_score is not None and not 0.0 <= self.min_person_score < 1.0:
            raise ValueError(f"min_person_score = {self.min_person_score}: must be in [0, 1)")
        if self.real_detector not in REAL_DETECTOR_MODES:
            raise ValueError(
                f"real_detector {self.real_detector!r}: choose one of "
                f"{', '.join(REAL_DETECTOR_MODES)}"
            )
        if not 1 <= self.real_detector_every_frames <= 10:
            raise ValueError(
                f"real_detector_every_frames = {self.real_detector_every_frames}: must be in 1..10"
            )
        if self.threads is not None and self.threads < 1:
            raise ValueError(f"threads = {self.threads}: must be >= 1")
        self.associator_config()  # the matcher's values are checked there

    def associator_config(self) -> AssociatorConfig:
        """The matcher's values (tracking.associator), which this section carries."""
        return AssociatorConfig(**{name: getattr(self, name) for name in AssociatorConfig.names()})

    @classmethod
    def from_config(cls, perception: Any, **overrides: Any) -> PipelineConfig:
        """From the typed configuration's ``perception`` section (config.PerceptionConfig)."""
        # Same names but one: the section's track_reid_factor is track_factor here.
        renamed = {"track_reid_factor": "track_factor"}
        values = {renamed.get(name, name): getattr(perception, name) for name in _SECTION_KEYS}
        return cls(**{**values, **overrides})


@dataclass(frozen=True)
class FrameTiming:
    """Seconds spent on one frame: what the paper's t_r and t_a are measured from."""

    network_s: float  # resize, backbone, dense head, peak decoding, person vectors
    reid_s: float  # ReID head, distances, the choice (and the gallery update)
    action_s: float  # action window through the action head
    total_s: float

    @property
    def reidentification_s(self) -> float:
        """t_r: everything but the action head."""
        return self.total_s - self.action_s


@dataclass
class NetworkPass:
    """One frame through the per-frame network, before people are decoded from it."""

    rgb01: torch.Tensor  # [1, 3, h, w] the frame at the model's input size
    scale_px: torch.Tensor  # [4] (W, H, W, H) of the input frame: normalised -> pixels
    out: YolosOutput
    heat: torch.Tensor | None  # dense path: person probability map
    ltrb: torch.Tensor | None  # dense path: box sides per cell
    started_s: float  # timer reading when the frame arrived
    # The real-image detector's people (boxes [N, 4] normalised xyxy, scores [N]), or None.
    real: tuple[torch.Tensor, torch.Tensor] | None = None
    # Whether ``real`` is this frame's own (False: held from an earlier frame's run).
    real_own: bool = True


@dataclass
class FrameDetections:
    """One frame through the network: its people and their person vectors."""

    boxes_n: torch.Tensor  # [N, 4] xyxy normalised to the frame, best score first
    boxes_px: torch.Tensor  # [N, 4] the same in the input frame's pixels
    scores: torch.Tensor  # [N]
    vectors: torch.Tensor  # [N, d] the ReID head's person vectors
    out: YolosOutput  # the network pass (patch tokens for more person vectors)
    rgb01: torch.Tensor  # [1, 3, h, w] the frame at the model's input size
    scale_px: torch.Tensor  # [4] (W, H, W, H) of the input frame: normalised -> pixels
    started_s: float  # timer reading when the frame arrived
    # [N] bool: the box is the real-image detector's (None: it did not run)
    from_real: torch.Tensor | None = None
    # [N] bool: both detectors found this person (None: the real detector did not run)
    shared: torch.Tensor | None = None
    # [N, 4] the real-image detector's box of each person, normalised (its own box, or
    # the one overlapping a dense box at merge_iou or more); NaN rows where it has none
    real_boxes_n: torch.Tensor | None = None

    def real_box_px(self, index: int) -> BoxPx | None:
        """The real-image detector's box of person ``index`` in input pixels (None: none)."""
        if self.real_boxes_n is None:
            return None
        row = self.real_boxes_n[index]
        if not bool(torch.isfinite(row).all()):
            return None
        return BoxPx(*(float(v) for v in (row * self.scale_px).tolist()))

    def above(self, min_score: float) -> FrameDetections:
        """Only the people scoring at least ``min_score``."""
        keep = self.scores >= min_score
        return replace(
            self,
            boxes_n=self.boxes_n[keep],
            boxes_px=self.boxes_px[keep],
            scores=self.scores[keep],
            vectors=self.vectors[keep],
            from_real=self.from_real[keep] if self.from_real is not None else None,
            shared=self.shared[keep] if self.shared is not None else None,
            real_boxes_n=self.real_boxes_n[keep] if self.real_boxes_n is not None else None,
        )


class EscortPerception:
    """The per-frame run-time path; see the module docstring."""

    def __init__(
        self,
        parts: ModelParts,
        config: PipelineConfig | None = None,
        timer: Callable[[], float] = time.perf_counter,
    ) -> None:
        self.parts = parts
        config = config or PipelineConfig()
        # "auto" becomes what suits this CPU (perception.engine); config holds the choice.
        backend = resolve_backend(config.backend, parts.onnx)
        precision = config.precision
        if backend == "torch":
            precision = resolve_precision(precision)
        elif precision == "auto":
            precision = "fp32"  # the ONNX graphs have their own (fp32 or int8 weights)
        person_score = config.min_person_score
        if person_score is None:
            person_score = (
                parts.dense_head.spec.person_score
                if parts.dense_head is not None
                else DEFAULT_PERSON_SCORE
            )
        self.config = config = replace(
            config, backend=backend, precision=precision, min_person_score=person_score
        )
        self.timer = timer  # measures latency only; never decides anything
        if config.threads is not None:
            torch.set_num_threads(config.threads)
            # OpenCV (resizing here, JPEG decoding in the camera thread) would otherwise
            # spread over every core and fight torch: measured p99 73 -> 54 ms end to end.
            cv2.setNumThreads(config.threads)
        self.input_size_hw = parts.input_hw()
        self.threshold = (
            parts.reid_threshold if config.reid_threshold is None else config.reid_threshold
        )
        spec = parts.backbone.spec
        if config.backend == "torch":
            parts.backbone.precompute_position_embeddings(*self.input_size_hw)
            self._net: Callable[[torch.Tensor], Any] = self._torch_net
            action_head: Any = parts.action_head
        else:
            from escort_robot.perception.onnx_backend import OnnxActionHead, OnnxFrameNet

            suffix = "_int8" if config.backend == "onnx-int8" else ""
            for name in (f"frame{suffix}", f"action{suffix}"):
                if name not in parts.onnx:
                    raise ValueError(
                        f"backend {config.backend}: the model folder has no {name} ONNX file "
                        "(run `escort-robot export --model DIR --out DIR`)"
                    )
            self._net = OnnxFrameNet(
                parts.onnx[f"frame{suffix}"],
                spec.patch_size,
                spec.person_class_index,
                self.input_size_hw,
                config.threads,
            )
            action_head = OnnxActionHead(
                parts.onnx[f"action{suffix}"], parts.action_head.spec, config.threads
            )
        window = parts.action_head.spec.window
        if config.window_frames is not None and config.window_frames != window:
            raise ValueError(
                f"perception.window_frames = {config.window_frames}, but the model's action "
                f"head was trained on windows of {window} frames"
            )
        self.stream = ActionStream(action_head, config.action_min_valid_frames)
        # The matcher and its state (tracking.associator): this escort's gallery and match
        # level, fed each frame's embeddings and the tracker's predicted box.
        self.associator = Associator(self.threshold, config.associator_config())
        self.last_timing = FrameTiming(0.0, 0.0, 0.0, 0.0)
        self.real_detector = self._real_detector(parts, config)
        # The real-image detector runs on its own thread beside the frame network (both
        # release the GIL in ONNX Runtime / torch), so a frame costs the slower of the two.
        self._beside: ThreadPoolExecutor | None = None
        # The schedule (PipelineConfig.real_detector_*): passes since the reset, the run
        # started on the last pass (pipelined) and the boxes of the last run that ended.
        self._passes = 0
        self._forget_schedule = False  # forget_frames() asked; the next scheduled pass clears
        self._real_pending: Future[tuple[torch.Tensor, torch.Tensor]] | None = None
        self._real_held: tuple[torch.Tensor, torch.Tensor] | None = None
        self.vote = PrimaryVote(parts.real_detector) if parts.real_detector else None
        if self.real_detector is not None:
            self._beside = ThreadPoolExecutor(1, thread_name_prefix="real-detector")

    @staticmethod
    def _real_detector(parts: ModelParts, config: PipelineConfig) -> PersonDetector | None:
        if parts.real_detector is None or config.real_detector == "off":
            if config.real_detector == "on":
                raise ValueError("real_detector 'on': this model folder names no real_detector")
            return None
        spec = parts.real_detector
        try:
            return real_detector_for(spec, threads=config.threads or 1)
        except SupplyError as exc:
            if spec.fallback:
                try:
                    found = real_detector_for(
                        replace(spec, name=spec.fallback), threads=config.threads or 1
                    )
                except SupplyError:
                    pass
                else:
                    log.warning("real_detector: %s; running %s instead", exc, spec.fallback)
                    return found
            if config.real_detector == "on":
                raise ValueError(str(exc)) from exc
            log.warning(
                "perception runs on the synthetic-trained dense head alone, which misses "
                "most real people: %s",
                exc,
            )
            return None

    @property
    def uses_real_detector(self) -> bool:
        return self.real_detector is not None

    # --- construction -------------------------------------------------------------------

    @classmethod
    def load(cls, model_dir: Path | str, config: PipelineConfig | None = None) -> EscortPerception:
        """A model folder (docs/model-format.md); the backend is ``config.backend``."""
        return cls(read_model_dir(model_dir), config)

    @classmethod
    def from_modules(cls, config: PipelineConfig | None = None, **parts: Any) -> EscortPerception:
        """From modules in memory (ModelParts' fields): random-weight tests and benches."""
        return cls(ModelParts(**parts), config)

    def with_config(self, **changes: Any) -> EscortPerception:
        """The same model with a changed configuration and a fresh state."""
        return EscortPerception(self.parts, replace(self.config, **changes), self.timer)

    # --- per frame ----------------------------------------------------------------------

    def reset(self, keep_reference: bool = False) -> None:
        """A new escort: forget the action window, the gallery and (unless kept) the
        reference."""
        self.stream.reset()
        self.associator.reset(keep_reference)
        if self.vote is not None:
            self.vote.reset()
        self.forget_frames()

    def forget_frames(self) -> None:
        """Drop the real-image detector's boxes of earlier frames (another sequence comes):
        the next pass waits for its own. Only a flag is set here; the next scheduled
        :meth:`network_pass` clears the schedule itself, because in the runtime's two
        stages :meth:`reset` (a new escort, on the perception thread) would otherwise
        change the schedule while the network thread is inside a pass using it."""
        self._forget_schedule = True

    def _clear_schedule(self) -> None:
        self._forget_schedule = False
        pending, self._real_pending = self._real_pending, None
        if pending is not None:
            pending.cancel()
        self._real_held = None
        self._passes = 0

    @property
    def primary_detector(self) -> str:
        """Which detector leads the fusion now: "real", "dense" (real_detector.PrimaryVote),
        or "dense" when no real-image detector runs."""
        if self.real_detector is None or self.vote is None:
            return "dense"
        return self.vote.primary

    @property
    def gallery(self) -> AppearanceGallery:
        """The associator's appearance gallery (reference and recent views)."""
        return self.associator.gallery

    @property
    def track_threshold(self) -> float | None:
        """The associator's bound from the subject's recent matches (None: not yet)."""
        return self.associator.track_threshold

    @property
    def person_score(self) -> float:
        """The heat from which a box is a person: the configuration's, else the model's."""
        score = self.config.min_person_score
        assert score is not None  # resolved when constructed
        return score

    @property
    def enrolled(self) -> bool:
        return self.associator.enrolled

    @property
    def needs_ego_speed(self) -> bool:
        """The action head takes the robot's own speed: pass ``ego_speed_mps`` each frame."""
        return self.parts.action_features.use_ego

    @property
    def enrol_min_score(self) -> float:
        """The score from which a box can be enrolled when the operator gives the box:
        each detector's box from its own threshold. The fusion demotes a box only the
        dense head found (heat h -> h * person_score / dense_only_score) while the real
        detector leads; the operator's box says who the escortee is, so a dense-only box
        on them counts from the dense head's own heat."""
        spec = self.parts.real_detector
        if self.real_detector is None or spec is None:
            return self.person_score
        return self.person_score * dense_only_factor(spec, self.person_score)

    def enrol(self, image_bgr: np.ndarray, box: BoxPx | None = None) -> bool:
        """Add one reference view: the person overlapping ``box`` (input-frame pixels) most,
        or the largest person. Several calls average into one reference. False when
        nobody (or nobody overlapping ``box``) is found."""
        score = self.enrol_min_score if box is not None else None
        return self.enrol_detections(self.detect(image_bgr, score), box) is not None

    def enrol_pass(self, net: NetworkPass) -> bool | None:
        """:meth:`enrol` (the largest person) on a frame's network pass already made, as the
        runtime's two stages hold it: the frame's network does not run a second time, so no
        frame is dropped while the escortee is enrolled. None when the pass fused the real
        detector's boxes of an earlier frame: the caller enrols on the frame itself."""
        if not net.real_own:
            return None
        return self.enrol_detections(self.people_in(net)) is not None

    def enrol_detections(self, found: FrameDetections, box: BoxPx | None = None) -> int | None:
        """:meth:`enrol` on a frame already through :meth:`detect`; returns the index of
        the person enrolled (None: nobody).

        With the real-image detector fused, the enrolled box also casts the first
        ``vote_min`` votes of :class:`PrimaryVote`: an escortee whom the dense head sees
        (alone, or with the real detector: the synthetic world, or a scene the real
        detector is blind to) is followed on the dense head's boxes from the first frame,
        instead of waiting for matches that the real detector's lead would hold back; one
        only the real detector found gives it the lead."""
        given = None
        if box is not None:
            given = torch.tensor([box.x1_px, box.y1_px, box.x2_px, box.y2_px])
        index = choose_reference_person(found.boxes_px, given)
        if index is not None:
            self.associator.enrol(self._embed(found.vectors[index : index + 1])[0])
            if found.from_real is not None and self.vote is not None:
                # A person both detectors found is enrolled on the dense head's lead: the
                # model's own boxes, the ones its ReID and action heads learnt on. Matches
                # that only the real detector finds hand it the lead within a few frames.
                alone = bool(found.from_real[index]) and not self._shared(found, index)
                for _ in range(self.vote.spec.vote_min):
                    self.vote.record(alone)
        return index

    def process(
        self,
        image_bgr: np.ndarray,
        stamp_s: float,
        frame_index: int,
        predicted_box: BoxPx | None = None,
        ego_speed_mps: float | None = None,
    ) -> Observation:
        """One frame -> Observation; ``predicted_box`` (the tracker's prediction for this
        frame, input-frame pixels) switches to the gated rule when the config allows;
        ``ego_speed_mps`` is the robot's forward speed when the frame was taken (odometry),
        needed when the action head takes it (:attr:`needs_ego_speed`)."""
        return self.observe(
            self.detect(image_bgr, scheduled=True),
            stamp_s,
            frame_index,
            predicted_box,
            ego_speed_mps,
        )

    def detect(
        self, image_bgr: np.ndarray, min_score: float | None = None, scheduled: bool = False
    ) -> FrameDetections:
        """Steps 1-3: the network pass, the people in it and their person vectors.

        By default the real-image detector runs on this very frame, outside the robot's
        schedule (a frame on its own: enrolment, `escort-robot detect`, per-frame
        evaluation); ``scheduled`` follows the schedule as :meth:`process` does (a stream of
        consecutive frames, as the robot sees them).
        """
        return self.people_in(self.network_pass(image_bgr, scheduled), min_score)

    def network_pass(self, image_bgr: np.ndarray, scheduled: bool = True) -> NetworkPass:
        """Step 1 alone: resize and the per-frame network (the bulk of a frame's cost).

        It reads no per-escort state, so one thread may run it on frame k+1 while another
        runs :meth:`finish` on frame k (the runtime's two-stage perception). With
        ``scheduled`` (the robot's stream of frames) the real-image detector follows
        PipelineConfig's real_detector_every_frames / real_detector_pipelined; without, it
        runs on this frame and the schedule is left as it was.
        """
        t0 = self.timer()
        rgb01, scale = self._prepare(image_bgr)
        if self.real_detector is None or self._beside is None:
            out, heat, ltrb = self._net(rgb01)
            return NetworkPass(rgb01, scale, out, heat, ltrb, t0, None)
        if not scheduled:
            alone = self._beside.submit(self.real_detector, image_bgr)
            out, heat, ltrb = self._net(rgb01)
            return NetworkPass(rgb01, scale, out, heat, ltrb, t0, alone.result())
        # The real-image detector on its own thread beside the frame network. Its schedule
        # depends on the frame count alone, never on timing, so a replay fuses the same
        # boxes into the same frames.
        # The boxes it found last are held, not moved on at their velocity: moving them
        # measured worse on real footage (docs/real-footage.md), the detector's jitter
        # from run to run outweighing 1-2 frames of walking.
        c = self.config
        if self._forget_schedule:
            self._clear_schedule()
        starts = self._passes % c.real_detector_every_frames == 0
        self._passes += 1
        earlier, self._real_pending = self._real_pending, None
        own: Future[tuple[torch.Tensor, torch.Tensor]] | None = None
        if starts:
            run = self._beside.submit(self.real_detector, image_bgr)
            if c.real_detector_pipelined and not (earlier is None and self._real_held is None):
                self._real_pending = run
            else:
                own = run
        out, heat, ltrb = self._net(rgb01)
        if earlier is not None:
            self._real_held = earlier.result()
        if own is not None:
            self._real_held = own.result()
        return NetworkPass(rgb01, scale, out, heat, ltrb, t0, self._real_held, own is not None)

    def people_in(self, net: NetworkPass, min_score: float | None = None) -> FrameDetections:
        """Steps 2-3 on a network pass: the people in it and their person vectors."""
        score = self.person_score if min_score is None else min_score
        boxes_n, scores, vectors, from_real, shared, real_boxes_n = self._people(net, score)
        return FrameDetections(
            boxes_n,
            boxes_n * net.scale_px,
            scores,
            vectors,
            net.out,
            net.rgb01,
            net.scale_px,
            net.started_s,
            from_real,
            shared,
            real_boxes_n,
        )

    def finish(
        self,
        net: NetworkPass,
        stamp_s: float,
        frame_index: int,
        predicted_box: BoxPx | None = None,
        ego_speed_mps: float | None = None,
    ) -> Observation:
        """:meth:`process` after its :meth:`network_pass`: steps 2-6, in frame order."""
        found = self.people_in(net)
        return self.observe(found, stamp_s, frame_index, predicted_box, ego_speed_mps)

    def observe(
        self,
        found: FrameDetections,
        stamp_s: float,
        frame_index: int,
        predicted_box: BoxPx | None = None,
        ego_speed_mps: float | None = None,
    ) -> Observation:
        """Steps 4-6 on a frame's detections (each EscortPerception keeps its own state)."""
        t1 = self.timer()
        choice = self._choose(found.boxes_px, found.vectors, predicted_box, frame_index)
        if choice.index is not None and found.from_real is not None and self.vote is not None:
            self.vote.record(bool(found.from_real[choice.index]), self._shared(found, choice.index))
        t2 = self.timer()
        probs = None
        if self.enrolled:
            action_vector = None
            if choice.index is not None:
                action_vector = self.action_vector(found, choice.index, ego_speed_mps)
            pushed = self.stream.push(action_vector)
            if choice.index is not None and pushed is not None:
                probs = (pushed[0], pushed[1], pushed[2])
        t3 = self.timer()
        people = tuple(
            PersonDetection(
                box=BoxPx(*(float(v) for v in found.boxes_px[i].tolist())),
                score=float(found.scores[i]),
                reid_distance=float(choice.distances[i]) if choice.distances.numel() else None,
                real_box=found.real_box_px(i),
            )
            for i in range(found.boxes_px.shape[0])
        )
        t0 = found.started_s
        self.last_timing = FrameTiming(t1 - t0, t2 - t1, t3 - t2, t3 - t0)
        return Observation(
            stamp_s=stamp_s,
            frame_index=frame_index,
            subject=people[choice.index] if choice.index is not None else None,
            people=people,
            action_probs=probs,
            latency_s=t3 - t0,
        )

    def action_vector(
        self, found: FrameDetections, index: int, ego_speed_mps: float | None = None
    ) -> torch.Tensor:
        """The person vector the action head takes for person ``index`` of a frame."""
        parts = self.parts
        if parts.dense_head is None or parts.action_features == parts.reid_features:
            return found.vectors[index]
        boxes = found.boxes_n[index : index + 1]
        return self.vectors_for(found, boxes, parts.action_features, ego_speed_mps)[0]

    def at_boxes(self, found: FrameDetections, boxes_px: torch.Tensor) -> FrameDetections:
        """The frame's pass with given boxes [K, 4] (input pixels) as its people, score 1:
        ground-truth boxes, to measure identity and actions apart from detection."""
        if self.parts.dense_head is None:
            raise ValueError("given boxes need the dense path's person vectors")
        boxes_n = (boxes_px.float() / found.scale_px).clamp(0.0, 1.0).reshape(-1, 4)
        return replace(
            found,
            boxes_n=boxes_n,
            boxes_px=boxes_n * found.scale_px,
            scores=torch.ones(boxes_n.shape[0]),
            vectors=self.vectors_for(found, boxes_n, self.parts.reid_features),
        )

    def vectors_for(
        self,
        found: FrameDetections,
        boxes_n: torch.Tensor,
        spec: PersonFeatureSpec,
        ego_speed_mps: float | None = None,
    ) -> torch.Tensor:
        """Person vectors [K, d] of any boxes [K, 4] (normalised xyxy) of a frame."""
        ego = None
        if spec.use_ego:
            if ego_speed_mps is None:
                raise ValueError(
                    "this model's action head takes the robot's speed: pass ego_speed_mps "
                    "(odometry's linear speed when the frame was taken)"
                )
            ego = torch.tensor([float(ego_speed_mps)])
        with torch.no_grad():
            return person_vectors(
                found.out, boxes_n, images_rgb01=found.rgb01, spec=spec, ego_speed_mps=ego
            )

    # --- steps --------------------------------------------------------------------------

    def _prepare(self, image_bgr: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """BGR uint8 [H, W, 3] -> (RGB [1, 3, h, w] in [0, 1], [4] px scale of the input)."""
        if not isinstance(image_bgr, np.ndarray) or image_bgr.ndim != 3 or image_bgr.shape[2] != 3:
            shape = getattr(image_bgr, "shape", None)
            raise ValueError(f"expected a BGR image [H, W, 3], got shape {shape}")
        if image_bgr.dtype != np.uint8:
            raise ValueError(f"expected a uint8 BGR image, got {image_bgr.dtype}")
        h0, w0 = image_bgr.shape[:2]
        h, w = self.input_size_hw
        if h0 >= h and w0 >= w:
            image_bgr = shrink_area(image_bgr, w, h)  # the image itself at the input size
        else:
            image_bgr = cv2.resize(image_bgr, (w, h), interpolation=cv2.INTER_LINEAR)
        rgb = np.ascontiguousarray(image_bgr[..., ::-1].transpose(2, 0, 1))
        pixels = torch.from_numpy(rgb).float().div_(255.0)[None]
        return pixels, torch.tensor([w0, h0, w0, h0], dtype=torch.float32)

    def _torch_net(
        self, rgb01: torch.Tensor
    ) -> tuple[YolosOutput, torch.Tensor | None, torch.Tensor | None]:
        parts = self.parts
        with (
            torch.no_grad(),
            torch.autocast("cpu", torch.bfloat16, self.config.precision == "bf16"),
        ):
            out = parts.backbone(normalise_pixels(rgb01))
            dense = (
                parts.dense_head(out.patch_tokens, out.fine_features)
                if parts.dense_head is not None
                else None
            )
        out.patch_tokens = out.patch_tokens.float()
        out.det_tokens, out.logits = out.det_tokens.float(), out.logits.float()
        out.pred_boxes = out.pred_boxes.float()
        if dense is None:
            return out, None, None
        return out, dense.heat_logits.float().sigmoid(), dense.ltrb_cells.float()

    def _people(
        self, net: NetworkPass, min_score: float
    ) -> tuple[
        torch.Tensor,
        torch.Tensor,
        torch.Tensor,
        torch.Tensor | None,
        torch.Tensor | None,
        torch.Tensor | None,
    ]:
        """(boxes [N, 4] normalised xyxy, scores [N], ReID person vectors [N, d], from the
        real-image detector [N] bool or None, found by both detectors [N] bool or None,
        the real-image detector's box of each [N, 4] or None: fuse_boxes's real_of)."""
        out, heat, ltrb, cfg = net.out, net.heat, net.ltrb, self.config
        if heat is None or ltrb is None:
            found = people_from_tokens(out, 0, min_score)
            keep = found.scores.argsort(descending=True)[: cfg.max_people]
            vectors = found.vectors[keep].float()
            return found.boxes_xyxy[keep], found.scores[keep], vectors, None, None, None
        assert self.parts.dense_head is not None
        spec = self.parts.dense_head.spec
        det = decode_maps(
            heat, ltrb, self.input_size_hw, spec.stride_px, min_score, cfg.max_people, spec.nms_iou
        )[0]
        boxes, scores = det.boxes_xyxy, det.scores
        from_real = shared = real_of = None
        if net.real is not None and self.parts.real_detector is not None:
            boxes, scores, from_real, shared, real_of = fuse_boxes(
                *net.real,
                boxes,
                scores,
                self.parts.real_detector,
                self.person_score,
                cfg.max_people,
                self.primary_detector,
            )
            keep = scores >= min_score
            boxes, scores, from_real, shared, real_of = (
                boxes[keep],
                scores[keep],
                from_real[keep],
                shared[keep],
                real_of[keep],
            )
        with torch.no_grad():
            vectors = person_vectors(
                out, boxes, images_rgb01=net.rgb01, spec=self.parts.reid_features
            )
        return boxes, scores, vectors, from_real, shared, real_of

    @staticmethod
    def _shared(found: FrameDetections, index: int) -> bool:
        return found.shared is not None and bool(found.shared[index])

    def _embed(self, vectors: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            return self.parts.reid_head(vectors.float())

    def _choose(
        self,
        boxes_px: torch.Tensor,
        vectors: torch.Tensor,
        predicted_box: BoxPx | None,
        frame_index: int,
    ) -> SubjectChoice:
        """The associator's choice on this frame's people (no ReID pass before enrolment)."""
        if not self.associator.enrolled or vectors.shape[0] == 0:
            return SubjectChoice(None, torch.zeros(0))
        return self.associator.choose(self._embed(vectors), boxes_px, predicted_box, frame_index)
