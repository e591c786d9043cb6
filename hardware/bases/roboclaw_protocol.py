"""RoboClaw packet serial: checksum, packet layout and the commands we use. Pure, no I/O.

Sources (checked against both; no code copied): BasicMicro's *RoboClaw Series User
Manual* (sections "Packet Serial", "Advanced Packet Serial", "Encoders") and the
command enumeration and reply layouts of BasicMicro's public Python library
(``roboclaw_3.py`` / ``basicmicro``).

Framing (all multi-byte values big-endian)::

    write:  [address, command, data..., crc_hi, crc_lo]   ->  reply [0xFF]
    read:   [address, command]                             ->  reply [data..., crc_hi, crc_lo]

- ``address`` is 0x80..0x87 (128..135), set by the controller's packet-serial mode.
- The CRC is CRC-16/XMODEM (CCITT polynomial 0x1021, initial value 0, no reflection,
  no final XOR). A write's CRC covers address, command and data. A read request carries
  no CRC; the *reply's* CRC covers the request's address and command followed by the
  returned data, so a reply to the wrong question fails its checksum.
- An invalid write (bad CRC, wrong length) gets no answer at all: silence, not a NAK.
- The controller drops a half-received packet after 10 ms without a byte, so waiting
  10 ms of quiet on the line resynchronises it after garbage.

Commands used by the driver (``Cmd``):

====  ===========================  ==================================  ==================
code  name                         request data                         reply data
====  ===========================  ==================================  ==================
14    set serial timeout           timeout (u8, tenths of a second;     0xFF
                                   0 = off): no valid packet this long
                                   and both motors stop
18    read encoder speed M1        --                                   speed (i32, counts
                                                                        /s), status (u8,
                                                                        bit0 = backwards)
19    read encoder speed M2        --                                   as 18
21    read firmware version        --                                   text, "\\n", "\\0"
                                                                        (<= 48 bytes)
24    read main battery voltage    --                                   u16, tenths of V
40    drive M1/M2 with signed      accel (u32, counts/s^2), speed M1    0xFF
      speed and acceleration       (i32, counts/s), speed M2 (i32)
90    read status                  --                                   u32 bit mask (4.x
                                                                        firmware; older
                                                                        firmware sends u16)
====  ===========================  ==================================  ==================

Speeds are quadrature counts ("QPPS"): four per encoder line. The speed reply's status
byte repeats the sign; the signed 32-bit value is authoritative.
"""

from __future__ import annotations

import enum
import struct
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

from ..errors import ProtocolError

ACK = 0xFF
ADDRESS_MIN = 0x80  # 128
ADDRESS_MAX = 0x87  # 135
FIRMWARE_MAX_BYTES = 48  # the manual's upper bound, terminator included
FIRMWARE_TERMINATOR = b"\n\x00"
CRC_BYTES = 2
INTER_BYTE_RESET_S = 0.010  # the controller discards a partial packet after this gap
SERIAL_TIMEOUT_STEP_S = 0.1  # command 14 counts tenths of a second
SERIAL_TIMEOUT_MAX_S = 25.5  # 255 tenths

I32_MIN, I32_MAX = -(2**31), 2**31 - 1
U32_MAX = 2**32 - 1


class Cmd(enum.IntEnum):
    SET_SERIAL_TIMEOUT = 14
    READ_SPEED_M1 = 18
    READ_SPEED_M2 = 19
    READ_FIRMWARE = 21
    READ_MAIN_BATTERY = 24
    DRIVE_SPEED_ACCEL_M1M2 = 40
    READ_STATUS = 90


@dataclass(frozen=True, slots=True)
class CommandSpec:
    cmd: Cmd
    write: bool  # True: data + CRC sent, 0xFF back; False: read, data + CRC back
    request_bytes: int  # data bytes sent after the command byte (writes only)
    reply_bytes: int | None  # data bytes returned before the CRC; None: terminated text


