"""The RoboClaw driver against the byte-level emulator on a real pseudo-terminal.

Hardware-in-the-loop tier: real pyserial, real bytes, real time (short timeouts).
"""

from __future__ import annotations

import math
import termios
import threading
import time
from collections.abc import Callable, Iterator

import pytest
import serial

from escort_robot.clock import MonotonicClock
from escort_robot.config import KinematicsConfig, RobotConfig
from escort_robot.hardware import (
    DriverDisconnectedError,
    DriverRefusedError,
    DriverTimeoutError,
    NotConnectedError,
    ProtocolError,
    SpecError,
    open_base,
    parse_spec,
)
from escort_robot.hardware import registry as registry_module
from escort_robot.hardware.bases import roboclaw_protocol as rp
from escort_robot.hardware.bases.roboclaw import (
    RoboClawConfig,
    RoboClawDriver,
    open_roboclaw,
    register,
)
from escort_robot.types import Twist
from tests.hardware.roboclaw_emulator import RoboClawEmulator

TIMEOUT_MS = 100  # generous: the emulator thread shares two busy cores
RETRIES = 2
SERIAL_TIMEOUT_S = 0.2
ROBOT = RobotConfig(
    kinematics=KinematicsConfig(wheel_radius_m=0.1, track_width_m=0.5, encoder_counts_per_rev=2000)
)
COUNTS_PER_M = 2000 / (2 * math.pi * 0.1)


@pytest.fixture
def own_registry(monkeypatch: pytest.MonkeyPatch) -> None:
    """Registrations made by a test stay in that test."""
    monkeypatch.setattr(registry_module, "_BASES", dict(registry_module._BASES))


@pytest.fixture
def emu() -> Iterator[RoboClawEmulator]:
    with RoboClawEmulator(seed=3) as e:
        yield e


def make_driver(emu: RoboClawEmulator, **options: object) -> RoboClawDriver:
    opts: dict[str, object] = {
        "timeout_ms": TIMEOUT_MS,
        "retries": RETRIES,
        "serial_timeout_s": SERIAL_TIMEOUT_S,
    }
    opts.update(options)
    query = "&".join(f"{k}={v}" for k, v in opts.items())
    driver = open_roboclaw(parse_spec(f"roboclaw://{emu.port}?{query}"), MonotonicClock(), ROBOT)
    assert isinstance(driver, RoboClawDriver)
    return driver


def wait_for(condition: Callable[[], bool], within_s: float) -> bool:
    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.005)
    return condition()


def drive_for(driver: RoboClawDriver, twist: Twist, seconds: float, period_s: float = 0.02) -> None:
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        driver.send(twist)
        driver.odometry()
        time.sleep(period_s)


def writes(emu: RoboClawEmulator) -> int:
    return len(emu.events_of("write"))


# ------------------------------------------------------------------- emulator


def test_emulator_answers_only_valid_packets(emu: RoboClawEmulator) -> None:
    with serial.Serial(emu.port, 38400, timeout=0.1) as line:
        good = rp.drive_speed_accel(0x80, 1000, 300, -300)
        bad = bytearray(good)
        bad[-1] ^= 0x01
        line.write(bad)
        assert line.read(1) == b""  # a bad CRC is met with silence, as on the device
        assert emu.target_cps == (0, 0)
        assert len(emu.events_of("crc_error")) == 1
        line.write(good[:5])  # half a packet, then more than 10 ms of quiet
        time.sleep(0.03)
        line.write(good)
        assert line.read(1) == bytes((rp.ACK,))
        assert emu.target_cps == (300, -300)
        assert len(emu.events_of("partial_dropped")) == 1


# ---------------------------------------------------------------------- connect


def test_connect_reads_firmware_sets_serial_timeout_and_starts_stopped(
    emu: RoboClawEmulator,
) -> None:
    with make_driver(emu) as driver:
        assert driver.is_connected
        assert emu.serial_timeout_s == pytest.approx(SERIAL_TIMEOUT_S)
        assert emu.target_cps == (0, 0)
        info = driver.info
        assert info["firmware"] == emu.firmware
        assert info["state"] == "ok"
        assert info["main_battery_v"] == "24.0"
    assert not driver.is_connected


