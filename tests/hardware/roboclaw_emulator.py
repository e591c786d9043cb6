"""A byte-level RoboClaw on a pseudo-terminal, for testing the real driver unchanged.

``RoboClawEmulator`` opens a pty pair and serves the packet-serial protocol of
:mod:`~escort_robot.hardware.bases.roboclaw_protocol` on the master side from its own thread;
the driver opens :attr:`RoboClawEmulator.port` (a stable symlink to the slave, like
``/dev/serial/by-id/...``) with pyserial, exactly as it would open ``/dev/ttyACM0``.

What it does, as the controller does:

- checks every write's CRC; a bad CRC, a wrong address, an unknown command or a packet
  interrupted by more than 10 ms of quiet gets no answer at all;
- acknowledges valid writes with 0xFF, answers reads with data + CRC;
- ramps each wheel towards its commanded speed at the commanded acceleration and
  integrates the encoders;
- enforces its serial timeout (command 14): no valid packet for that long and both
  wheels are stopped at once.

Fault knobs, settable at any time from the test thread:

==================== ==========================================================
corrupt_probability  chance that a reply gets one bit flipped (0)
silent               replies are not sent; commands are still obeyed (TX wire cut)
deaf                 incoming bytes are ignored (RX wire cut); the timeout fires
reply_delay_s        every reply leaves this late (0)
reply_prefix         bytes sent before every reply: a noisy line (b"")
inject_garbage()     bytes sent just before the next reply
send_garbage()       bytes sent now, unsolicited
unplug() / replug()  the device vanishes (the driver sees the link drop) / returns
                     at the same :attr:`port` path; the motor state carries on
==================== ==========================================================

``events`` and ``wheels`` record, with stamps on the emulator's clock, every packet and
fault and every change of the wheel speeds, so tests can assert sequences.
"""

from __future__ import annotations

import contextlib
import os
import random
import select
import shutil
import tempfile
import threading
import tty
from collections import deque
from dataclasses import dataclass
from types import TracebackType
from typing import Self

from escort_robot.clock import Clock, MonotonicClock
from escort_robot.hardware.bases import roboclaw_protocol as rp

DEFAULT_FIRMWARE = "USB Roboclaw 2x15a v4.1.34"
_TICK_S = 0.002  # physics and timeout resolution of the serving thread
_HISTORY_MAX = 100_000


@dataclass(frozen=True, slots=True)
class EmulatorEvent:
    stamp_s: float
    kind: str  # write, read, crc_error, stray_bytes, unknown_command, partial_dropped,
    #            serial_timeout, reply_dropped, garbage_sent, unplug, replug
    cmd: int | None = None
    detail: str = ""


@dataclass(frozen=True, slots=True)
class WheelSample:
    stamp_s: float
    m1_target_cps: int
    m2_target_cps: int
    m1_cps: float
    m2_cps: float


