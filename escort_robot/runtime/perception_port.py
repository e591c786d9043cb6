"""What the runtime needs from perception, and the stand-in that sees nobody.

:class:`FramePerception` is the port: ``EscortPerception`` (and the bench's stand-in)
satisfy it structurally, so the runtime imports no torch.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from escort_robot.types import BoxPx, Observation


class FramePerception(Protocol):
    """What the runtime needs from perception (EscortPerception satisfies it)."""

    def enrol(self, image_bgr: np.ndarray, box: BoxPx | None = None) -> bool:
        """Capture the escortee's reference (``box=None``: perception picks); True when done."""
        ...

    def process(
        self,
        image_bgr: np.ndarray,
        stamp_s: float,
        frame_index: int,
        predicted_box: BoxPx | None = None,
        ego_speed_mps: float | None = None,
    ) -> Observation:
        """One frame -> its Observation (stamped ``stamp_s``). ``predicted_box``: where the
        tracker expects the escortee in this frame (None: no prediction); ``ego_speed_mps``:
        the base's forward speed when the frame was taken (odometry)."""
        ...


@runtime_checkable
class StagedPerception(Protocol):
    """Perception in two stages, for two threads: the per-frame network, which reads no
    per-escort state, then the rest in frame order (EscortPerception satisfies it)."""

    def network_pass(self, image_bgr: np.ndarray) -> Any:
        """The network on one frame; safe to run while :meth:`finish` runs on another."""
        ...

    def finish(
        self,
        net: Any,
        stamp_s: float,
        frame_index: int,
        predicted_box: BoxPx | None = None,
        ego_speed_mps: float | None = None,
    ) -> Observation:
        """The frame's Observation from its network pass: what ``process`` returns."""
        ...


class NoSubjectPerception:
    """``--perception scripted``: never enrols, sees nobody, so the robot stays stopped."""

    def enrol(self, image_bgr: np.ndarray, box: BoxPx | None = None) -> bool:
        return False

    def process(
        self,
        image_bgr: np.ndarray,
        stamp_s: float,
        frame_index: int,
        predicted_box: BoxPx | None = None,
        ego_speed_mps: float | None = None,
    ) -> Observation:
        return Observation(stamp_s=stamp_s, frame_index=frame_index, subject=None)
