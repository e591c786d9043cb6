"""A real-image person detector (ONNX) beside the synthetic-trained dense head.

The shipped dense head learnt people from this project's renders only; on real footage
it finds about a third of the people and boxes bollards. A COCO-trained detector
(fetched and converted by ``escort-robot models fetch``, see :mod:`supply`; NanoDet by
default, SSDLite its fallback, :data:`DEFAULT_REAL_DETECTOR`) finds real people but
misses many rendered ones. The default model therefore runs both on every frame and
fuses their boxes (:func:`fuse_boxes`): the union, de-duplicated by IoU, the real
detector's box kept where both found someone (its boxes are tighter on real people),
and a box that only the dense head found kept only from a stricter heat
(``dense_only_score``), which removes the dense head's false boxes on real scenes.

Which detector leads is decided per escort (:class:`PrimaryVote`): while the escortee's
boxes mostly come from the dense head alone -- the synthetic world, whose rendered people
the real detector misses, or a real scene it is blind to -- the dense head leads and its
boxes keep their own heat; otherwise (and before anyone is matched) the real detector
leads. A person both found casts no vote. Measured in docs/real-footage.md.

Each network is read by its own reader
(:func:`~escort_robot.perception.teachers.real_detector_for`): SSDLite has the TensorFlow
Object Detection API's interface (:class:`OnnxPersonDetector`), NanoDet its GFL head
(:class:`~escort_robot.perception.teachers.NanoDetPersonDetector`).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from escort_robot.perception.box_ops import box_area, pairwise_intersection, pairwise_iou
from escort_robot.perception.supply import CATALOGUE, fetched_path

# The TensorFlow Object Detection API's interface (SSDLite): ``image_tensor`` uint8
# [1, H, W, 3] RGB of any size -> ``detection_boxes`` [1, K, 4] (y1, x1, y2, x2 in [0, 1]),
# ``detection_scores`` [1, K], ``detection_classes`` [1, K] (1 = person), ``num_detections``.
INPUT = "image_tensor:0"
OUTPUTS = ("detection_boxes:0", "detection_scores:0", "detection_classes:0", "num_detections:0")
PERSON_CLASS = 1


@dataclass(frozen=True)
class RealDetectorSpec:
    """How the real-image detector is read and fused (model.json's ``real_detector``)."""

    name: str = "ssdlite-person"  # the fetched network (supply.CATALOGUE)
    # Run instead when ``name`` is not fetched (with a warning); "" for none.
    fallback: str = ""
    min_score: float = 0.4  # a real-detector box from this score is a person
    # A box only the dense head found needs this heat (the dense head's own threshold is
    # lower): measured on real and synthetic frames, docs/real-footage.md.
    dense_only_score: float = 0.7
    # While the dense head leads, a box only the real detector found needs this score:
    # there it is mostly a second, looser box of someone the dense head already boxed
    # (IoU under merge_iou), rarely a person it missed (docs/real-footage.md).
    real_only_score: float = 0.6
    merge_iou: float = 0.5  # boxes of both overlapping this much are one person
    # While the real detector leads, a dense-only box that holds a real-detector person
    # at least this tall (a share of its own height; the person's box at least 80 %
    # inside it) is the dense head's box around a group, not a person the real detector
    # missed: dropped. On a real street these were most of the fused false boxes
    # (docs/real-footage.md); a person behind a close escortee is far shorter.
    group_min_height: float = 0.4
    # The dense head leads once at least this share of the escortee's last matches were
    # boxes only it found (over the last ``vote_frames`` matches, from ``vote_min`` on).
    dense_lead_fraction: float = 0.5
    vote_frames: int = 30
    vote_min: int = 5
    input_max_side_px: int = 640  # SSDLite: frames are shrunk to this before the graph (it
    # resizes to 300x300 itself; a 1080p frame through the graph's own resize costs more)
    # NanoDet: the frame is scaled so that its long side is this many pixels (a multiple of
    # 32; 416, the size it shipped at). 512 holds a distant person that 416 loses (a
    # corridor's 40-55 px walker: recall 0.786 -> 0.952) at about 1.3x the time, and in a
    # dense crowd reads other boxes than labels made at 416 hold (docs/real-footage.md).
    input_long_side_px: int = 416

    def __post_init__(self) -> None:
        if not 1 <= self.vote_min <= self.vote_frames:
            raise ValueError(
                f"real_detector.vote_min = {self.vote_min}, vote_frames = {self.vote_frames}: "
                "need 1 <= vote_min <= vote_frames"
            )
        for name in (
            "min_score",
            "dense_only_score",
            "real_only_score",
            "merge_iou",
            "dense_lead_fraction",
            "group_min_height",
        ):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"real_detector.{name} = {v}: must be in [0, 1]")
        for key in ("name", "fallback"):
            value = getattr(self, key)
            if (value or key == "name") and value not in CATALOGUE:
                known = ", ".join(sorted(CATALOGUE))
                raise ValueError(
                    f"real_detector.{key} = {value!r}: not a network this "
                    f"project fetches (known: {known})"
                )
        if self.input_max_side_px < 32:
            raise ValueError(f"real_detector.input_max_side_px = {self.input_max_side_px}")
        side = self.input_long_side_px
        if not 32 <= side <= 1280 or side % 32:
            raise ValueError(
                f"real_detector.input_long_side_px = {side}: a multiple of 32 in 32..1280"
            )

    @classmethod
    def from_json(cls, data: object) -> RealDetectorSpec:
        if not isinstance(data, dict):
            raise ValueError("real_detector must be an object")
        allowed = set(cls.__dataclass_fields__)
        unknown = set(data) - allowed
        if unknown:
            raise ValueError(f"real_detector: unknown keys {sorted(unknown)}")
        return cls(**data)