def test_serial_timeout_defaults_to_the_robot_watchdog(
    emu: RoboClawEmulator, own_registry: None
) -> None:
    register()
    robot = RobotConfig(command_watchdog_s=0.35)  # the controller counts tenths: 0.3 s
    driver = open_base(f"roboclaw://{emu.port}?timeout_ms={TIMEOUT_MS}", MonotonicClock(), robot)
    with driver:
        assert emu.serial_timeout_s == pytest.approx(0.3)


def test_status_errors_show_in_info(emu: RoboClawEmulator) -> None:
    emu.status = 0x1  # e-stop
    with make_driver(emu) as driver:
        assert driver.info["state"] == "error: e-stop"


def test_nobody_at_that_address_is_a_timeout_naming_it() -> None:
    with RoboClawEmulator(address=0x81) as emu:
        driver = make_driver(emu, address=128)
        with pytest.raises(DriverTimeoutError, match="address 128"):
            driver.connect()
        assert not driver.is_connected


def test_missing_device_is_a_disconnect() -> None:
    spec = parse_spec("roboclaw:///dev/does-not-exist-roboclaw?timeout_ms=20")
    driver = open_roboclaw(spec, MonotonicClock(), ROBOT)
    with pytest.raises(DriverDisconnectedError, match="cannot open"):
        driver.connect()


def test_a_second_driver_cannot_share_the_port(emu: RoboClawEmulator) -> None:
    with make_driver(emu), pytest.raises(DriverDisconnectedError):
        make_driver(emu).connect()


# ------------------------------------------------------------------ commands


def test_send_is_acknowledged_and_wheel_speeds_follow_the_kinematics(
    emu: RoboClawEmulator,
) -> None:
    with make_driver(emu, accel_mps2=2.0) as driver:
        before = time.monotonic()
        driver.send(Twist(0.4, 0.5))
        ack = driver.last_ack_s
        assert ack is not None and before <= ack <= time.monotonic()
        v_left, v_right = 0.4 - 0.5 * 0.25, 0.4 + 0.5 * 0.25
        assert emu.target_cps == (round(v_left * COUNTS_PER_M), round(v_right * COUNTS_PER_M))
        assert emu.accel_cps2 == round(2.0 * COUNTS_PER_M)

        driver.send(Twist(0.0, -1.0))  # spin clockwise: left forward, right back
        left, right = emu.target_cps
        assert left == -right == round(0.25 * COUNTS_PER_M)

        driver.stop()
        assert emu.target_cps == (0, 0)


def test_odometry_integrates_the_read_back_wheel_speeds(emu: RoboClawEmulator) -> None:
    with make_driver(emu, accel_mps2=5.0) as driver:
        drive_for(driver, Twist(0.3, 0.6), 0.6)
        odom = driver.odometry()
        enc_left, enc_right = (c / COUNTS_PER_M for c in emu.encoder_counts)
    # Ground truth from the emulator's encoders (a slip-free robot).
    true_yaw = (enc_right - enc_left) / 0.5
    true_dist = 0.5 * (enc_left + enc_right)
    assert true_dist > 0.1
    assert odom.yaw_rad == pytest.approx(true_yaw, abs=0.03)
    chord_m = 2 * (true_dist / true_yaw) * math.sin(true_yaw / 2)  # of the arc driven
    assert math.hypot(odom.x_m, odom.y_m) == pytest.approx(chord_m, abs=0.02)
    assert odom.linear_mps == pytest.approx(0.3, abs=0.01)
    assert odom.angular_radps == pytest.approx(0.6, abs=0.02)


def test_non_finite_commands_are_refused_and_never_sent(emu: RoboClawEmulator) -> None:
    with make_driver(emu) as driver:
        n = writes(emu)
        with pytest.raises(DriverRefusedError, match="non-finite"):
            driver.send(Twist(float("nan"), 0.0))
        assert writes(emu) == n


