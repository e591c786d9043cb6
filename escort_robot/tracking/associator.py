"""The associator: which of a frame's people is the escortee, against the track.

Perception hands over the frame's people (boxes in camera pixels, ReID embeddings);
the associator keeps everything a match is measured against -- the appearance gallery
(gallery.py), the subject's recent match level (the track threshold), when the gallery
last grew -- and picks the subject. The robot's perception thread and the evaluation
harness run this one object, fed the box the tracker predicts for the frame
(:meth:`escort_robot.tracking.tracker.SubjectTracker.predicted_box`, through the one
camera model).

The paper's rule: the person nearest the reference under the threshold (1.5 L2 in the
paper), else nobody.

The gated rule (beyond the paper; evaluated side by side in docs/evaluation.md).
Appearance alone follows the wrong person after a crossing with a look-alike, and a
single reference goes stale as lighting and pose change along a route. With the
tracker's predicted box P for this frame:

    motion_i = |c_i - c_P| / h_P + |log(h_i / h_P)|          (centre offset in body heights)
    a_i      = min over the gallery of |e_i - g|            (gallery: reference + recent)
    cost_i   = a_i + motion_weight * motion_i,   only for a_i < threshold, motion_i <= gate
                                                  and h_i / h_P within 1/height_gate..height_gate

Candidates must also satisfy a_i < track threshold = min(threshold,
max(track_floor * threshold, track_factor * median a of the subject's recent matches)):
the escortee matches their own gallery closely frame after frame (median ~0.45 against
a threshold of 2.27 in `lookalike_crossing`), while a look-alike crossing right in front
of them fits the prediction and passes the threshold at 1.6-1.9. The bound also holds
for the first track_memory_frames frames after the last match, prediction or not
(someone stepping in just as the track is dropped); after that it is learnt afresh, so
an escortee whose look changed while unseen is re-found under the full threshold.

The subject is the cheapest candidate; without a prediction (before the track starts,
or once it is lost: re-acquisition) it is the one with the smallest a_i under the
bound, so the recent views re-find an escortee whose look has drifted from the
enrolment. Its embedding joins the gallery (FIFO of ``gallery_size``, the enrolment
reference is never evicted) only when the match is confident: a_i well under the
threshold, still near the original reference, near the prediction, clearly nearer than
anyone else, and not too soon after the last addition. A far-away person never enters
the gallery: the motion gate rules them out first.

Bystanders (beyond the paper; koide3's person follower learns its target against the
people around it in the same spirit). The look-alikes of a venue match the escortee's
gallery at 1.0-1.6 while the escortee, half hidden behind one of them, can read 1.3: no
threshold on a_i alone tells the two apart. But the look-alike was in view *beside* the
escortee a moment before. So each confident match also remembers the other people of
its frame (their boxes clear of the subject's, their a_i at least confident_margin above
the subject's), for bystander_memory_frames frames, the newest bystander_size of them:

    b_i = min over the bystanders of |e_i - n|
    person i is no candidate while b_i + margin < a_i   (more like someone seen beside them)

in either branch (tracking, or re-acquiring without a prediction); off unless
perception.bystander_memory_frames is set (docs/evaluation.md has why). The escortee's own
views never become bystanders: their box is the subject's, and a second box on the
escortee (a torso, a head) overlaps it.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, fields

import numpy as np
import torch

from escort_robot.config import PerceptionConfig
from escort_robot.tracking.gallery import AppearanceGallery
from escort_robot.types import BoxPx

# The configuration's defaults are the associator's: written once, in escort_robot.config
# (its perception section, which documents each value with its unit and range).
_SECTION = PerceptionConfig()


@dataclass(frozen=True)
class AssociatorConfig:
    """The matcher's tuning values (the configuration's ``perception`` section)."""

    use_motion_gate: bool = _SECTION.use_motion_gate  # the gated rule when a box is predicted
    gallery_size: int = _SECTION.gallery_size  # recent confident embeddings beside the reference
    motion_weight: float = _SECTION.motion_weight  # cost (L2) of one body height of offset
    motion_gate: float = _SECTION.motion_gate  # offset (body heights): not the subject beyond
    # A box this many times shorter or taller than the predicted one is not the subject:
    # a part of the escortee's body (a torso boxed alone when they are too close to be
    # boxed whole), or someone at another range.
    height_gate: float = _SECTION.height_gate
    confident_fraction: float = _SECTION.confident_fraction  # gallery: a_i under this x threshold
    confident_margin: float = _SECTION.confident_margin  # ... everyone else this much farther
    confident_motion: float = _SECTION.confident_motion  # ... within this many body heights
    gallery_anchor_factor: float = _SECTION.gallery_anchor_factor  # ... of the reference
    gallery_every_frames: int = _SECTION.gallery_every_frames  # one addition per this many
    # A candidate must also be under track_factor times the median a_i of the subject's
    # last track_history_frames matches (never under track_floor times the threshold):
    # someone crossing right in front of the escortee fits the prediction but not how
    # closely the escortee has been matching. Forgotten after track_memory_frames frames
    # without a match; 0: off.
    track_factor: float = _SECTION.track_reid_factor
    track_floor: float = _SECTION.track_floor
    track_history_frames: int = _SECTION.track_history_frames
    track_min_history: int = _SECTION.track_min_history
    track_memory_frames: int = _SECTION.track_memory_frames
    # Bystanders (module docstring): the other people of a confident match's frame are
    # remembered this many frames (0: off), the newest bystander_size of them; a person
    # nearer one of them than to the escortee's gallery is not the escortee.
    bystander_memory_frames: int = _SECTION.bystander_memory_frames
    bystander_size: int = _SECTION.bystander_size
    # ... by at least this much (L2): b_i + bystander_margin < a_i.
    bystander_margin: float = _SECTION.bystander_margin
    # A box sharing more than this fraction of its own area with the subject's is not a
    # bystander (it may be a second box on the escortee, or the person they walk behind).
    bystander_max_overlap: float = _SECTION.bystander_max_overlap

    def __post_init__(self) -> None:
        if self.gallery_size < 1 or self.gallery_every_frames < 1:
            raise ValueError("gallery_size and gallery_every_frames must be >= 1")
        if not 1 <= self.track_min_history <= self.track_history_frames:
            raise ValueError(
                f"track_min_history = {self.track_min_history}, track_history_frames = "
                f"{self.track_history_frames}: need 1 <= track_min_history <= history"
            )
        if self.bystander_memory_frames < 0 or self.bystander_size < 1:
            raise ValueError(
                f"bystander_memory_frames = {self.bystander_memory_frames}, bystander_size = "
                f"{self.bystander_size}: need >= 0 and >= 1"
            )
        if not 0.0 <= self.bystander_max_overlap <= 1.0:
            raise ValueError(
                f"bystander_max_overlap = {self.bystander_max_overlap}: must be in [0, 1]"
            )
        if self.track_memory_frames < 1:
            raise ValueError(f"track_memory_frames = {self.track_memory_frames}: must be >= 1")
        if not 0.0 <= self.track_floor <= 1.0:
            raise ValueError(f"track_floor = {self.track_floor}: must be in [0, 1]")
        names = ("motion_weight", "motion_gate", "confident_margin", "confident_motion")
        for name in (*names, "track_factor", "bystander_margin"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} = {getattr(self, name)}: must be >= 0")
        if not self.height_gate > 1.0:
            raise ValueError(f"height_gate = {self.height_gate}: must be > 1 (a ratio)")

    @classmethod
    def names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))


def motion_costs(boxes_px: torch.Tensor, predicted: BoxPx) -> torch.Tensor:
    """[N, 4] xyxy pixels -> [N]: centre offset in predicted-box heights + |log height ratio|."""
    h_pred = max(predicted.height_px, 1.0)
    centre = torch.tensor([predicted.centre_x_px, 0.5 * (predicted.y1_px + predicted.y2_px)])
    centres = 0.5 * (boxes_px[:, :2] + boxes_px[:, 2:])  # [N, 2]
    heights = (boxes_px[:, 3] - boxes_px[:, 1]).clamp(min=1.0)
    return (centres - centre).norm(dim=-1) / h_pred + (heights / h_pred).log().abs()


def gated_motion_costs(
    boxes_px: torch.Tensor, predicted: BoxPx, height_gate: float
) -> torch.Tensor:
    """motion_costs, infinite (never the subject) where a box's height is off the
    predicted one's by more than the factor ``height_gate``."""
    heights = (boxes_px[:, 3] - boxes_px[:, 1]).clamp(min=1.0)
    off = (heights / max(predicted.height_px, 1.0)).log().abs()
    motion = motion_costs(boxes_px, predicted)
    return torch.where(off > math.log(height_gate), torch.inf, motion)


