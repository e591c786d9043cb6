"""The rear camera the sim renders through: the one camera model of the project.

It lives in :mod:`escort_robot.camera_model` (low in the package layers), so that the
tracker's :class:`~escort_robot.tracking.geometry.RearCamera` takes its intrinsics and
mount from the same object; the world's modules import it from here.
"""

from __future__ import annotations

from escort_robot.camera_model import Intrinsics, PinholeCamera

__all__ = ["Intrinsics", "PinholeCamera"]
