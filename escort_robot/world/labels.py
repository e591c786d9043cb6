"""Per-frame ground truth, and the paper's rule that turns motion into an action label.

The rule (EscortE, Fig. 2 caption and Sec. 4): *stopping* when the escortee is
stationary, otherwise *following* when the gap to the camera is under 2 m and *lagging*
when it is over 2 m. Stationary is decided first: a person standing 3 m away is
stopping, not lagging.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from escort_robot.types import Action, BoxPx

FOLLOW_GAP_M = 2.0
STATIONARY_SPEED_MPS = 0.15


def action_for(
    gap_m: float,
    speed_mps: float,
    follow_gap_m: float = FOLLOW_GAP_M,
    stationary_speed_mps: float = STATIONARY_SPEED_MPS,
) -> Action:
    """The paper's action for an escortee ``gap_m`` behind the robot moving at ``speed_mps``."""
    if speed_mps < stationary_speed_mps:
        return Action.STOPPING
    if gap_m > follow_gap_m:
        return Action.LAGGING
    return Action.FOLLOWING


@dataclass(frozen=True, slots=True)
class PersonLabel:
    """One person in one frame.

    ``box`` bounds the person's visible pixels (None when none are visible).
    ``visible_fraction`` is visible pixels over the pixels the person would cover with
    nothing in front and an unbounded image: occlusion and the image border both lower it.
    ``full_box`` is the unoccluded, unclipped (amodal) box; it may extend past the image.
    ``distance_m`` is the planar distance from the robot's base centre.
    """

    identity: int
    box: BoxPx | None
    visible_fraction: float
    distance_m: float
    is_escortee: bool
    full_box: BoxPx | None = None


@dataclass(frozen=True, slots=True)
class FrameLabels:
    """Ground truth of one rendered frame.

    ``people`` holds everyone in front of the camera whose unoccluded figure overlaps
    the image, the escortee included (flagged ``is_escortee``), nearest first; a person
    entirely hidden has ``box`` None. ``escortee`` is the escortee's label, present even
    when they are out of view (then ``box`` is None and ``visible_fraction`` 0).
    ``action`` follows ``action_for`` on ``gap_m`` and the escortee's speed.
    ``owners`` (from the renderer; not stored in datasets): who each pixel shows, [H, W]
    uint16, 0 for nobody and k + 1 for ``people[k]``.
    """

    stamp_s: float
    action: Action
    gap_m: float
    escortee: PersonLabel | None
    people: tuple[PersonLabel, ...]
    escortee_speed_mps: float = 0.0
    owners: np.ndarray | None = field(default=None, compare=False, repr=False)

    @property
    def visible_people(self) -> tuple[PersonLabel, ...]:
        return tuple(p for p in self.people if p.box is not None)