@dataclass(frozen=True)
class SubjectChoice:
    index: int | None  # into the frame's people; None: absent
    distances: torch.Tensor  # [N] the appearance distance the rule used
    confident: bool = False  # gated rule: the match may join the gallery


def choose_paper(reference_distances: torch.Tensor, threshold: float) -> SubjectChoice:
    """The paper's rule: nearest to the reference, if under the threshold."""
    if reference_distances.numel() == 0:
        return SubjectChoice(None, reference_distances)
    best = int(reference_distances.argmin())
    ok = float(reference_distances[best]) < threshold
    return SubjectChoice(best if ok else None, reference_distances)


def choose_gated(
    gallery_d: torch.Tensor,
    reference_d: torch.Tensor,
    motion: torch.Tensor,
    threshold: float,
    config: AssociatorConfig,
    accept_below: float | None = None,
) -> SubjectChoice:
    """The gated rule of the module docstring (a_i = gallery_d). ``accept_below``: a
    stricter bound on a_i while tracking (the track threshold); the gallery's confidence
    tests stay relative to ``threshold``."""
    bound = threshold if accept_below is None else min(threshold, accept_below)
    candidates = (gallery_d < bound) & (motion <= config.motion_gate)
    if not bool(candidates.any()):
        return SubjectChoice(None, gallery_d)
    cost = torch.where(candidates, gallery_d + config.motion_weight * motion, torch.inf)
    best = int(cost.argmin())
    a = float(gallery_d[best])
    others = torch.cat((gallery_d[:best], gallery_d[best + 1 :]))
    confident = (
        a < config.confident_fraction * threshold
        and float(reference_d[best]) < config.gallery_anchor_factor * threshold
        and float(motion[best]) <= config.confident_motion
        and bool((others >= a + config.confident_margin).all())
    )
    return SubjectChoice(best, gallery_d, confident)


