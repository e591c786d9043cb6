"""Hardware interfaces and their in-package fakes.

Each device kind has a short abstract interface and a fake with fault and latency
injection that records what it was told: :class:`MotorDriver` / :class:`MockBase`,
:class:`Camera` / :class:`FakeCamera`, :class:`Prompter` / :class:`RecordingPrompter`.
Devices are named by spec strings (``mock://?latency_ms=20``) and built by
:func:`open_base` / :func:`open_camera`; constructors touch no device, ``connect()``
(or ``with``) opens it.
"""

from .bases.mock_base import BaseEvent, BaseSample, MockBase, MockBaseConfig
from .bases.motor import MotorDriver
from .cameras.camera import Camera, CameraStats, Frame
from .cameras.fake_camera import FakeCamera, FakeCameraConfig
from .errors import (
    CameraError,
    CameraLostError,
    DriverDisconnectedError,
    DriverError,
    DriverRefusedError,
    DriverTimeoutError,
    EndOfStreamError,
    HardwareError,
    NotConnectedError,
    ProtocolError,
    SpecError,
)
from .prompters.prompter import (
    ConsolePrompter,
    EspeakPrompter,
    LogPrompter,
    Prompter,
    RecordingPrompter,
    open_prompter,
)
from .registry import (
    base_schemes,
    camera_schemes,
    open_base,
    open_camera,
    register_base_scheme,
    register_camera_scheme,
)
from .spec import Spec, parse_spec

__all__ = [
    "BaseEvent",
    "BaseSample",
    "Camera",
    "CameraError",
    "CameraLostError",
    "CameraStats",
    "ConsolePrompter",
    "DriverDisconnectedError",
    "DriverError",
    "DriverRefusedError",
    "DriverTimeoutError",
    "EndOfStreamError",
    "EspeakPrompter",
    "FakeCamera",
    "FakeCameraConfig",
    "Frame",
    "HardwareError",
    "LogPrompter",
    "MockBase",
    "MockBaseConfig",
    "MotorDriver",
    "NotConnectedError",
    "Prompter",
    "ProtocolError",
    "RecordingPrompter",
    "Spec",
    "SpecError",
    "base_schemes",
    "camera_schemes",
    "open_base",
    "open_camera",
    "open_prompter",
    "parse_spec",
    "register_base_scheme",
    "register_camera_scheme",
]
