"""A RoboClaw motor controller (BasicMicro) in packet-serial mode, over pyserial.

Spec: ``roboclaw:///dev/ttyACM0?baud=38400&address=128`` (the three slashes: an empty
host, then the absolute device path). Options, with units (defaults from the robot):

================  ========  =============================================================
option            unit      meaning (default)
================  ========  =============================================================
baud              bit/s     line speed; USB ignores it, the TTL pins do not (38400)
address           128..135  the controller's packet-serial address (128)
timeout           s / ms    wait for a reply, per attempt, beyond its transmission (30 ms)
retries           count     extra attempts after a timeout or a garbled reply (2)
serial_timeout    s / ms    set with command 14 at connect: the controller stops both
                            motors by itself after this long without a valid packet,
                            so the base halts if this process dies; a multiple of 0.1 s
                            (robot.command_watchdog_s rounded down to 0.1 s, else 0.5)
accel_mps2        m/s^2     the controller's own speed ramp per wheel (robot emergency
                            linear accel + emergency angular accel * track / 2, else 2.4)
================  ========  =============================================================

Kinematics (robot.kinematics, :class:`DiffDrive`): M1 drives the left wheel, M2 the
right, positive = forward (set motor and encoder directions on the controller to
match); ``encoder_counts_per_rev`` counts quadrature edges (4 x encoder lines) per
wheel revolution. ``v_left = v - w * b / 2``, ``v_right = v + w * b / 2`` for track
width b, and counts/s = v_wheel / (2 * pi * r) * counts_per_rev.

Odometry dead-reckons the read-back wheel speeds (commands 18/19) between calls with
the trapezoid rule, so call :meth:`RoboClawDriver.odometry` every control tick.

Every transaction is bounded: at most ``retries + 1`` attempts of ``timeout`` each
(plus line time, plus up to one more timeout of resynchronisation between attempts
on a noisy line), then :class:`DriverTimeoutError` (nothing came back) or
:class:`ProtocolError` (something came back, but never a valid reply). Between
attempts the driver waits for 12 ms of quiet on the line and drops what arrived: the
controller discards a half-received packet after 10 ms, so both ends start clean. A
serial error (device unplugged) raises :class:`DriverDisconnectedError` and closes the
port; ``connect()`` opens it again. ``disable()`` is latched in the driver (the
controller has no power-stage command): the base is braked to zero and non-zero
commands are refused until ``enable()``.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable
from typing import TypeVar

import serial

try:  # POSIX: pyserial's buffer flushes raise termios.error, which is not an OSError
    from termios import error as _TermiosError
except ImportError:  # pragma: no cover - Windows

    class _TermiosError(Exception):  # type: ignore[no-redef]
        """Never raised: stands in where termios does not exist."""


from escort_robot.angles import wrap_angle_rad
from escort_robot.clock import Clock
from escort_robot.config import RobotConfig
from escort_robot.types import Odometry, Twist

from ..errors import (
    DeviceConfigError,
    DriverDisconnectedError,
    DriverError,
    DriverRefusedError,
    DriverTimeoutError,
    NotConnectedError,
    ProtocolError,
    SpecError,
)
from ..spec import Spec
from . import roboclaw_protocol as rp
from .motor import MotorDriver
from .roboclaw_config import BAUD_RATES, DiffDrive, RoboClawConfig

__all__ = [
    "BAUD_RATES",
    "DiffDrive",
    "RoboClawConfig",
    "RoboClawDriver",
    "open_roboclaw",
    "register",
]

log = logging.getLogger(__name__)

# What a vanished or failing serial device raises, from pyserial or beneath it: the
# tcflush behind reset_input_buffer raises termios.error (EIO once a pty's far end
# is gone), the ioctl behind in_waiting an OSError.
_LINK_ERRORS: tuple[type[Exception], ...] = (serial.SerialException, OSError, _TermiosError)
_OPEN_ERRORS: tuple[type[Exception], ...] = (*_LINK_ERRORS, ValueError)  # + a bad setting

_BITS_PER_BYTE = 10  # 8N1: start + 8 data + stop
_RESYNC_QUIET_S = 0.012  # > the controller's 10 ms partial-packet reset
_LONGEST_REQUEST = 16  # command 40: address, command, 12 data, 2 CRC
_LONGEST_FIXED_REPLY = 7  # commands 18/19: 5 data + 2 CRC
_FIRMWARE_REPLY = rp.FIRMWARE_MAX_BYTES + rp.CRC_BYTES

T = TypeVar("T")


class _NoReply(Exception):
    """One attempt heard nothing."""


class RoboClawDriver(MotorDriver):
    """RoboClaw packet serial behind the MotorDriver interface (see the module docstring)."""

    def __init__(self, config: RoboClawConfig, clock: Clock, kinematics: DiffDrive) -> None:
        self.config = config
        self.kinematics = kinematics
        self._clock = clock
        self._name = f"roboclaw {config.port} @{config.address}"
        self._lock = threading.RLock()
        self._port: serial.Serial | None = None
        self._link_lost = False
        self._enabled = True
        self._firmware: str | None = None
        self._last_ack_s: float | None = None
        self._accel_cps2 = round(config.accel_mps2 * kinematics.counts_per_m)
        if self._accel_cps2 > rp.U32_MAX:  # refused here, not as a ValueError at connect
            raise DeviceConfigError(
                f"{self._name}: accel_mps2={config.accel_mps2:g} is {self._accel_cps2} "
                f"counts/s^2 with robot.kinematics ({kinematics.counts_per_m:.4g} counts/m), "
                "beyond the controller's 32-bit register: check wheel_radius_m and "
                "encoder_counts_per_rev"
            )
        # Reply wait per attempt: the configured timeout plus the time both packets
        # spend on the wire (a 16-byte request and 7-byte reply take 23 ms at 9600 bit/s).
        line_s = _BITS_PER_BYTE / config.baud
        self._reply_timeout_s = (
            config.timeout_s + (_LONGEST_REQUEST + _LONGEST_FIXED_REPLY) * line_s
        )
        self._firmware_timeout_s = config.timeout_s + (2 + _FIRMWARE_REPLY) * line_s
        self._pose = (0.0, 0.0, 0.0)  # x_m, y_m, yaw_rad in the odometry frame
        self._odom_prev: tuple[float, Twist] | None = None  # (stamp_s, body twist)
        self.stats = {"transactions": 0, "retries": 0, "timeouts": 0, "garbled": 0}

    # ---------------------------------------------------------------- lifecycle

    def connect(self) -> None:
        with self._lock:
            if self.is_connected:
                return
            self._close_port()
            cfg = self.config
            try:
                self._port = serial.Serial(
                    port=cfg.port,
                    baudrate=cfg.baud,
                    timeout=self._reply_timeout_s,
                    write_timeout=self._reply_timeout_s,
                    exclusive=True,  # a second process on the same controller is a hazard
                )
                self._port.reset_input_buffer()
            except _OPEN_ERRORS as exc:
                self._close_port()
                raise DriverDisconnectedError(
                    f"{self._name}: cannot open the port: {exc}"
                ) from None
            self._link_lost = False
            try:
                self._firmware = self._read_firmware()
                self._write(
                    rp.set_serial_timeout(cfg.address, cfg.serial_timeout_s), "serial timeout"
                )
                self._drive(0, 0)  # start from standstill, whatever the last owner left
            except DriverTimeoutError as exc:
                self._close_port()
                raise DriverTimeoutError(
                    f"{exc} (is a RoboClaw at address {cfg.address}, {cfg.baud} bit/s, in "
                    "packet serial mode?)"
                ) from None
            except DriverError:
                self._close_port()
                raise
            self._odom_prev = None  # do not integrate across the time we were away
            log.info("%s: connected, firmware %r", self._name, self._firmware)

    def disconnect(self) -> None:
        with self._lock:
            self._link_lost = False  # from now on, use is a wiring bug, not a link fault
            if self._port is None:
                return
            self.stop()
            self._close_port()

    @property
    def is_connected(self) -> bool:
        with self._lock:
            return self._port is not None and self._port.is_open and not self._link_lost

    # ----------------------------------------------------------------- commands

    def send(self, twist: Twist) -> None:
        with self._lock:
            self._require("send")
            if not twist.is_finite():
                raise DriverRefusedError(f"{self._name}: refused non-finite command {twist}")
            moving = twist.linear_mps != 0.0 or twist.angular_radps != 0.0
            if moving and not self._enabled:
                raise DriverRefusedError(f"{self._name}: disabled; call enable() first")
            left, right = (round(c) for c in self.kinematics.wheel_cps(twist))
            if max(abs(left), abs(right)) > rp.I32_MAX:
                raise DriverRefusedError(f"{self._name}: {twist} is beyond any wheel speed")
            self._drive(left, right)

    def stop(self) -> None:
        with self._lock:
            if not self.is_connected:
                return
            try:
                self._drive(0, 0)
            except DriverError as exc:
                log.warning("%s: stop not acknowledged: %s", self._name, exc)

    def enable(self) -> None:
        with self._lock:
            self._require("enable")
            self._enabled = True

    def disable(self) -> None:
        with self._lock:
            self._require("disable")
            self._enabled = False
            self._drive(0, 0)

    def odometry(self) -> Odometry:
        with self._lock:
            self._require("read odometry")
            left = rp.parse_speed(self._read(rp.Cmd.READ_SPEED_M1))
            right = rp.parse_speed(self._read(rp.Cmd.READ_SPEED_M2))
            now = self._clock.now_s()
            twist = self.kinematics.body_twist(left, right)
            if self._odom_prev is not None:
                t_prev, prev = self._odom_prev
                self._integrate(prev, twist, max(0.0, now - t_prev))
            self._odom_prev = (now, twist)
            x, y, yaw = self._pose
            return Odometry(now, x, y, yaw, twist.linear_mps, twist.angular_radps)

    @property
    def last_ack_s(self) -> float | None:
        return self._last_ack_s

    @property
    def info(self) -> dict[str, str]:
        """Settings and, when connected, a fresh status and battery read (never raises)."""
        with self._lock:
            cfg = self.config
            out = {
                "model": "RoboClaw",
                "firmware": self._firmware or "unknown",
                "port": cfg.port,
                "address": str(cfg.address),
                "baud": str(cfg.baud),
                "serial_timeout_s": f"{cfg.serial_timeout_s:g}",
                "accel_mps2": f"{cfg.accel_mps2:g}",
            }
            if not self.is_connected:
                out["state"] = "link lost" if self._link_lost else "closed"
                return out
            try:
                status = rp.parse_status(self._read(rp.Cmd.READ_STATUS))
                out["main_battery_v"] = (
                    f"{rp.parse_battery_v(self._read(rp.Cmd.READ_MAIN_BATTERY)):.1f}"
                )
            except DriverError as exc:
                out["state"] = f"unreadable ({exc})"
                return out
            text = rp.status_text(status)
            if status & rp.STATUS_ERROR_MASK:
                out["state"] = f"error: {text}"
            else:
                out["state"] = (
                    "disabled" if not self._enabled else ("ok" if text == "normal" else text)
                )
            return out

    # ------------------------------------------------------------ transactions

    def _require(self, action: str) -> serial.Serial:
        if self._port is None:
            if self._link_lost:
                raise DriverDisconnectedError(f"{self._name}: link lost; cannot {action}")
            raise NotConnectedError(self._name, action)
        return self._port

    def _drive(self, left_cps: int, right_cps: int) -> None:
        packet = rp.drive_speed_accel(self.config.address, self._accel_cps2, left_cps, right_cps)
        self._last_ack_s = self._write(packet, "speed command")

    def _write(self, packet: bytes, what: str) -> float:
        """Send a write command; return the clock time of the acknowledged attempt."""

        def attempt(port: serial.Serial) -> None:
            port.write(packet)
            got = port.read(1)
            if not got:
                raise _NoReply
            if got[0] != rp.ACK:
                raise ProtocolError(f"answered 0x{got[0]:02X} instead of the 0xFF acknowledgement")

        _, sent_s = self._transact(attempt, f"{what} (command {packet[1]})")
        return sent_s

    def _read(self, cmd: rp.Cmd) -> bytes:
        request = rp.read_request(self.config.address, cmd)
        n = (rp.COMMANDS[cmd].reply_bytes or 0) + rp.CRC_BYTES

        def attempt(port: serial.Serial) -> bytes:
            port.write(request)
            reply = port.read(n)
            if not reply:
                raise _NoReply
            if len(reply) < n:
                raise ProtocolError(f"short reply: {len(reply)} of {n} bytes")
            return rp.check_reply(self.config.address, cmd, reply)

        data, _ = self._transact(
            attempt, f"{cmd.name.lower().replace('_', ' ')} (command {int(cmd)})"
        )
        return data

    def _read_firmware(self) -> str:
        port = self._require("read the firmware version")
        request = rp.read_request(self.config.address, rp.Cmd.READ_FIRMWARE)

        def attempt(port: serial.Serial) -> bytes:
            port.write(request)
            text = port.read_until(rp.FIRMWARE_TERMINATOR, rp.FIRMWARE_MAX_BYTES)
            if not text:
                raise _NoReply
            if not text.endswith(rp.FIRMWARE_TERMINATOR):
                raise ProtocolError(f"firmware string not terminated: {text[:16]!r}...")
            return rp.check_reply(self.config.address, rp.Cmd.READ_FIRMWARE, text + port.read(2))

        self._set_timeout(port, self._firmware_timeout_s, "read the firmware version")
        try:
            data, _ = self._transact(attempt, "read firmware version (command 21)")
        finally:
            if self._port is not None:
                self._set_timeout(self._port, self._reply_timeout_s, "read the firmware version")
        return rp.parse_firmware(data)

    def _set_timeout(self, port: serial.Serial, timeout_s: float, what: str) -> None:
        """Change the read timeout (pyserial reconfigures the tty: it can fail too)."""
        try:
            port.timeout = timeout_s
        except _LINK_ERRORS as exc:
            self._lose_link()
            raise DriverDisconnectedError(
                f"{self._name}: link lost changing the read timeout to {what}: {exc}"
            ) from None

    def _transact(self, attempt: Callable[[serial.Serial], T], what: str) -> tuple[T, float]:
        """Run ``attempt`` up to retries + 1 times; typed error when every one fails."""
        port = self._require(what)
        garbled: ProtocolError | None = None
        attempts = self.config.retries + 1
        for i in range(attempts):
            try:
                if i > 0:
                    self.stats["retries"] += 1
                    self._resync(port)
                else:
                    port.reset_input_buffer()
                sent_s = self._clock.now_s()
                result = attempt(port)
            except (_NoReply, serial.SerialTimeoutException):
                self.stats["timeouts"] += 1
                continue
            except ProtocolError as exc:
                self.stats["garbled"] += 1
                garbled = exc
                continue
            except _LINK_ERRORS as exc:
                self._lose_link()
                raise DriverDisconnectedError(
                    f"{self._name}: link lost during {what}: {exc}"
                ) from None
            self.stats["transactions"] += 1
            return result, sent_s
        if garbled is not None:
            raise ProtocolError(
                f"{self._name}: {what}: no valid reply in {attempts} attempts; last: {garbled}"
            )
        raise DriverTimeoutError(
            f"{self._name}: {what}: no reply within {self.config.timeout_s * 1e3:g} ms, "
            f"{attempts} attempts"
        )

    def _resync(self, port: serial.Serial) -> None:
        """Drop what is in flight and wait until the line has been quiet for 12 ms."""
        port.reset_input_buffer()
        # A line that never goes quiet costs at most one more timeout, never a hang.
        for _ in range(max(1, math.ceil(self.config.timeout_s / _RESYNC_QUIET_S))):
            self._clock.sleep_until(self._clock.now_s() + _RESYNC_QUIET_S)
            if not port.in_waiting:
                return
            port.reset_input_buffer()

    def _lose_link(self) -> None:
        self._close_port()
        self._link_lost = True

    def _close_port(self) -> None:
        port, self._port = self._port, None
        if port is not None:
            try:
                port.close()
            except _LINK_ERRORS as exc:
                log.debug("%s: close failed: %s", self._name, exc)

    def _integrate(self, prev: Twist, now: Twist, dt_s: float) -> None:
        """Trapezoid in speed, midpoint in heading (second order in dt)."""
        v = 0.5 * (prev.linear_mps + now.linear_mps)
        w = 0.5 * (prev.angular_radps + now.angular_radps)
        x, y, yaw = self._pose
        mid = yaw + 0.5 * w * dt_s
        yaw = wrap_angle_rad(yaw + w * dt_s)
        self._pose = (x + v * dt_s * math.cos(mid), y + v * dt_s * math.sin(mid), yaw)


def open_roboclaw(spec: Spec, clock: Clock, robot: RobotConfig | None) -> MotorDriver:
    """Registry factory for ``roboclaw://``: kinematics and defaults from the robot."""
    robot = robot if robot is not None else RobotConfig()
    try:
        config = RoboClawConfig.from_spec(spec, robot)
    except SpecError:
        raise
    except ValueError as exc:  # a rule RoboClawConfig checks itself
        raise SpecError(f"{spec.raw}: {exc}") from None
    return RoboClawDriver(config, clock, DiffDrive.from_config(robot.kinematics))


def register() -> None:
    """Make ``open_base("roboclaw://...")`` build this driver (idempotent)."""
    from ..registry import register_base_scheme

    register_base_scheme("roboclaw", open_roboclaw, replace=True)
