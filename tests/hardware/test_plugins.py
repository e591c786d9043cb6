"""Drivers as plug-ins: a separately installed distribution adds a scheme through the
``escort_robot.bases`` / ``escort_robot.cameras`` entry points; the built-ins come the
same way and cannot be taken over."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

from escort_robot.clock import FakeClock
from escort_robot.hardware import SpecError, base_schemes, camera_schemes, open_base, open_camera
from escort_robot.hardware import registry as registry_module
from escort_robot.hardware.bases.mock_base import MockBase

PLUGIN = """
from escort_robot.hardware import FakeCamera, MockBase, MockBaseConfig

def open_toy_base(spec, clock, robot):
    base = MockBase(MockBaseConfig(name="toy:" + spec.path), clock)
    base.opened_by_plugin = True
    return base

def open_toy_camera(spec, clock):
    return FakeCamera(clock)
"""


@pytest.fixture
def toy_distribution(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """An installed distribution 'toy-driver' (a package and its dist-info on sys.path)."""
    (tmp_path / "toy_driver.py").write_text(PLUGIN)
    info = tmp_path / "toy_driver-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: toy-driver\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(
        "[escort_robot.bases]\ntoy = toy_driver:open_toy_base\n"
        "mock = toy_driver:open_toy_base\n\n"
        "[escort_robot.cameras]\ntoy = toy_driver:open_toy_camera\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(registry_module, "_BASES", dict(registry_module._BASES))
    monkeypatch.setattr(registry_module, "_CAMERAS", dict(registry_module._CAMERAS))
    registry_module.reload_plugins()
    yield tmp_path
    registry_module.reload_plugins()


def test_an_installed_plugin_adds_its_schemes(toy_distribution: Path) -> None:
    assert "toy" in base_schemes() and "toy" in camera_schemes()
    clock = FakeClock()
    base = open_base("toy://left", clock)
    assert getattr(base, "opened_by_plugin", False) and base.info["name"] == "toy:left"
    camera = open_camera("toy://", clock)
    with camera:
        assert camera.read().image.shape == (240, 320, 3)


def test_a_plugin_cannot_take_over_a_built_in_scheme(
    toy_distribution: Path, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.WARNING)
    base = open_base("mock://", FakeClock())
    assert isinstance(base, MockBase) and not hasattr(base, "opened_by_plugin")
    assert any("mock:// from toy-driver skipped" in r.getMessage() for r in caplog.records)


def test_the_built_in_drivers_are_registered_as_entry_points() -> None:
    import importlib.metadata

    ours = {
        group: {ep.name for ep in importlib.metadata.entry_points(group=group)}
        for group in (registry_module.BASE_GROUP, registry_module.CAMERA_GROUP)
    }
    assert {"mock", "roboclaw", "ros2"} <= ours["escort_robot.bases"]
    assert {"mock", "v4l2", "file", "folder", "ros2"} <= ours["escort_robot.cameras"]


def test_an_unknown_scheme_still_names_the_known_ones(toy_distribution: Path) -> None:
    with pytest.raises(SpecError, match=r"known: .*toy://"):
        open_base("nosuch://", FakeClock())


def test_ros2_without_its_extra_is_one_line_naming_the_extra(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import sys

    from escort_robot.hardware import HardwareError

    monkeypatch.setattr(registry_module, "_BASES", dict(registry_module._BASES))
    monkeypatch.setitem(
        registry_module._BASES, "ros2", "escort_robot.hardware.ros2.base:open_ros2_base"
    )
    import escort_robot.hardware.ros2 as package

    for name in ("base", "messages"):  # forget them, as in a fresh process
        monkeypatch.delitem(sys.modules, f"{package.__name__}.{name}", raising=False)
        monkeypatch.delattr(package, name, raising=False)
    monkeypatch.setitem(sys.modules, "rosbags", None)  # as if not installed
    monkeypatch.setitem(sys.modules, "rosbags.typesys", None)
    with pytest.raises(HardwareError) as err:
        open_base("ros2://cmd_vel", FakeClock())
    text = str(err.value)
    assert text.startswith("ros2://cmd_vel: the ros2:// base driver")
    assert "pip install 'escort-robot[ros2]'" in text and "\n" not in text
