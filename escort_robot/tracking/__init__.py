"""Escortee tracking: the associator (which person is the escortee), the Kalman filter
on their floor position, the action-probability filter.

The associator (``tracking.associator``, ``tracking.gallery``) works on ReID embeddings
in torch; it is imported from its module, so that the control loop's tracker does not
pull torch in.
"""

from escort_robot.tracking.tracker import SubjectTracker

__all__ = ["SubjectTracker"]
