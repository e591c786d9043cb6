"""Spec strings: parsing, typed options with range errors, and the scheme registry."""

from __future__ import annotations

import pytest

from escort_robot.clock import Clock, FakeClock
from escort_robot.config import RobotConfig
from escort_robot.hardware import (
    FakeCamera,
    HardwareError,
    MockBase,
    MockBaseConfig,
    MotorDriver,
    Spec,
    SpecError,
    open_base,
    open_camera,
    parse_spec,
    register_base_scheme,
)
from escort_robot.hardware import registry as registry_module

GOOD = [
    ("mock://", "mock", "", {}),
    ("mock://?latency_ms=20&noise=0.01", "mock", "", {"latency_ms": "20", "noise": "0.01"}),
    ("mock://left?seed=1", "mock", "left", {"seed": "1"}),
    (
        "roboclaw:///dev/ttyACM0?baud=38400&address=128",
        "roboclaw",
        "/dev/ttyACM0",
        {"baud": "38400", "address": "128"},
    ),
    (
        "v4l2:///dev/video0?width=1280&height=720&fps=30",
        "v4l2",
        "/dev/video0",
        {"width": "1280", "height": "720", "fps": "30"},
    ),
    ("file://path.mp4?realtime=1", "file", "path.mp4", {"realtime": "1"}),
    ("file://my%20clip.mp4", "file", "my clip.mp4", {}),
    ("folder://dir?fps=30", "folder", "dir", {"fps": "30"}),
    ("rtsp://cam.local:554/stream", "rtsp", "cam.local:554/stream", {}),
    ("  MOCK://?a=x%26y  ", "mock", "", {"a": "x&y"}),
]


@pytest.mark.parametrize(("text", "scheme", "path", "options"), GOOD)
def test_good_specs_parse(text: str, scheme: str, path: str, options: dict[str, str]) -> None:
    spec = parse_spec(text)
    assert (spec.scheme, spec.path, dict(spec.options)) == (scheme, path, options)
    assert spec.raw == text.strip()


BAD = [
    ("", "empty"),
    ("mock", "no scheme"),
    ("/dev/video0", "no scheme"),
    ("://x", "scheme ''"),
    ("1cam://x", "scheme '1cam'"),
    ("mock://?", "no options after"),
    ("mock://?latency_ms", "has no value; write latency_ms=1"),
    ("mock://?a=1&a=2", "given twice"),
    ("mock://?=3", "option name ''"),
    ("mock://?a=1&&b=2", "empty option"),
]


@pytest.mark.parametrize(("text", "problem"), BAD)
def test_bad_specs_say_what_is_wrong(text: str, problem: str) -> None:
    with pytest.raises(SpecError) as info:
        parse_spec(text)
    assert problem in str(info.value)
    assert isinstance(info.value, ValueError)  # CLI code catching ValueError still works


def test_options_are_read_only() -> None:
    spec = parse_spec("mock://?a=1")
    with pytest.raises(TypeError):
        spec.options["a"] = "2"  # type: ignore[index]


def test_typed_getters_convert_and_default() -> None:
    spec = parse_spec("x://?f=2.5&i=0x80&b=Yes&n=-3&s=fast")
    assert spec.get_float("f", 0.0, min=0.0, max=10.0) == 2.5
    assert spec.get_float("missing", 7.0) == 7.0
    assert spec.get_float("missing", None) is None
    assert spec.get_int("i", 0) == 128
    assert spec.get_int("n", 0, min=-5) == -3
    assert spec.get_bool("b", False) is True
    assert spec.get_str("s", "slow", choices=["slow", "fast"]) == "fast"


BAD_VALUES = [
    ("x://?latency_ms=abc", "float", "latency_ms", "'abc'", "a number in [0, 1000]"),
    ("x://?latency_ms=1500", "float", "latency_ms", "'1500'", "a number in [0, 1000]"),
    ("x://?latency_ms=-1", "float", "latency_ms", "'-1'", "a number in [0, 1000]"),
    ("x://?latency_ms=nan", "float", "latency_ms", "'nan'", "a finite number"),
    ("x://?latency_ms=1.5", "int", "latency_ms", "'1.5'", "an integer in [0, 1000]"),
    ("x://?latency_ms=maybe", "bool", "latency_ms", "'maybe'", "1/true/yes/on"),
]


@pytest.mark.parametrize(("text", "kind", "option", "value", "allowed"), BAD_VALUES)
def test_bad_values_name_spec_option_value_and_range(
    text: str, kind: str, option: str, value: str, allowed: str
) -> None:
    spec = parse_spec(text)
    with pytest.raises(SpecError) as info:
        if kind == "float":
            spec.get_float(option, 0.0, min=0.0, max=1000.0)
        elif kind == "int":
            spec.get_int(option, 0, min=0, max=1000)
        else:
            spec.get_bool(option, False)
    message = str(info.value)
    for part in (text, option, value, allowed):
        assert part in message