def test_disable_brakes_and_refuses_motion_until_enable(emu: RoboClawEmulator) -> None:
    with make_driver(emu) as driver:
        driver.send(Twist(0.2, 0.0))
        driver.disable()
        assert emu.target_cps == (0, 0)
        with pytest.raises(DriverRefusedError, match="disabled"):
            driver.send(Twist(0.2, 0.0))
        driver.send(Twist(0.0, 0.0))  # zero is always allowed
        assert driver.info["state"] == "disabled"
        driver.enable()
        driver.send(Twist(0.2, 0.0))
        assert emu.target_cps[0] > 0


def test_use_before_connect_is_a_wiring_error(emu: RoboClawEmulator) -> None:
    driver = make_driver(emu)
    with pytest.raises(NotConnectedError):
        driver.send(Twist(0.1, 0.0))
    with pytest.raises(NotConnectedError):
        driver.odometry()
    driver.stop()  # best effort, never raises
    driver.disconnect()
    assert driver.info["state"] == "closed"


# -------------------------------------------------------------------- faults


def test_corrupt_replies_are_retried_then_a_protocol_error(emu: RoboClawEmulator) -> None:
    with make_driver(emu) as driver:
        emu.corrupt_probability = 1.0
        n = writes(emu)
        with pytest.raises(ProtocolError, match="3 attempts"):
            driver.send(Twist(0.2, 0.0))
        assert writes(emu) - n == RETRIES + 1  # bounded: exactly retries + 1 tries
        with pytest.raises(ProtocolError):
            driver.odometry()


def test_occasional_corruption_is_absorbed_by_retries(emu: RoboClawEmulator) -> None:
    with make_driver(emu, retries=5) as driver:
        emu.corrupt_probability = 0.3
        for i in range(30):
            driver.send(Twist(0.01 * i, 0.0))
            driver.odometry()
        assert driver.stats["retries"] > 0
        assert emu.target_cps[0] == round(0.29 * COUNTS_PER_M)


def test_garbage_before_a_reply_is_skipped(emu: RoboClawEmulator) -> None:
    with make_driver(emu, accel_mps2=50.0) as driver:
        emu.inject_garbage(b"\x00\x13\x80\x12")
        driver.send(Twist(0.3, 0.0))
        assert emu.target_cps[0] == round(0.3 * COUNTS_PER_M)
        assert wait_for(lambda: emu.speed_cps[0] == emu.target_cps[0], 1.0)
        emu.inject_garbage(b"\xff\x7f")  # an ACK-looking byte before a read's data
        assert driver.odometry().linear_mps == pytest.approx(0.3, abs=0.002)
        assert driver.stats["retries"] == 2


def test_a_line_full_of_garbage_fails_typed_and_bounded(emu: RoboClawEmulator) -> None:
    with make_driver(emu) as driver:
        stop = threading.Event()

        def babble() -> None:
            while not stop.is_set():
                emu.send_garbage(b"\x55\xaa\x00")
                time.sleep(0.002)

        emu.reply_prefix = b"\x00"  # and in front of every reply the controller sends

        noise = threading.Thread(target=babble, daemon=True)
        noise.start()
        try:
            t0 = time.monotonic()
            with pytest.raises(ProtocolError):
                driver.send(Twist(0.1, 0.0))
            with pytest.raises(ProtocolError):
                driver.odometry()
            assert time.monotonic() - t0 < 5.0  # never a hang
        finally:
            stop.set()
            noise.join()


def test_silence_is_a_timeout_after_bounded_retries(emu: RoboClawEmulator) -> None:
    with make_driver(emu) as driver:
        emu.silent = True
        t0 = time.monotonic()
        with pytest.raises(DriverTimeoutError, match=f"{TIMEOUT_MS} ms, 3 attempts"):
            driver.send(Twist(0.1, 0.0))
        # retries + 1 waits of the timeout, plus the 12 ms resync windows; generous margin.
        assert time.monotonic() - t0 < (RETRIES + 1) * TIMEOUT_MS / 1e3 + 1.0
        emu.silent = False
        driver.send(Twist(0.1, 0.0))  # the link recovers without reconnecting


