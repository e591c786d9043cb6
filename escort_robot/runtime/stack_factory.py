"""The one place a :class:`ControlStack` is put together (robot, sim, replay, benches).

Every caller names its base and clock; the rest follows from the configuration the
same way everywhere: a route becomes pure pursuit with the escort's
``arrival_radius_m``, no route the external heading (a navigation stack steers), and
no prompter a :class:`RecordingPrompter` (simulations and replays keep what was said).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from escort_robot.clock import Clock
from escort_robot.config import Config
from escort_robot.hardware import MockBase, MockBaseConfig, MotorDriver, Prompter, RecordingPrompter
from escort_robot.motion import ExternalHeading, HeadingSource, PurePursuit
from escort_robot.records import TickRecord
from escort_robot.runtime.control_stack import ControlStack
from escort_robot.tracking.calibration import BoxCalibration


def mock_base(cfg: Config, clock: Clock, *, connect: bool = False) -> MockBase:
    """The simulated base with the robot file's dynamics (``mock://`` with no options)."""
    base = MockBase(MockBaseConfig.from_robot(cfg.robot), clock)
    if connect:
        base.connect()
    return base


def route_heading(cfg: Config, route: Sequence[tuple[float, float]]) -> PurePursuit:
    """Pure pursuit along ``route`` (odometry frame, metres), arriving within the escort's
    ``arrival_radius_m``."""
    return PurePursuit(list(route), arrival_radius_m=cfg.escort.arrival_radius_m)


def build_control_stack(
    cfg: Config,
    base: MotorDriver,
    clock: Clock,
    *,
    route: Sequence[tuple[float, float]] | None = None,
    heading: HeadingSource | None = None,
    prompter: Prompter | None = None,
    listeners: Sequence[Callable[[TickRecord], None]] = (),
    box_calibration: BoxCalibration | None = None,
) -> ControlStack:
    """The controller on ``base`` and ``clock``.

    ``heading``: who steers; else pure pursuit along ``route``; else nobody
    (:class:`ExternalHeading`). ``prompter``: who speaks (default: a recording one).
    ``listeners``: called with every tick's record, in order. ``box_calibration``: the
    perception model's measured box calibration (ControlStack).
    """
    if heading is not None and route is not None:
        raise ValueError("give a heading or a route, not both")
    if heading is None:
        heading = ExternalHeading() if route is None else route_heading(cfg, route)
    stack = ControlStack(
        cfg,
        base,
        clock,
        heading,
        prompter if prompter is not None else RecordingPrompter(),
        box_calibration,
    )
    stack.listeners.extend(listeners)
    return stack