class Associator:
    """One escort's matching state and rule (module docstring): enrol the reference,
    then :meth:`choose` the subject among each frame's people, in frame order."""

    def __init__(self, threshold: float, config: AssociatorConfig | None = None) -> None:
        if not (math.isfinite(threshold) and threshold >= 0):
            raise ValueError(f"ReID threshold = {threshold}: must be finite and >= 0")
        self.threshold = threshold  # L2 on the ReID embeddings (the paper's 1.5)
        self.config = config = config or AssociatorConfig()
        self.gallery = AppearanceGallery(config.gallery_size)
        self._last_addition_frame: int | None = None
        self._subject_distances: deque[float] = deque(maxlen=config.track_history_frames)
        self._last_match_frame: int | None = None
        # (frame index, embedding [e]) of people seen beside a confident match, newest last.
        self._bystanders: deque[tuple[int, torch.Tensor]] = deque(maxlen=config.bystander_size)

    @property
    def enrolled(self) -> bool:
        return self.gallery.enrolled

    def enrol(self, embedding: torch.Tensor) -> None:
        """One reference view [e]; several average into the reference."""
        self.gallery.enrol(embedding)

    def reset(self, keep_reference: bool = False) -> None:
        """A new escort: forget the gallery, the match level and (unless kept) the
        reference."""
        self.gallery.clear(keep_reference)
        self._last_addition_frame = None
        self._subject_distances.clear()
        self._last_match_frame = None
        self._bystanders.clear()

    @property
    def track_threshold(self) -> float | None:
        """The bound on a_i from the subject's recent matches (module docstring); None
        until they have matched track_min_history times since the bound was last
        forgotten, or when off."""
        c = self.config
        if not c.track_factor or len(self._subject_distances) < c.track_min_history:
            return None
        median = float(np.median(self._subject_distances))
        return min(self.threshold, max(c.track_floor * self.threshold, c.track_factor * median))

    def choose(
        self,
        embeddings: torch.Tensor,
        boxes_px: torch.Tensor,
        predicted_box: BoxPx | None,
        frame_index: int,
    ) -> SubjectChoice:
        """The subject among a frame's people: ReID embeddings [N, e], boxes [N, 4] xyxy
        in the pixels of ``predicted_box`` (the tracker's prediction for this frame, None:
        none). Frames come in order; the gated rule keeps the gallery and the match level
        up to date."""
        if not self.enrolled or embeddings.shape[0] == 0:
            return SubjectChoice(None, torch.zeros(0))
        reference_d = self.gallery.reference_distances(embeddings)
        if not self.config.use_motion_gate:
            return choose_paper(reference_d, self.threshold)
        gallery_d = self.gallery.gallery_distances(embeddings)
        # Right after a loss the recent match level still holds (someone stepping in as
        # the track drops out); track_memory_frames later it is learnt afresh.
        bound = self._bound(frame_index)
        # Someone who looks more like a recent bystander than like the escortee is no
        # candidate (module docstring); their distance reads as infinite to the rules.
        bystander_d = self._bystander_distances(embeddings, frame_index)
        usable_d = gallery_d
        if bystander_d is not None:
            nearer = bystander_d + self.config.bystander_margin < gallery_d
            usable_d = torch.where(nearer, torch.inf, gallery_d)
        if predicted_box is None or not predicted_box.is_finite():
            # No prediction (not tracking yet, or the track was lost): the nearest under
            # the bound to any gallery view. The recent views are what re-finds an
            # escortee whose appearance has drifted from the enrolment (light, pose,
            # range); they joined the gallery only as confident, motion-consistent matches.
            choice = SubjectChoice(choose_paper(usable_d, bound).index, gallery_d)
            self._matched(choice, gallery_d, frame_index)
            return choice
        motion = gated_motion_costs(boxes_px, predicted_box, self.config.height_gate)
        gated = choose_gated(usable_d, reference_d, motion, self.threshold, self.config, bound)
        choice = SubjectChoice(gated.index, gallery_d, gated.confident)
        self._matched(choice, gallery_d, frame_index)
        if choice.confident and choice.index is not None:
            self._remember_bystanders(embeddings, boxes_px, gallery_d, choice.index, frame_index)
            last = self._last_addition_frame
            if last is None or frame_index - last >= self.config.gallery_every_frames:
                self.gallery.add(embeddings[choice.index])
                self._last_addition_frame = frame_index
        return choice

    def _bystander_distances(
        self, embeddings: torch.Tensor, frame_index: int
    ) -> torch.Tensor | None:
        """[N]: each person's L2 to the nearest bystander still remembered; None if none
        is (or the rule is off), so a frame without bystanders costs nothing."""
        memory = self.config.bystander_memory_frames
        kept = [e for f, e in self._bystanders if 0 <= frame_index - f <= memory]
        if not kept:
            return None
        return torch.cdist(embeddings.float(), torch.stack(kept).float()).min(dim=1).values

    def _remember_bystanders(
        self,
        embeddings: torch.Tensor,
        boxes_px: torch.Tensor,
        gallery_d: torch.Tensor,
        subject: int,
        frame_index: int,
    ) -> None:
        """The other people of a confident match's frame, clear of the subject's box."""
        if not self.config.bystander_memory_frames:
            return
        sb = boxes_px[subject]
        # [N] each box's intersection with the subject's, over its own area
        lt = torch.maximum(boxes_px[:, :2], sb[:2])
        rb = torch.minimum(boxes_px[:, 2:], sb[2:])
        inter = (rb - lt).clamp(min=0).prod(dim=1)
        own = (boxes_px[:, 2:] - boxes_px[:, :2]).prod(dim=1).clamp(min=1.0)
        clear = inter / own <= self.config.bystander_max_overlap
        unlike = gallery_d >= float(gallery_d[subject]) + self.config.confident_margin
        for i in torch.nonzero(clear & unlike).flatten().tolist():
            if i != subject:
                self._bystanders.append((frame_index, embeddings[i].detach().clone()))

    def _bound(self, frame_index: int) -> float:
        """The ReID bound for this frame: the track threshold while it holds."""
        last = self._last_match_frame
        if last is not None and not 0 <= frame_index - last <= self.config.track_memory_frames:
            # Too long without a match (or the frame count restarted): learn it afresh.
            self._subject_distances.clear()
        bound = self.track_threshold
        return self.threshold if bound is None else bound

    def _matched(self, choice: SubjectChoice, distances: torch.Tensor, frame_index: int) -> None:
        if choice.index is not None:
            self._subject_distances.append(float(distances[choice.index]))
            self._last_match_frame = frame_index
