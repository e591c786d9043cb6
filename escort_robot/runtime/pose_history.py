"""A short history of base poses, so a measurement can be placed where it was taken."""

from __future__ import annotations

import bisect
from collections import deque

from escort_robot.angles import wrap_angle_rad
from escort_robot.types import Odometry


class PoseHistory:
    def __init__(self, horizon_s: float = 2.0) -> None:
        self.horizon_s = horizon_s
        self._stamps: deque[float] = deque()
        self._poses: deque[Odometry] = deque()

    def add(self, odom: Odometry) -> None:
        if self._stamps and odom.stamp_s <= self._stamps[-1]:
            # Same or older report: replace the newest (odometry may repeat a stamp).
            if odom.stamp_s == self._stamps[-1]:
                self._poses[-1] = odom
            return
        self._stamps.append(odom.stamp_s)
        self._poses.append(odom)
        while self._stamps and self._stamps[0] < odom.stamp_s - self.horizon_s:
            self._stamps.popleft()
            self._poses.popleft()

    def covers(self, stamp_s: float, margin_s: float = 0.1) -> bool:
        """Whether ``stamp_s`` lies inside the history, before its newest pose, and at
        least ``margin_s`` inside the horizon: the next pose added (newer, trimming the
        ones older than its horizon) cannot change what :meth:`at` says of it."""
        if not self._stamps:
            return False
        newest = self._stamps[-1]
        return self._stamps[0] <= stamp_s < newest and stamp_s >= newest - self.horizon_s + margin_s

    def at(self, stamp_s: float) -> Odometry | None:
        """Pose at ``stamp_s``, linearly interpolated; clamped to the ends of the history."""
        if not self._stamps:
            return None
        # Bisect the deque itself: copying ~200 stamps to a list cost more than the search.
        i = bisect.bisect_left(self._stamps, stamp_s)
        if i <= 0:
            return self._poses[0]
        if i >= len(self._stamps):
            return self._poses[-1]
        a, b = self._poses[i - 1], self._poses[i]
        w = (stamp_s - a.stamp_s) / (b.stamp_s - a.stamp_s)
        dyaw = wrap_angle_rad(b.yaw_rad - a.yaw_rad)
        return Odometry(
            stamp_s=stamp_s,
            x_m=a.x_m + w * (b.x_m - a.x_m),
            y_m=a.y_m + w * (b.y_m - a.y_m),
            yaw_rad=a.yaw_rad + w * dyaw,
            linear_mps=a.linear_mps + w * (b.linear_mps - a.linear_mps),
            angular_radps=a.angular_radps + w * (b.angular_radps - a.angular_radps),
        )