def test_late_replies_within_the_timeout_are_fine_beyond_it_time_out(
    emu: RoboClawEmulator,
) -> None:
    with make_driver(emu, retries=0) as driver:
        emu.reply_delay_s = 0.01
        driver.send(Twist(0.1, 0.0))
        driver.odometry()
        emu.reply_delay_s = 3 * TIMEOUT_MS / 1e3
        with pytest.raises(DriverTimeoutError):
            driver.send(Twist(0.1, 0.0))


@pytest.mark.parametrize("fault", ["silent", "deaf"])
def test_a_base_that_stops_acknowledging_is_stopped_by_its_serial_timeout(
    emu: RoboClawEmulator, fault: str
) -> None:
    with make_driver(emu, accel_mps2=20.0) as driver:
        drive_for(driver, Twist(0.3, 0.0), 0.1)
        assert emu.speed_cps[0] > 0
        setattr(emu, fault, True)
        with pytest.raises(DriverTimeoutError):
            driver.send(Twist(0.3, 0.0))
        # The driver has given up; the controller's own timeout must halt the wheels.
        assert wait_for(lambda: emu.speed_cps == (0.0, 0.0), SERIAL_TIMEOUT_S + 0.5)
        (trip,) = emu.events_of("serial_timeout")
        last = emu.last_valid_packet_s
        assert last is not None
        assert trip.stamp_s - last == pytest.approx(SERIAL_TIMEOUT_S, abs=0.01)
        setattr(emu, fault, False)


def test_a_dead_process_leaves_the_base_stopped_within_the_serial_timeout(
    emu: RoboClawEmulator,
) -> None:
    driver = make_driver(emu, accel_mps2=20.0)
    driver.connect()
    try:
        drive_for(driver, Twist(0.3, 0.2), 0.1)
        t_last = time.monotonic()
        # The process "dies": no disconnect, no stop, nothing more on the line.
        assert wait_for(lambda: emu.speed_cps == (0.0, 0.0), SERIAL_TIMEOUT_S + 0.5)
        stopped = emu.events_of("serial_timeout")[0].stamp_s
        assert stopped - t_last <= SERIAL_TIMEOUT_S + 0.02
        assert [w for w in emu.wheels if w.stamp_s > stopped + 1e-6 and w.m1_cps != 0.0] == []
    finally:
        driver.disconnect()


# ----------------------------------------------------------------- reconnect


def test_reconnect_after_disconnect(emu: RoboClawEmulator) -> None:
    driver = make_driver(emu)
    driver.connect()
    driver.send(Twist(0.2, 0.0))
    driver.disconnect()
    assert emu.target_cps == (0, 0)  # disconnect brakes
    with pytest.raises(NotConnectedError):
        driver.send(Twist(0.2, 0.0))
    driver.connect()
    driver.send(Twist(0.2, 0.0))
    assert emu.target_cps[0] > 0
    driver.disconnect()


def test_unplugged_link_is_typed_and_reconnects_when_back(emu: RoboClawEmulator) -> None:
    driver = make_driver(emu)
    driver.connect()
    driver.send(Twist(0.2, 0.0))
    emu.unplug()
    with pytest.raises(DriverDisconnectedError):
        driver.send(Twist(0.2, 0.0))
    assert not driver.is_connected
    with pytest.raises(DriverDisconnectedError):  # stays a link fault, not a wiring bug
        driver.odometry()
    assert driver.info["state"] == "link lost"
    with pytest.raises(DriverDisconnectedError):
        driver.connect()  # still unplugged
    emu.replug()
    driver.connect()
    driver.send(Twist(0.1, 0.0))
    assert driver.odometry().stamp_s > 0
    driver.disconnect()