COMMANDS: Mapping[int, CommandSpec] = MappingProxyType(
    {
        Cmd.SET_SERIAL_TIMEOUT: CommandSpec(Cmd.SET_SERIAL_TIMEOUT, True, 1, 0),
        Cmd.READ_SPEED_M1: CommandSpec(Cmd.READ_SPEED_M1, False, 0, 5),
        Cmd.READ_SPEED_M2: CommandSpec(Cmd.READ_SPEED_M2, False, 0, 5),
        Cmd.READ_FIRMWARE: CommandSpec(Cmd.READ_FIRMWARE, False, 0, None),
        Cmd.READ_MAIN_BATTERY: CommandSpec(Cmd.READ_MAIN_BATTERY, False, 0, 2),
        Cmd.DRIVE_SPEED_ACCEL_M1M2: CommandSpec(Cmd.DRIVE_SPEED_ACCEL_M1M2, True, 12, 0),
        Cmd.READ_STATUS: CommandSpec(Cmd.READ_STATUS, False, 0, 4),
    }
)

# Status bits of command 90, 4.x firmware (the manual's "Read Status" table).
STATUS_FLAGS: tuple[tuple[int, str], ...] = (
    (0x00000001, "e-stop"),
    (0x00000002, "temperature error"),
    (0x00000004, "temperature 2 error"),
    (0x00000008, "main voltage high error"),
    (0x00000010, "logic voltage high error"),
    (0x00000020, "logic voltage low error"),
    (0x00000040, "M1 driver fault"),
    (0x00000080, "M2 driver fault"),
    (0x00000100, "M1 speed error"),
    (0x00000200, "M2 speed error"),
    (0x00000400, "M1 position error"),
    (0x00000800, "M2 position error"),
    (0x00001000, "M1 current error"),
    (0x00002000, "M2 current error"),
    (0x00010000, "M1 over-current warning"),
    (0x00020000, "M2 over-current warning"),
    (0x00040000, "main voltage high warning"),
    (0x00080000, "main voltage low warning"),
    (0x00100000, "temperature warning"),
    (0x00200000, "temperature 2 warning"),
    (0x00400000, "S4 triggered"),
    (0x00800000, "S5 triggered"),
    (0x01000000, "speed error limit warning"),
    (0x02000000, "position error limit warning"),
)
STATUS_ERROR_MASK = 0x0000FFFF  # bits below 16 are errors; the controller stops on them


# --------------------------------------------------------------------------- checksum


def _crc_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


_CRC_TABLE = _crc_table()


def crc16(data: bytes, crc: int = 0) -> int:
    """CRC-16/XMODEM: poly 0x1021, init 0, MSB first. ``crc16(b"123456789") == 0x31C3``."""
    for byte in data:
        crc = ((crc << 8) & 0xFFFF) ^ _CRC_TABLE[(crc >> 8) ^ byte]
    return crc


def with_crc(body: bytes) -> bytes:
    return body + crc16(body).to_bytes(CRC_BYTES, "big")


# ----------------------------------------------------------------------------- host


def check_address(address: int) -> int:
    if not ADDRESS_MIN <= address <= ADDRESS_MAX:
        raise ValueError(f"RoboClaw address {address} is not in [{ADDRESS_MIN}, {ADDRESS_MAX}]")
    return address


def write_packet(address: int, cmd: Cmd, data: bytes) -> bytes:
    """A write command, CRC appended; the controller answers one ACK byte."""
    spec = COMMANDS[cmd]
    if not spec.write or len(data) != spec.request_bytes:
        raise ValueError(
            f"command {cmd.name} takes {spec.request_bytes} data bytes, not {len(data)}"
        )
    return with_crc(bytes((check_address(address), cmd)) + data)


def read_request(address: int, cmd: Cmd) -> bytes:
    """A read command: address and command only, no CRC."""
    if COMMANDS[cmd].write:
        raise ValueError(f"command {cmd.name} is a write, not a read")
    return bytes((check_address(address), cmd))


def set_serial_timeout(address: int, timeout_s: float) -> bytes:
    """Command 14; ``timeout_s`` is rounded to tenths, 0 turns the timeout off."""
    tenths = round(timeout_s / SERIAL_TIMEOUT_STEP_S)
    if not 0 <= tenths <= 255:
        raise ValueError(f"serial timeout {timeout_s} s is not in [0, {SERIAL_TIMEOUT_MAX_S}] s")
    return write_packet(address, Cmd.SET_SERIAL_TIMEOUT, bytes((tenths,)))


