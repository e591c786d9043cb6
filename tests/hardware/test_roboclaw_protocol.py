"""RoboClaw packet serial framing: checksum, packet layout, reply checking."""

from __future__ import annotations

import random
import struct

import pytest

from escort_robot.hardware import ProtocolError
from escort_robot.hardware.bases import roboclaw_protocol as rp


def manual_crc16(data: bytes) -> int:
    """The bit-by-bit CRC from the RoboClaw manual, as an independent reference."""
    crc = 0
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else crc << 1
            crc &= 0xFFFF
    return crc


def test_crc_is_xmodem() -> None:
    # The published CRC-16/XMODEM check value.
    assert rp.crc16(b"123456789") == 0x31C3
    rng = random.Random(1)
    for _ in range(200):
        data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 40)))
        assert rp.crc16(data) == manual_crc16(data)


def test_write_packet_layout_and_crc() -> None:
    packet = rp.drive_speed_accel(0x80, 12000, 1000, -1000)
    assert packet[:2] == bytes((0x80, 40))
    accel, m1, m2 = struct.unpack(">Iii", packet[2:14])
    assert (accel, m1, m2) == (12000, 1000, -1000)
    assert int.from_bytes(packet[14:], "big") == manual_crc16(packet[:14])
    # A CRC appended big-endian makes the whole packet check to zero.
    assert rp.crc16(packet) == 0


def test_negative_speeds_are_twos_complement_big_endian() -> None:
    packet = rp.drive_speed_accel(0x81, 1, -1, rp.I32_MIN)
    assert packet[6:10] == b"\xff\xff\xff\xff"
    assert packet[10:14] == b"\x80\x00\x00\x00"
    assert rp.unpack_drive_speed_accel(packet[2:14]) == (1, -1, rp.I32_MIN)


def test_out_of_range_values_are_rejected() -> None:
    with pytest.raises(ValueError, match="signed 32-bit"):
        rp.drive_speed_accel(0x80, 1, rp.I32_MAX + 1, 0)
    with pytest.raises(ValueError, match="unsigned 32-bit"):
        rp.drive_speed_accel(0x80, -1, 0, 0)
    for address in (0x7F, 0x88):
        with pytest.raises(ValueError, match="address"):
            rp.read_request(address, rp.Cmd.READ_STATUS)
    with pytest.raises(ValueError, match="serial timeout"):
        rp.set_serial_timeout(0x80, 30.0)


def test_serial_timeout_counts_tenths() -> None:
    packet = rp.set_serial_timeout(0x80, 0.5)
    assert packet[:3] == bytes((0x80, 14, 5))
    assert rp.crc16(packet) == 0


def test_read_request_carries_no_crc() -> None:
    assert rp.read_request(0x82, rp.Cmd.READ_SPEED_M2) == bytes((0x82, 19))


def test_reply_checked_over_address_command_and_data() -> None:
    reply = rp.reply_packet(0x80, rp.Cmd.READ_SPEED_M1, rp.speed_reply_data(-1234))
    data = rp.check_reply(0x80, rp.Cmd.READ_SPEED_M1, reply)
    assert rp.parse_speed(data) == -1234
    assert data[4] == 1  # direction byte: backwards
    for i in range(len(reply)):
        for bit in range(8):
            bad = bytearray(reply)
            bad[i] ^= 1 << bit
            with pytest.raises(ProtocolError, match="checksum"):
                rp.check_reply(0x80, rp.Cmd.READ_SPEED_M1, bytes(bad))
    # The same bytes answering another question (or another address) fail too.
    with pytest.raises(ProtocolError):
        rp.check_reply(0x80, rp.Cmd.READ_SPEED_M2, reply)
    with pytest.raises(ProtocolError):
        rp.check_reply(0x81, rp.Cmd.READ_SPEED_M1, reply)
    with pytest.raises(ProtocolError, match="bytes"):
        rp.check_reply(0x80, rp.Cmd.READ_SPEED_M1, reply[:-1])


def test_firmware_reply_round_trip_and_terminator() -> None:
    text = "USB Roboclaw 2x15a v4.1.34"
    reply = rp.reply_packet(0x80, rp.Cmd.READ_FIRMWARE, rp.firmware_reply_data(text))
    assert rp.parse_firmware(rp.check_reply(0x80, rp.Cmd.READ_FIRMWARE, reply)) == text
    with pytest.raises(ProtocolError, match="terminated"):
        rp.parse_firmware(b"RoboClaw")
    with pytest.raises(ValueError):
        rp.firmware_reply_data("x" * rp.FIRMWARE_MAX_BYTES)


def test_battery_and_status_decoding() -> None:
    assert rp.parse_battery_v((243).to_bytes(2, "big")) == pytest.approx(24.3)
    assert rp.status_text(0) == "normal"
    assert rp.status_text(0x1) == "e-stop"
    assert "M2 driver fault" in rp.status_text(0x80 | 0x1)
    assert "unknown" in rp.status_text(0x80000000)


def test_command_table_matches_builders() -> None:
    for cmd, spec in rp.COMMANDS.items():
        assert spec.cmd == cmd
        if spec.write:
            with pytest.raises(ValueError):
                rp.read_request(0x80, spec.cmd)
        else:
            with pytest.raises(ValueError):
                rp.write_packet(0x80, spec.cmd, b"")