def _fails_like_a_vanished_pty(*_args: object) -> None:
    # What pyserial's tcflush raises once a pty's far end is gone: not an OSError.
    raise termios.error(5, "Input/output error")


def test_a_flush_failing_on_a_vanished_device_is_a_disconnect(
    emu: RoboClawEmulator, monkeypatch: pytest.MonkeyPatch
) -> None:
    driver = make_driver(emu)
    driver.connect()
    driver.send(Twist(0.2, 0.0))
    assert driver._port is not None
    monkeypatch.setattr(driver._port, "reset_input_buffer", _fails_like_a_vanished_pty)
    with pytest.raises(DriverDisconnectedError, match="Input/output error"):
        driver.send(Twist(0.2, 0.0))
    assert driver.info["state"] == "link lost"
    monkeypatch.undo()
    driver.connect()  # the device answers again: the same driver carries on
    driver.send(Twist(0.1, 0.0))
    assert emu.target_cps[0] > 0
    driver.disconnect()


@pytest.mark.parametrize("where", ["reset_input_buffer", "_reconfigure_port"])
def test_a_device_vanishing_while_connecting_is_a_disconnect(
    emu: RoboClawEmulator, monkeypatch: pytest.MonkeyPatch, where: str
) -> None:
    driver = make_driver(emu)
    real = getattr(serial.Serial, where)
    calls = {"n": 0}

    def flaky(self: serial.Serial, *args: object, **kwargs: object) -> object:
        calls["n"] += 1
        # the first reconfigure is the open itself; fail the one after (a timeout change)
        if where == "reset_input_buffer" or calls["n"] > 1:
            _fails_like_a_vanished_pty()
        return real(self, *args, **kwargs)

    monkeypatch.setattr(serial.Serial, where, flaky)
    with pytest.raises(DriverDisconnectedError, match="Input/output error"):
        driver.connect()
    assert not driver.is_connected
    monkeypatch.undo()
    driver.connect()
    driver.send(Twist(0.1, 0.0))
    driver.disconnect()


# ---------------------------------------------------------------------- spec


def test_spec_options_and_errors() -> None:
    cfg = RoboClawConfig.from_spec(
        "roboclaw:///dev/ttyACM0?baud=115200&address=0x81&timeout_ms=20&retries=1"
        "&serial_timeout_ms=300&accel_mps2=1.5"
    )
    assert (cfg.port, cfg.baud, cfg.address, cfg.retries) == ("/dev/ttyACM0", 115200, 129, 1)
    assert (cfg.timeout_s, cfg.serial_timeout_s, cfg.accel_mps2) == (0.02, 0.3, 1.5)
    bad = {
        "roboclaw:///dev/ttyACM0?baud=12345": "baud",
        "roboclaw:///dev/ttyACM0?address=127": "address",
        "roboclaw:///dev/ttyACM0?serial_timeout_s=0.25": "multiple of 0.1",
        "roboclaw:///dev/ttyACM0?serial_timeout_s=0": "serial_timeout",
        "roboclaw:///dev/ttyACM0?adress=128": "did you mean 'address'",
        "roboclaw://?baud=38400": "no serial device",
    }
    for spec, message in bad.items():
        with pytest.raises(SpecError, match=message):
            RoboClawConfig.from_spec(spec)


def test_defaults_come_from_the_robot() -> None:
    cfg = RoboClawConfig.from_spec("roboclaw:///dev/ttyACM0", ROBOT)
    em = ROBOT.limits.emergency
    assert cfg.serial_timeout_s == pytest.approx(ROBOT.command_watchdog_s)
    # The controller's ramp never limits the software's emergency profile.
    assert cfg.accel_mps2 == pytest.approx(em.linear.acceleration + em.angular.acceleration * 0.25)


def test_register_makes_the_scheme_openable(emu: RoboClawEmulator, own_registry: None) -> None:
    register()
    register()  # idempotent
    driver = open_base(f"roboclaw://{emu.port}", MonotonicClock(), ROBOT)
    assert isinstance(driver, RoboClawDriver)