class RoboClawEmulator:
    """An emulated RoboClaw 2-channel controller on a pty (see the module docstring)."""

    def __init__(
        self,
        address: int = 0x80,
        *,
        firmware: str = DEFAULT_FIRMWARE,
        battery_v: float = 24.0,
        status: int = 0,
        clock: Clock | None = None,
        seed: int = 0,
    ) -> None:
        self.address = rp.check_address(address)
        self.firmware = firmware
        self.battery_v = battery_v
        self.status = status
        self._clock: Clock = clock if clock is not None else MonotonicClock()
        self._rng = random.Random(seed)
        # Fault knobs (plain attributes: one assignment is atomic under the GIL).
        self.corrupt_probability = 0.0
        self.silent = False
        self.deaf = False
        self.reply_delay_s = 0.0
        self.reply_prefix = b""

        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._dir = tempfile.mkdtemp(prefix="roboclaw-emu-")
        self.port = os.path.join(self._dir, "ttyRoboClaw0")
        self._master: int | None = None
        self._slave: int | None = None
        self._rx = bytearray()
        self._rx_last_s = 0.0
        self._out: deque[tuple[float, bytes]] = deque()  # (due_s, bytes) replies queued
        self._garbage_next = b""

        self.events: deque[EmulatorEvent] = deque(maxlen=_HISTORY_MAX)
        self.wheels: deque[WheelSample] = deque(maxlen=_HISTORY_MAX)
        self._t_s: float | None = None  # physics integrated up to here
        self._look_s = 0.0  # the serving thread last read the line at this time
        self._target = [0, 0]  # counts/s
        self._speed = [0.0, 0.0]  # counts/s
        self._encoder = [0.0, 0.0]  # counts
        self._accel_cps2 = 0
        self._serial_timeout_s = 0.0  # 0: off, as after power-up
        self._last_valid_s: float | None = None
        self._timed_out = False

    # ---------------------------------------------------------------- lifecycle

    def start(self) -> Self:
        with self._lock:
            if self._thread is not None:
                return self
            self._open_pty()
            self._t_s = self._look_s = self._clock.now_s()
            self._stop.clear()
            self._thread = threading.Thread(target=self._serve, name="roboclaw-emu", daemon=True)
            self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        with self._lock:
            self._close_pty()
        shutil.rmtree(self._dir, ignore_errors=True)

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def unplug(self) -> None:
        """The device disappears: the pty closes, the driver's next I/O fails."""
        with self._lock:
            self._close_pty()
            self._event("unplug")

    def replug(self) -> None:
        """The device comes back at the same :attr:`port` path."""
        with self._lock:
            if self._master is None:
                self._open_pty()
                self._event("replug")

    # -------------------------------------------------------------- fault knobs

    def inject_garbage(self, data: bytes) -> None:
        """Send ``data`` on the line just before the next reply."""
        with self._lock:
            self._garbage_next += data

    def send_garbage(self, data: bytes) -> None:
        """Send ``data`` on the line now, unsolicited."""
        with self._lock:
            self._out.append((self._clock.now_s(), data))
            self._event("garbage_sent", None, data.hex())

    # -------------------------------------------------------------------- state

    @property
    def serial_timeout_s(self) -> float:
        with self._lock:
            return self._serial_timeout_s

    @property
    def accel_cps2(self) -> int:
        with self._lock:
            return self._accel_cps2

    @property
    def target_cps(self) -> tuple[int, int]:
        with self._lock:
            return self._target[0], self._target[1]

    # The state as of the serving thread's last tick (2 ms): only that thread knows
    # whether bytes are waiting, so only it may decide the serial timeout has passed.

    @property
    def speed_cps(self) -> tuple[float, float]:
        with self._lock:
            return self._speed[0], self._speed[1]

    @property
    def encoder_counts(self) -> tuple[float, float]:
        with self._lock:
            return self._encoder[0], self._encoder[1]

    @property
    def last_valid_packet_s(self) -> float | None:
        with self._lock:
            return self._last_valid_s

    def events_of(self, kind: str) -> list[EmulatorEvent]:
        with self._lock:
            return [e for e in self.events if e.kind == kind]

    # ---------------------------------------------------------------- internals

    def _open_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no line editing, no CR/LF translation
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.port)
        os.symlink(os.ttyname(slave), self.port)
        self._rx.clear()
        self._out.clear()

    def _close_pty(self) -> None:
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.port)

    def _event(self, kind: str, cmd: int | None = None, detail: str = "") -> None:
        self.events.append(EmulatorEvent(self._clock.now_s(), kind, cmd, detail))

    def _serve(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                master = self._master
                wait_s = _TICK_S
                if self._out:
                    wait_s = max(0.0, min(wait_s, self._out[0][0] - self._clock.now_s()))
            if master is None:  # unplugged: the controller itself runs on
                self._stop.wait(_TICK_S)
                with self._lock:
                    self._look_s = self._clock.now_s()
                    self._advance(self._look_s)
                continue
            try:
                ready, _, _ = select.select([master], [], [], wait_s)
                data = os.read(master, 4096) if ready else b""
            except (OSError, ValueError):  # unplugged under our feet
                data = b""
            with self._lock:
                if self._master != master:
                    continue
                now = self._clock.now_s()
                if data and not self.deaf:
                    # The bytes arrived after our last look at the line, we cannot tell
                    # when: on a starved thread, taking "now" would fire the serial
                    # timeout on a packet that came in time.
                    arrival_s = min(now, self._look_s)
                    self._advance(arrival_s)
                    self._receive(data, arrival_s)
                self._advance(now)
                self._flush_out(now)
                self._look_s = now

    def _flush_out(self, now: float) -> None:
        while self._out and self._out[0][0] <= now and self._master is not None:
            _, data = self._out.popleft()
            with contextlib.suppress(OSError):
                os.write(self._master, data)

    def _receive(self, data: bytes, now: float) -> None:
        if self._rx and now - self._rx_last_s > rp.INTER_BYTE_RESET_S:
            self._event("partial_dropped", None, bytes(self._rx).hex())
            self._rx.clear()
        self._rx_last_s = now
        for byte in data:
            self._feed(byte, now)

    def _feed(self, byte: int, now: float) -> None:
        rx = self._rx
        rx.append(byte)
        if len(rx) == 1:
            if byte != self.address:
                self._event("stray_bytes", None, f"{byte:02x}")
                rx.clear()
            return
        spec = rp.COMMANDS.get(rx[1])
        if spec is None:
            self._event("unknown_command", rx[1], bytes(rx).hex())
            rx.clear()
            return
        if not spec.write:
            cmd = rx[1]
            rx.clear()
            self._valid_packet(now)
            self._event("read", cmd)
            self._reply(rp.reply_packet(self.address, cmd, self._read_data(spec.cmd)), now)
            return
        if len(rx) < 2 + spec.request_bytes + rp.CRC_BYTES:
            return
        packet = bytes(rx)
        rx.clear()
        body, crc = packet[: -rp.CRC_BYTES], int.from_bytes(packet[-rp.CRC_BYTES :], "big")
        if rp.crc16(body) != crc:
            self._event("crc_error", spec.cmd, packet.hex())
            return  # the real controller stays silent
        self._valid_packet(now)
        self._apply_write(spec.cmd, body[2:])
        self._reply(bytes((rp.ACK,)), now)

    def _valid_packet(self, now: float) -> None:
        self._last_valid_s = now
        self._timed_out = False

    def _read_data(self, cmd: rp.Cmd) -> bytes:
        if cmd == rp.Cmd.READ_SPEED_M1:
            return rp.speed_reply_data(round(self._speed[0]))
        if cmd == rp.Cmd.READ_SPEED_M2:
            return rp.speed_reply_data(round(self._speed[1]))
        if cmd == rp.Cmd.READ_FIRMWARE:
            return rp.firmware_reply_data(self.firmware)
        if cmd == rp.Cmd.READ_MAIN_BATTERY:
            return round(self.battery_v * 10).to_bytes(2, "big")
        if cmd == rp.Cmd.READ_STATUS:
            return self.status.to_bytes(4, "big")
        raise AssertionError(f"no read handler for {cmd!r}")  # table and handlers disagree

    def _apply_write(self, cmd: rp.Cmd, data: bytes) -> None:
        if cmd == rp.Cmd.SET_SERIAL_TIMEOUT:
            self._serial_timeout_s = data[0] * rp.SERIAL_TIMEOUT_STEP_S
            self._event("write", cmd, f"serial_timeout_s={self._serial_timeout_s:g}")
        elif cmd == rp.Cmd.DRIVE_SPEED_ACCEL_M1M2:
            accel, m1, m2 = rp.unpack_drive_speed_accel(data)
            self._accel_cps2 = accel
            self._target = [m1, m2]
            self._event("write", cmd, f"accel={accel} m1={m1} m2={m2}")
            self._sample(self._clock.now_s())
        else:
            raise AssertionError(f"no write handler for {cmd!r}")

    def _reply(self, data: bytes, now: float) -> None:
        if self.corrupt_probability > 0.0 and self._rng.random() < self.corrupt_probability:
            flipped = bytearray(data)
            flipped[self._rng.randrange(len(flipped))] ^= 1 << self._rng.randrange(8)
            data = bytes(flipped)
        data, self._garbage_next = self._garbage_next + self.reply_prefix + data, b""
        if self.silent:
            self._event("reply_dropped", None, data.hex())
            return
        self._out.append((now + self.reply_delay_s, data))
        self._flush_out(now)

    def _advance(self, now: float) -> None:
        """Ramp the wheels and integrate the encoders up to ``now``; fire the timeout."""
        if self._t_s is None or now <= self._t_s:
            return
        t0 = self._t_s
        timeout = self._serial_timeout_s
        if (
            timeout > 0.0
            and not self._timed_out
            and self._last_valid_s is not None
            and now - self._last_valid_s > timeout
        ):
            t_trip = max(t0, self._last_valid_s + timeout)
            self._integrate(t0, t_trip)
            self._timed_out = True
            self._target = [0, 0]
            self._speed = [0.0, 0.0]
            self.events.append(EmulatorEvent(t_trip, "serial_timeout", None, f"{timeout:g} s"))
            self.wheels.append(WheelSample(t_trip, 0, 0, 0.0, 0.0))
            t0 = t_trip
        self._integrate(t0, now)
        self._t_s = now

    def _integrate(self, t0_s: float, t1_s: float) -> None:
        dt_s = t1_s - t0_s
        if dt_s <= 0.0:
            return
        changed = False
        for i in range(2):
            v0, target = self._speed[i], float(self._target[i])
            step = self._accel_cps2 * dt_s if self._accel_cps2 > 0 else float("inf")
            v1 = target if abs(target - v0) <= step else v0 + (step if target > v0 else -step)
            if v1 != v0:
                changed = True
            # Trapezoid: exact while the ramp does not end inside the step (2 ms ticks).
            self._encoder[i] += 0.5 * (v0 + v1) * dt_s
            self._speed[i] = v1
        if changed:
            self._sample(t1_s)

    def _sample(self, stamp_s: float) -> None:
        self.wheels.append(WheelSample(stamp_s, *self._target, *self._speed))
