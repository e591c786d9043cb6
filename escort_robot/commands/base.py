"""`escort-robot base check --base SPEC [--robot NAME] [--move]`: is the motor base alive?

Connects to the base a spec names (``mock://``, ``roboclaw:///dev/ttyACM0?baud=38400``),
prints its model, firmware, state and odometry, and disconnects. Only with ``--move``
does it drive: forward at ``--speed-mps`` (0.1 m/s) for ``--seconds`` (1 s), commanded
at 20 Hz so the base's own watchdog stays fed, then it stops and waits for the base
to report standstill. Exit codes: 0 fine, 1 device fault, 2 bad input (also a configuration the base
cannot run with).
"""

from __future__ import annotations

import argparse
import math
import sys
from typing import TYPE_CHECKING, Any

from escort_robot.cli import UsageError
from escort_robot.clock import Clock, MonotonicClock
from escort_robot.config_load import ConfigError, load_config
from escort_robot.types import Odometry, Twist

if TYPE_CHECKING:
    from escort_robot.hardware import MotorDriver

_COMMAND_PERIOD_S = 0.05  # 20 Hz: well inside any base watchdog (0.25-0.6 s)
_MAX_SPEED_MPS = 0.3  # a check, not a drive
_MAX_SECONDS = 5.0
_SETTLE_TIMEOUT_S = 2.0  # after stop(), standstill must be reported within this
_STANDSTILL_MPS = 0.005
_PREFIX = "escort-robot base check"


def register(sub: Any) -> None:
    parser = sub.add_parser("base", help="check the motor base")
    bsub = parser.add_subparsers(dest="base_command", metavar="ACTION")
    bsub.required = True
    check = bsub.add_parser(
        "check",
        help="connect, print firmware/state/odometry; --move turns the wheels for a moment",
    )
    check.add_argument(
        "--base",
        required=True,
        metavar="SPEC",
        help="device spec, e.g. roboclaw:///dev/ttyACM0?baud=38400&address=128 or mock://",
    )
    check.add_argument("--robot", help="robot name (config/robots/NAME.yaml) or path")
    check.add_argument(
        "--move", action="store_true", help="drive forward slowly, then stop (wheels turn!)"
    )
    check.add_argument("--speed-mps", type=float, default=0.1, help="forward speed for --move")
    check.add_argument("--seconds", type=float, default=1.0, help="how long --move drives")
    check.set_defaults(func=run_check)


def run_check(args: argparse.Namespace) -> int:
    # Imported here: `escort-robot --help` should not pay for the hardware package.
    from escort_robot.hardware import DriverError, HardwareError, SpecError, open_base
    from escort_robot.hardware.errors import DeviceConfigError

    if not (math.isfinite(args.speed_mps) and 0.0 < args.speed_mps <= _MAX_SPEED_MPS):
        raise UsageError(f"--speed-mps {args.speed_mps} is not in (0, {_MAX_SPEED_MPS}] m/s")
    if not (math.isfinite(args.seconds) and 0.0 < args.seconds <= _MAX_SECONDS):
        raise UsageError(f"--seconds {args.seconds} is not in (0, {_MAX_SECONDS}] s")
    try:
        cfg = load_config(robot=args.robot)
    except ConfigError as exc:
        print(f"{_PREFIX}: error: robot configuration invalid:", file=sys.stderr)
        for line in exc.lines():
            print(f"  {line}", file=sys.stderr)
        return 2
    _ensure_roboclaw_scheme()
    clock = MonotonicClock()
    try:
        driver = open_base(args.base, clock, cfg.robot)
    except SpecError as exc:
        raise UsageError(str(exc)) from None
    except DeviceConfigError as exc:
        raise UsageError(f"configuration the base cannot run: {exc}") from None
    except HardwareError as exc:
        return _fault(exc)
    try:
        driver.connect()
        print(f"base: {args.base}")
        for key, value in driver.info.items():
            print(f"  {key}: {value}")
        print(f"odometry: {_odom_text(driver.odometry())}")
        if args.move:
            return _move(driver, clock, args.speed_mps, args.seconds)
        return 0
    except DriverError as exc:
        return _fault(exc)
    finally:
        driver.disconnect()


def _move(driver: MotorDriver, clock: Clock, speed_mps: float, seconds: float) -> int:
    print(f"moving forward at {speed_mps:g} m/s for {seconds:g} s")
    start = driver.odometry()
    t0 = t_next = clock.now_s()
    try:
        while clock.now_s() - t0 < seconds:
            driver.send(Twist(speed_mps, 0.0))
            driver.odometry()  # keeps dead-reckoning current on bases that integrate reads
            t_next += _COMMAND_PERIOD_S
            clock.sleep_until(t_next)
    finally:
        driver.stop()
    end = driver.odometry()
    t_stop = clock.now_s()
    while abs(end.linear_mps) > _STANDSTILL_MPS or abs(end.angular_radps) > 10 * _STANDSTILL_MPS:
        if clock.now_s() - t_stop > _SETTLE_TIMEOUT_S:
            print(
                f"{_PREFIX}: fault: the base still reports {end.linear_mps:.3f} m/s "
                f"{_SETTLE_TIMEOUT_S:g} s after stop",
                file=sys.stderr,
            )
            return 1
        clock.sleep_until(clock.now_s() + _COMMAND_PERIOD_S)
        driver.stop()
        end = driver.odometry()
    travelled_m = math.hypot(end.x_m - start.x_m, end.y_m - start.y_m)
    print(f"stopped: travelled {travelled_m:.3f} m")
    print(f"odometry: {_odom_text(end)}")
    return 0


def _odom_text(o: Odometry) -> str:
    def f(value: float, digits: int) -> str:
        return f"{round(value, digits) + 0.0:.{digits}f}"  # + 0.0: no "-0.000"

    return (
        f"x={f(o.x_m, 3)} m  y={f(o.y_m, 3)} m  yaw={f(math.degrees(o.yaw_rad), 1)} deg  "
        f"v={f(o.linear_mps, 3)} m/s  w={f(o.angular_radps, 3)} rad/s"
    )


def _fault(exc: Exception) -> int:
    print(f"{_PREFIX}: device fault: {type(exc).__name__}: {exc}", file=sys.stderr)
    return 1


def _ensure_roboclaw_scheme() -> None:
    """Register roboclaw:// lazily (pyserial loads only when a spec names it)."""
    from escort_robot.hardware import base_schemes, register_base_scheme

    if "roboclaw" not in base_schemes():
        register_base_scheme("roboclaw", "escort_robot.hardware.bases.roboclaw:open_roboclaw")
