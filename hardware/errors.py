"""Typed hardware errors.

The tree, so a caller catches exactly what it can handle::

    HardwareError
    ├── NotConnectedError        used before connect() / after disconnect(): a bug, not a fault
    ├── SpecError                a bad device spec string (also a ValueError)
    ├── DeviceConfigError        settings the device can never run with (also a ValueError)
    ├── DriverError              a motor driver failed one transaction: fault, brake, report
    │   ├── DriverTimeoutError       no acknowledgement within the ack timeout
    │   ├── DriverRefusedError       the controller answered "no" (disabled, error state)
    │   ├── DriverDisconnectedError  the link is gone (cable, USB, power)
    │   └── ProtocolError            garbage on the line (bad checksum, wrong length)
    └── CameraError              a camera failed one read
        └── CameraLostError          the camera is gone (unplugged, stream ended)
            └── EndOfStreamError     a recorded source ran out of frames

The control loop catches :class:`DriverError` around ``send`` and turns it into a fault
on the next tick; :class:`NotConnectedError` is deliberately *not* a DriverError, so
wiring mistakes surface instead of being braked through forever.
"""

from __future__ import annotations


class HardwareError(Exception):
    """Base of every error raised by escort_robot.hardware."""


class NotConnectedError(HardwareError):
    """A device method that needs an open device was called before connect()."""

    def __init__(self, device: str, action: str = "") -> None:
        what = f" cannot {action}:" if action else ""
        super().__init__(f"{device}:{what} not connected; call connect() first")
        self.device = device


class SpecError(HardwareError, ValueError):
    """A device spec string that cannot be parsed or names an unknown option/scheme."""


class DeviceConfigError(HardwareError, ValueError):
    """The configuration asks for what this device can never do (a value beyond its
    registers): a person must change it, so it is bad configuration (exit 2), not a
    device that may heal by itself."""


class DriverError(HardwareError):
    """One motor-driver transaction failed; the command was not (known to be) applied."""


class DriverTimeoutError(DriverError):
    """The controller did not acknowledge within the ack timeout."""


class DriverRefusedError(DriverError):
    """The controller refused the command (disabled power stage, error state, bad value)."""


class DriverDisconnectedError(DriverError):
    """The link to the controller is gone."""


class ProtocolError(DriverError):
    """The reply could not be decoded (bad checksum, wrong length, garbage)."""


class CameraError(HardwareError):
    """One camera read failed."""


class CameraLostError(CameraError):
    """The camera is gone; reads fail until it is reconnected."""


class EndOfStreamError(CameraLostError):
    """A recorded source (file, folder, list) has no more frames."""