def test_durations_accept_s_or_ms_but_not_both() -> None:
    assert parse_spec("x://?latency_ms=20").get_duration_s("latency", 0.0) == pytest.approx(0.02)
    assert parse_spec("x://?latency_s=0.3").get_duration_s("latency", 0.0) == pytest.approx(0.3)
    with pytest.raises(SpecError, match=r"latency_ms=.* expected a number in \[0, 500\]"):
        parse_spec("x://?latency_ms=900").get_duration_s("latency", 0.0, min_s=0.0, max_s=0.5)
    with pytest.raises(SpecError, match="not both"):
        parse_spec("x://?latency_ms=20&latency_s=1").get_duration_s("latency", 0.0)


def test_unknown_option_is_an_error_with_a_suggestion() -> None:
    with pytest.raises(SpecError) as info:
        parse_spec("mock://?latncy_ms=20").check_known(["latency_ms", "seed"])
    message = str(info.value)
    assert "'latncy_ms'" in message and "did you mean 'latency_ms'" in message
    assert "known options: latency_ms, seed" in message


def test_mock_base_config_from_spec() -> None:
    cfg = MockBaseConfig.from_spec(
        "mock://?latency_ms=20&noise=0.01&watchdog_ms=500&drop=0.05&silent_after_s=12&seed=1"
    )
    assert cfg.latency_s == pytest.approx(0.02)
    assert cfg.noise_linear_mps == cfg.noise_angular_radps == pytest.approx(0.01)
    assert cfg.watchdog_s == pytest.approx(0.5)
    assert cfg.drop_probability == pytest.approx(0.05)
    assert cfg.silent_after_s == pytest.approx(12.0)
    assert cfg.seed == 1
    assert MockBaseConfig.from_spec("mock://?garbage=true").garbage_probability > 0.0


def test_mock_base_defaults_come_from_the_robot() -> None:
    robot = RobotConfig(command_watchdog_s=0.3)
    cfg = MockBaseConfig.from_spec("mock://", robot)
    assert cfg.watchdog_s == pytest.approx(0.3)
    assert cfg.brake_decel_mps2 == robot.limits.emergency.linear.acceleration
    # the spec still wins over the robot
    assert MockBaseConfig.from_spec("mock://?watchdog_ms=250", robot).watchdog_s == 0.25


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("mock://?drop=1.5", "drop='1.5'"),
        ("mock://?watchdog=1", "unknown option 'watchdog'"),
        ("mock://?drop=0.6&garbage=0.6", "drop_probability + garbage_probability"),
        ("mock://?refuse_until_s=3", "refuse_until_s=3.0: needs refuse_after_s"),
    ],
)
def test_mock_base_bad_specs(text: str, problem: str) -> None:
    with pytest.raises(SpecError) as info:
        MockBaseConfig.from_spec(text)
    assert problem in str(info.value)


def test_registry_opens_mocks_without_connecting() -> None:
    clock = FakeClock()
    base = open_base("mock://?latency_ms=20", clock)
    assert isinstance(base, MockBase) and not base.is_connected
    camera = open_camera("mock://?width=64&height=48&fps=15", clock)
    assert isinstance(camera, FakeCamera) and not camera.is_connected


def test_unknown_scheme_lists_the_known_ones() -> None:
    with pytest.raises(
        SpecError, match=r"unknown base scheme 'odrive'.*known: mock://, roboclaw://"
    ):
        open_base("odrive:///dev/ttyACM0?baud=38400", FakeClock())
    with pytest.raises(
        SpecError, match=r"unknown camera scheme 'ftp'.*known: .*folder://.*v4l2://"
    ):
        open_camera("ftp://host/video", FakeClock())


def test_registered_scheme_gets_the_parsed_spec(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(registry_module, "_BASES", dict(registry_module._BASES))
    seen = []

    def factory(spec: Spec, clock: Clock, robot: RobotConfig | None) -> MotorDriver:
        seen.append(spec)
        return MockBase(MockBaseConfig(name=spec.path), clock)

    register_base_scheme("testbus", factory)
    base = open_base("testbus:///dev/ttyX?baud=9600", FakeClock())
    assert seen[0].path == "/dev/ttyX" and seen[0].get_int("baud", 0) == 9600
    assert base.info["name"] == "/dev/ttyX"
    with pytest.raises(ValueError, match="already registered"):
        register_base_scheme("testbus", factory)
    register_base_scheme("lazy", "escort_robot.hardware.no_such_module:open")
    with pytest.raises(HardwareError, match="cannot be loaded"):
        open_base("lazy://", FakeClock())


def test_an_integer_option_without_its_own_range_stays_within_32_bits() -> None:
    from escort_robot.hardware.spec import INT_OPTION_MAX

    spec = parse_spec("mock://?history_max=100000000000000000000&seed=7")
    assert spec.get_int("seed", 0, min=0) == 7
    with pytest.raises(SpecError, match=r"history_max=.*expected an integer in \[1, 2147483647\]"):
        spec.get_int("history_max", 1, min=1)
    assert parse_spec(f"mock://?n={INT_OPTION_MAX}").get_int("n", 0) == INT_OPTION_MAX
