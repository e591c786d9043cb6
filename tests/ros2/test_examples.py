"""The ROS 2 examples (docs/examples/ros2): the systemd unit's and the launch file's
command lines parse as `escort-robot run` arguments, and their ros2:// specs as the
drivers' and the graph's. (Whether a ROS 2 machine runs them is docs/ros2.md's list of
what only such a machine can verify.)"""

from __future__ import annotations

import re
import shlex
import sys
import types
from pathlib import Path

import pytest

from escort_robot.cli import build_parser
from escort_robot.hardware import parse_spec
from escort_robot.hardware.ros2.base import Ros2BaseConfig
from escort_robot.hardware.ros2.camera import Ros2CameraConfig
from escort_robot.hardware.ros2.transport import LINK_OPTIONS, LinkOptions

EXAMPLES = Path(__file__).resolve().parents[2] / "docs" / "examples" / "ros2"


def check_run_arguments(argv: list[str]) -> None:
    """``argv`` (after ``escort-robot``) is a `run` whose ros2:// specs all parse."""
    args = build_parser().parse_args(argv)
    assert args.command == "run"
    base = Ros2BaseConfig.from_spec(parse_spec(args.base))
    camera = Ros2CameraConfig.from_spec(parse_spec(args.camera))
    graph = parse_spec(args.ros2)
    graph.check_known(LINK_OPTIONS)
    link = LinkOptions.from_spec(graph, node="escort_robot")
    # One graph for all three: the same transport and domain.
    assert {base.link.transport, camera.link.transport, link.transport} == {"zenoh"}
    assert {base.link.domain, camera.link.domain, link.domain} == {0}
    # Into Nav2's chain, not straight to the base (docs/ros2.md, "Beside Nav2").
    assert base.cmd_topic == "cmd_vel_smoothed"


def test_the_systemd_unit_runs_a_valid_escort_robot_command() -> None:
    text = (EXAMPLES / "escort-robot-ros2.service").read_text()
    exec_start = re.search(r"^ExecStart=(.*?[^\\])$", text, re.M | re.S)
    assert exec_start is not None
    line = exec_start.group(1).replace("\\\n", " ").replace("%%", "%")  # systemd's escapes
    shell = shlex.split(line)
    assert shell[:2] == ["/bin/sh", "-c"]
    words = shlex.split(shell[2])
    at = words.index("exec") + 1
    assert words[at].endswith("/escort-robot")
    check_run_arguments(words[at + 1 :])
    assert "--record-ros2" in words


class _Config:
    """launch's LaunchConfiguration: a reference to a declared argument."""

    def __init__(self, name: str) -> None:
        self.name = name


def test_the_launch_file_runs_a_valid_escort_robot_command(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # No ROS 2 here: stand-ins for the three launch classes it uses, recording what it
    # declares, then its command line with every argument at its default.
    declared: dict[str, str] = {}
    fake = {
        "launch": types.ModuleType("launch"),
        "launch.actions": types.ModuleType("launch.actions"),
        "launch.substitutions": types.ModuleType("launch.substitutions"),
    }
    fake["launch"].LaunchDescription = list  # type: ignore[attr-defined]
    fake["launch.actions"].DeclareLaunchArgument = lambda name, default_value: declared.update(  # type: ignore[attr-defined]
        {name: default_value}
    )
    fake["launch.actions"].ExecuteProcess = lambda **kw: kw  # type: ignore[attr-defined]
    fake["launch.substitutions"].LaunchConfiguration = _Config  # type: ignore[attr-defined]
    for name, module in fake.items():
        monkeypatch.setitem(sys.modules, name, module)
    source = (EXAMPLES / "escort_robot.launch.py").read_text()
    namespace: dict[str, object] = {}
    exec(compile(source, "escort_robot.launch.py", "exec"), namespace)
    actions = namespace["generate_launch_description"]()  # type: ignore[operator]
    process = next(a for a in actions if isinstance(a, dict))

    def resolve(item: object) -> str:
        if isinstance(item, _Config):
            return declared[item.name]
        if isinstance(item, list):
            return "".join(resolve(i) for i in item)
        assert isinstance(item, str)
        return item

    argv = [resolve(i) for i in process["cmd"]]
    assert argv[0].endswith("/escort-robot")
    check_run_arguments(argv[1:])
