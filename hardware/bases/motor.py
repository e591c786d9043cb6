"""The motor-driver interface every base (mock, RoboClaw, ...) implements.

Lifecycle (as in lerobot and py_trees): the constructor only stores configuration and
touches no device; :meth:`MotorDriver.connect` opens it; :meth:`MotorDriver.disconnect`
brakes to zero and closes. ``with driver:`` does both, and brakes on an exception too.

One :meth:`MotorDriver.send` is one velocity transaction: it returns only once the
controller acknowledged it, and otherwise raises a :class:`DriverError` subclass:

- :class:`DriverTimeoutError`       no acknowledgement within the ack timeout
- :class:`DriverRefusedError`       refused (power stage disabled, error state, non-finite)
- :class:`DriverDisconnectedError`  link lost; ``is_connected`` turns False
- :class:`ProtocolError`            unreadable reply

and :class:`NotConnectedError` (a wiring bug, deliberately not a DriverError) when
called before ``connect()``. After any DriverError the caller must assume the command
was not applied; the base's own command watchdog stops it if nothing gets through.
"""

from __future__ import annotations

from abc import abstractmethod

from escort_robot.types import Odometry, Twist

from ..device import Device


class MotorDriver(Device):
    """A differential base that takes (linear, angular) velocity commands."""

    @abstractmethod
    def connect(self) -> None:
        """Open the device. Idempotent: connecting a connected driver does nothing."""

    @abstractmethod
    def disconnect(self) -> None:
        """Brake to zero and close. Never raises for an already-closed driver."""

    @abstractmethod
    def send(self, twist: Twist) -> None:
        """One velocity command; returns only when acknowledged (see module doc)."""

    @abstractmethod
    def stop(self) -> None:
        """Command zero now. Best effort: also tries when faulted, and never raises."""

    @abstractmethod
    def enable(self) -> None:
        """Power the motor stage; motion commands are accepted again."""

    @abstractmethod
    def disable(self) -> None:
        """Brake and unpower the motor stage; non-zero commands are refused until enable()."""

    @abstractmethod
    def odometry(self) -> Odometry:
        """The latest pose and speed the base reports (its own odometry frame)."""

    @property
    @abstractmethod
    def last_ack_s(self) -> float | None:
        """Controller-clock time at which the newest acknowledged command was sent."""

    @property
    @abstractmethod
    def info(self) -> dict[str, str]:
        """Model, firmware and state, for ``escort-robot base check``."""
