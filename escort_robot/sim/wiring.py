"""How the robot's devices reach the simulated world in the closed loop.

By default the control stack commands the world's mock base itself and perception takes
the simulated camera's frames as they are. A :class:`SimWiring` puts a transport
between them (tests/ros2 runs the closed loop through ``ros2://`` base and camera
against a ROS-speaking fake of the world's base and camera): it gives the stack its
driver, carries each frame to the robot's camera, and around each tick makes sure what
either side said has arrived. The loop runs on a fake clock that moves only between
ticks, so nothing may arrive late: a wiring waits (in real time) for its messages.
"""

from __future__ import annotations

from typing import Protocol

from escort_robot.clock import FakeClock
from escort_robot.hardware import Frame, MockBase, MotorDriver
from escort_robot.records import TickRecord


class SimWiring(Protocol):
    def connect(self, base: MockBase, clock: FakeClock) -> MotorDriver:
        """The driver the control stack commands, connected, reaching ``base``."""
        ...

    def frame(self, frame: Frame) -> Frame:
        """``frame`` of the simulated camera as the robot's camera reads it."""
        ...

    def before_tick(self, t_s: float) -> None:
        """Just before the tick at ``t_s``: the base's odometry for then has arrived."""
        ...

    def after_tick(self, record: TickRecord) -> None:
        """Just after a tick, before the clock moves on: its command reached the base."""
        ...

    def close(self) -> None:
        """Disconnect; never raises."""
        ...