# What the shipped model names (escort_robot/models/default/model.json), and what a
# model assembled from training runs gets when its runs name no real detector.
DEFAULT_REAL_DETECTOR = RealDetectorSpec(name="nanodet-coco", fallback="ssdlite-person")


class PrimaryVote:
    """Which detector leads the fusion: the one whose boxes the escortee is matched on."""

    def __init__(self, spec: RealDetectorSpec) -> None:
        self.spec = spec
        self._dense_only: deque[bool] = deque(maxlen=spec.vote_frames)

    def record(self, subject_from_real: bool, shared: bool = False) -> None:
        """One match of the escortee: on a box of the real detector or the dense head;
        a person both found (``shared``) says nothing about which one sees them."""
        if not shared:
            self._dense_only.append(not subject_from_real)

    def reset(self) -> None:
        self._dense_only.clear()

    @property
    def primary(self) -> str:
        votes = self._dense_only
        if len(votes) < self.spec.vote_min:
            return "real"
        dense = sum(votes) / len(votes)
        return "dense" if dense >= self.spec.dense_lead_fraction else "real"


def onnx_session(path: Path, threads: int | None) -> Any:
    """An ONNX Runtime CPU session of ``path`` (``threads`` intra-op threads, None: ORT's
    default); ValueError naming the file when it does not load."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    if threads is not None:
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
    try:
        return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own untyped errors
        raise ValueError(f"{path}: not a loadable ONNX graph ({exc})") from exc


class OnnxPersonDetector:
    """The fetched detector in ONNX Runtime: BGR frame -> person boxes (normalised xyxy)."""

    def __init__(self, path: Path, spec: RealDetectorSpec, threads: int | None = None) -> None:
        self.spec = spec
        self.path = path
        self.session = onnx_session(path, threads)
        names = {i.name for i in self.session.get_inputs()}
        if INPUT not in names:
            raise ValueError(f"{path}: no input {INPUT!r} (found {sorted(names)})")

    @classmethod
    def fetched(
        cls, spec: RealDetectorSpec, threads: int | None = None, store: Path | None = None
    ) -> OnnxPersonDetector:
        """The network ``spec.name`` from the store, its checksum verified."""
        return cls(fetched_path(spec.name, store), spec, threads)

    def __call__(self, image_bgr: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """(boxes [N, 4] xyxy in [0, 1] of the frame, scores [N]), best first."""
        h, w = image_bgr.shape[:2]
        scale = self.spec.input_max_side_px / max(h, w)
        if scale < 1.0:
            image_bgr = cv2.resize(
                image_bgr, (round(w * scale), round(h * scale)), interpolation=cv2.INTER_AREA
            )
        rgb = np.ascontiguousarray(image_bgr[None, ..., ::-1])
        boxes, scores, classes, num = self.session.run(list(OUTPUTS), {INPUT: rgb})
        n = int(num[0])
        boxes, scores, classes = boxes[0, :n], scores[0, :n], classes[0, :n]
        keep = (classes.astype(np.int64) == PERSON_CLASS) & (scores >= self.spec.min_score)
        yxyx = torch.from_numpy(np.ascontiguousarray(boxes[keep], dtype=np.float32))
        xyxy = yxyx[:, [1, 0, 3, 2]].clamp(0.0, 1.0)  # [N, 4]
        s = torch.from_numpy(np.ascontiguousarray(scores[keep], dtype=np.float32))
        order = s.argsort(descending=True)
        return xyxy[order], s[order]


def only_factor(needed_score: float, person_score: float) -> float:
    """What :func:`fuse_boxes` multiplies a box only the trailing detector found by:
    person_score / needed_score (at most 1), so that ``person_score`` keeps it exactly
    from ``needed_score``."""
    return min(1.0, person_score / max(needed_score, 1e-6))


def dense_only_factor(spec: RealDetectorSpec, person_score: float) -> float:
    """The factor of a dense-only box's heat while the real detector leads."""
    return only_factor(spec.dense_only_score, person_score)