def drive_speed_accel(address: int, accel_cps2: int, m1_cps: int, m2_cps: int) -> bytes:
    """Command 40: both motors to signed speeds (counts/s), ramping at ``accel_cps2``."""
    if not 0 <= accel_cps2 <= U32_MAX:
        raise ValueError(f"acceleration {accel_cps2} counts/s^2 does not fit an unsigned 32-bit")
    for name, value in (("M1", m1_cps), ("M2", m2_cps)):
        if not I32_MIN <= value <= I32_MAX:
            raise ValueError(f"{name} speed {value} counts/s does not fit a signed 32-bit")
    data = struct.pack(">Iii", accel_cps2, m1_cps, m2_cps)
    return write_packet(address, Cmd.DRIVE_SPEED_ACCEL_M1M2, data)


def check_reply(address: int, cmd: Cmd, reply: bytes) -> bytes:
    """The data of a read reply (``data + crc``) after checking its length and CRC."""
    spec = COMMANDS[cmd]
    if spec.reply_bytes is not None and len(reply) != spec.reply_bytes + CRC_BYTES:
        raise ProtocolError(
            f"reply to command {int(cmd)} ({cmd.name}) has {len(reply)} bytes, "
            f"expected {spec.reply_bytes + CRC_BYTES}"
        )
    if len(reply) < CRC_BYTES:
        raise ProtocolError(f"reply to command {int(cmd)} ({cmd.name}) is too short")
    data, got = reply[:-CRC_BYTES], int.from_bytes(reply[-CRC_BYTES:], "big")
    want = crc16(bytes((address, cmd)) + data)
    if got != want:
        raise ProtocolError(
            f"reply to command {int(cmd)} ({cmd.name}) failed its checksum "
            f"(got 0x{got:04X}, computed 0x{want:04X})"
        )
    return data


def parse_speed(data: bytes) -> int:
    """Commands 18/19: signed counts per second."""
    (speed,) = struct.unpack(">i", data[:4])
    return int(speed)


def parse_firmware(data: bytes) -> str:
    """Command 21: the text before the "\\n\\0" terminator."""
    if not data.endswith(FIRMWARE_TERMINATOR):
        raise ProtocolError("firmware string is not terminated by a line feed and a null")
    text = data[: -len(FIRMWARE_TERMINATOR)]
    try:
        return text.decode("ascii")
    except UnicodeDecodeError:
        raise ProtocolError(f"firmware string is not ASCII: {text!r}") from None


def parse_battery_v(data: bytes) -> float:
    """Command 24: volts."""
    return int.from_bytes(data, "big") / 10.0


def parse_status(data: bytes) -> int:
    return int.from_bytes(data, "big")


def status_text(status: int) -> str:
    """``"normal"`` or the set flags, comma-separated."""
    names = [name for bit, name in STATUS_FLAGS if status & bit]
    known = 0
    for bit, _ in STATUS_FLAGS:
        known |= bit
    if status & ~known:
        names.append(f"unknown bits 0x{status & ~known:08X}")
    return ", ".join(names) if names else "normal"


# ---------------------------------------------------------------------------- device


def reply_packet(address: int, cmd: int, data: bytes) -> bytes:
    """What a controller sends back for a read: data + CRC over address, command, data."""
    return data + crc16(bytes((address, cmd)) + data).to_bytes(CRC_BYTES, "big")


def speed_reply_data(speed_cps: int) -> bytes:
    return struct.pack(">iB", speed_cps, 1 if speed_cps < 0 else 0)


def firmware_reply_data(text: str) -> bytes:
    data = text.encode("ascii") + FIRMWARE_TERMINATOR
    if len(data) > FIRMWARE_MAX_BYTES:
        raise ValueError(f"firmware string longer than {FIRMWARE_MAX_BYTES} bytes: {text!r}")
    return data


def unpack_drive_speed_accel(data: bytes) -> tuple[int, int, int]:
    """Command 40 data -> (accel counts/s^2, M1 counts/s, M2 counts/s)."""
    accel, m1, m2 = struct.unpack(">Iii", data)
    return int(accel), int(m1), int(m2)
