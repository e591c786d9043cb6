"""Spec string -> device: one registry of factories per device kind, keyed by scheme.

    driver = open_base("mock://?latency_ms=20&watchdog_ms=500", clock, robot)
    camera = open_camera("mock://?fps=30&vanish_at=300", clock)

Neither opens the device: the caller does, with ``connect()`` or ``with``.

A factory is a callable, or a ``"module:function"`` string imported on first use, so
a driver with heavy or optional dependencies (pyserial, OpenCV, zenoh) costs nothing
until a spec names it.

Drivers are plug-ins: any installed distribution can add schemes through the entry-point
groups ``escort_robot.bases`` (factory ``(spec, clock, robot) -> MotorDriver``) and
``escort_robot.cameras`` (``(spec, clock) -> Camera``), as this project's own
pyproject.toml does for its built-in drivers::

    [project.entry-points."escort_robot.bases"]
    mybase = "my_package.driver:open_my_base"

They are read once, the first time a spec is resolved or the schemes are listed. A
scheme already taken (a built-in, or an earlier plug-in) is kept and the newcomer is
skipped with one warning. In-process registration still works, for tests::

    register_base_scheme("roboclaw", "escort_robot.hardware.bases.roboclaw:open_roboclaw")
"""

from __future__ import annotations

import importlib
import importlib.metadata
import logging
from collections.abc import Callable

from escort_robot.clock import Clock
from escort_robot.config import RobotConfig

from .bases.mock_base import MockBase, MockBaseConfig
from .bases.motor import MotorDriver
from .cameras.camera import Camera
from .cameras.fake_camera import FakeCamera, FakeCameraConfig
from .errors import HardwareError, SpecError
from .spec import Spec, is_valid_scheme, parse_spec

log = logging.getLogger(__name__)

BASE_GROUP = "escort_robot.bases"
CAMERA_GROUP = "escort_robot.cameras"
_OWN_DISTRIBUTION = "escort-robot"

BaseFactory = Callable[[Spec, Clock, RobotConfig | None], MotorDriver]
CameraFactory = Callable[[Spec, Clock], Camera]


def open_mock_base(spec: Spec, clock: Clock, robot: RobotConfig | None) -> MotorDriver:
    return MockBase(MockBaseConfig.from_spec(spec, robot), clock)


def open_mock_camera(spec: Spec, clock: Clock) -> Camera:
    return FakeCamera(clock, None, FakeCameraConfig.from_spec(spec))


_BASES: dict[str, BaseFactory | str] = {
    # Also in pyproject's entry points; kept here so that a source tree that was never
    # installed (no entry-point metadata) still has its built-in drivers.
    "mock": open_mock_base,
    "roboclaw": "escort_robot.hardware.bases.roboclaw:open_roboclaw",
    "ros2": "escort_robot.hardware.ros2.base:open_ros2_base",
}
_OPENCV = "escort_robot.hardware.cameras.opencv_camera:open_opencv_camera"
_CAMERAS: dict[str, CameraFactory | str] = {
    "mock": open_mock_camera,
    **dict.fromkeys(("v4l2", "file", "rtsp", "rtsps", "http", "https", "gstreamer"), _OPENCV),
    "folder": "escort_robot.hardware.cameras.folder_camera:open_folder_camera",
    "ros2": "escort_robot.hardware.ros2.camera:open_ros2_camera",
}


_ENTRY_POINTS_READ: set[str] = set()  # the groups merged into their tables already


def _table(group: str) -> dict:
    """The scheme table of ``group``, with the installed plug-ins merged in (once)."""
    table = _BASES if group == BASE_GROUP else _CAMERAS
    if group in _ENTRY_POINTS_READ:
        return table
    _ENTRY_POINTS_READ.add(group)
    kind = "base" if group == BASE_GROUP else "camera"
    try:
        found = importlib.metadata.entry_points(group=group)
    except Exception as exc:  # broken metadata of some other package must not stop the robot
        log.warning("cannot read %s plug-ins: %s", group, exc)
        return table
    for ep in found:
        scheme = ep.name.lower()
        dist = ep.dist.name if ep.dist is not None else "?"
        if not is_valid_scheme(scheme) or ":" not in ep.value:
            log.warning(
                "%s plug-in %r from %s skipped: bad name or value %r", kind, ep.name, dist, ep.value
            )
            continue
        if scheme in table:
            if dist != _OWN_DISTRIBUTION and table[scheme] != ep.value:
                log.warning("%s scheme %s:// from %s skipped: already provided", kind, scheme, dist)
            continue
        table[scheme] = ep.value
    return table


def reload_plugins() -> None:
    """Read the entry points again on next use (after installing a plug-in; tests)."""
    _ENTRY_POINTS_READ.clear()


def _register(table: dict, kind: str, scheme: str, factory: object, replace: bool) -> None:
    key = scheme.lower()
    if not is_valid_scheme(key):
        raise ValueError(f"{kind} scheme {scheme!r} is not valid (letter, then [a-z0-9+.-])")
    if isinstance(factory, str) and ":" not in factory:
        raise ValueError(f"{kind} factory {factory!r}: expected 'module:function'")
    if key in table and not replace:
        raise ValueError(f"{kind} scheme {key!r} is already registered; pass replace=True")
    table[key] = factory


def register_base_scheme(scheme: str, factory: BaseFactory | str, *, replace: bool = False) -> None:
    """Make ``open_base`` build ``factory(spec, clock, robot)`` for ``scheme://`` specs."""
    _register(_BASES, "base", scheme, factory, replace)


def register_camera_scheme(
    scheme: str, factory: CameraFactory | str, *, replace: bool = False
) -> None:
    """Make ``open_camera`` build ``factory(spec, clock)`` for ``scheme://`` specs."""
    _register(_CAMERAS, "camera", scheme, factory, replace)


def base_schemes() -> list[str]:
    return sorted(_table(BASE_GROUP))


def camera_schemes() -> list[str]:
    return sorted(_table(CAMERA_GROUP))


def _resolve(table: dict, kind: str, spec: Spec) -> Callable:
    entry = table.get(spec.scheme)
    if entry is None:
        raise SpecError(
            f"{spec.raw}: unknown {kind} scheme {spec.scheme!r}; known: "
            + ", ".join(f"{s}://" for s in sorted(table))
        )
    if isinstance(entry, str):
        module_name, _, attr = entry.partition(":")
        try:
            entry = getattr(importlib.import_module(module_name), attr)
        except (ImportError, AttributeError) as exc:
            raise HardwareError(
                f"{spec.raw}: the {spec.scheme}:// {kind} driver ({entry}) cannot be loaded: {exc}"
            ) from exc
        table[spec.scheme] = entry
    assert callable(entry)
    return entry


def open_base(spec: str | Spec, clock: Clock, robot: RobotConfig | None = None) -> MotorDriver:
    """The motor driver a spec names, configured but not connected."""
    sp = parse_spec(spec) if isinstance(spec, str) else spec
    driver: MotorDriver = _resolve(_table(BASE_GROUP), "base", sp)(sp, clock, robot)
    return driver


def open_camera(spec: str | Spec, clock: Clock) -> Camera:
    """The camera a spec names, configured but not connected."""
    sp = parse_spec(spec) if isinstance(spec, str) else spec
    camera: Camera = _resolve(_table(CAMERA_GROUP), "camera", sp)(sp, clock)
    return camera