def holds_a_person(
    boxes: torch.Tensor, people: torch.Tensor, min_height: float, inside: float = 0.8
) -> torch.Tensor:
    """[N] bool: box n holds one of ``people`` (xyxy), at least ``inside`` of that
    person's box within it, and that person at least ``min_height`` of box n's height."""
    if not boxes.numel() or not people.numel():
        return torch.zeros(boxes.shape[0], dtype=torch.bool)
    common = pairwise_intersection(boxes, people)  # [N, P]
    area = box_area(people).clamp(min=1e-12)[None, :]
    tall = (people[None, :, 3] - people[None, :, 1]) >= min_height * (
        boxes[:, None, 3] - boxes[:, None, 1]
    )
    return ((common / area >= inside) & tall).any(dim=1)


def fuse_boxes(
    real_boxes: torch.Tensor,
    real_scores: torch.Tensor,
    dense_boxes: torch.Tensor,
    dense_scores: torch.Tensor,
    spec: RealDetectorSpec,
    person_score: float,
    max_people: int,
    primary: str = "real",
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """One person list from both detectors (module docstring): boxes [N, 4], scores [N],
    from_real [N] bool (the box is the real detector's), shared [N] bool (both detectors
    found this person), real_of [N, 4] (the real detector's box of this person: the box
    itself where it is the real detector's, else the real box overlapping it most at
    ``merge_iou`` or more; a NaN row where it has none; the tracker ranges by it,
    docs/tracking.md, "The real detector's box for range").

    Boxes of both overlapping (IoU >= merge_iou) are one person, and the ``primary``
    detector's box is kept. With ``primary`` "real" (the default: a robot meets real
    people) a box only the dense head found is rescaled,

        s' = s * person_score / dense_only_score          (s: the dense head's heat)

    so that the pipeline's one threshold ``person_score`` keeps it exactly when its heat
    reaches ``dense_only_score``, and the ranking an AP curve needs is kept. With
    ``primary`` "dense" (the escortee is being seen by the dense head, not the real
    detector: the synthetic world, or a scene the real detector is blind to) the roles
    swap: the dense head's box wins, keeping its heat, and a box only the real detector
    found is rescaled the same way with ``real_only_score``,

        s' = s * person_score / real_only_score

    (on the synthetic test split those are mostly a second box of someone the dense head
    boxed, its box a frame or two old and looser: AP50 0.704 -> 0.711 there, int8).
    """
    if primary not in ("real", "dense"):
        raise ValueError(f"primary {primary!r}: 'real' or 'dense'")
    overlap = None
    real_shared = torch.zeros(real_boxes.shape[0], dtype=torch.bool)
    dense_shared = torch.zeros(dense_boxes.shape[0], dtype=torch.bool)
    dense_real_of = torch.full((dense_boxes.shape[0], 4), float("nan"))
    if dense_boxes.numel() and real_boxes.numel():
        overlap = pairwise_iou(dense_boxes, real_boxes)[0]  # [Nd, Nr]
        real_shared = overlap.max(dim=0).values >= spec.merge_iou
        best, which = overlap.max(dim=1)
        dense_shared = best >= spec.merge_iou
        dense_real_of[dense_shared] = real_boxes[which[dense_shared]]
    if primary == "real":
        if overlap is not None:
            new = ~dense_shared & ~holds_a_person(dense_boxes, real_boxes, spec.group_min_height)
            dense_boxes, dense_scores = dense_boxes[new], dense_scores[new]
            dense_shared, dense_real_of = dense_shared[new], dense_real_of[new]
        dense_scores = dense_scores * dense_only_factor(spec, person_score)
    else:
        if overlap is not None:
            new = ~real_shared  # real boxes nobody dense covers
            real_boxes, real_scores, real_shared = (
                real_boxes[new],
                real_scores[new],
                real_shared[new],
            )
        real_scores = real_scores * only_factor(spec.real_only_score, person_score)
    boxes = torch.cat((real_boxes.reshape(-1, 4), dense_boxes.reshape(-1, 4)))
    scores = torch.cat((real_scores.reshape(-1), dense_scores.reshape(-1)))
    from_real = torch.cat(
        (
            torch.ones(real_scores.numel(), dtype=torch.bool),
            torch.zeros(dense_scores.numel(), dtype=torch.bool),
        )
    )
    shared = torch.cat((real_shared, dense_shared))
    real_of = torch.cat((real_boxes.reshape(-1, 4), dense_real_of.reshape(-1, 4)))
    order = scores.argsort(descending=True)[:max_people]
    return boxes[order], scores[order], from_real[order], shared[order], real_of[order]
