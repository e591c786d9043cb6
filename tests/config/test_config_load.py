"""Configuration: merge order, and every kind of error names file, key, value, rule."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
import yaml
from pydantic import ValidationError

from escort_robot.cli import main
from escort_robot.config_load import ConfigError, config_dir, load_config

VENUES = sorted(p.stem for p in (config_dir() / "venues").glob("*.yaml"))
ROBOTS = sorted(p.stem for p in (config_dir() / "robots").glob("*.yaml"))


def test_shipped_venues_and_robots_exist() -> None:
    assert {"airport", "mall", "hospital"} <= set(VENUES)
    assert ROBOTS, "at least one robot base"


@pytest.mark.parametrize("venue", VENUES)
@pytest.mark.parametrize("robot", ROBOTS)
def test_every_shipped_combination_loads(venue: str, robot: str) -> None:
    cfg = load_config(venue, robot)
    assert cfg.venue.name == venue


def test_venue_overrides_only_what_it_names() -> None:
    base = load_config()
    hospital = load_config("hospital")
    assert hospital.escort.cruise_speed_mps == 0.6
    assert hospital.escort.slowdown.law == "sqrt"
    # untouched keys keep their default
    assert hospital.escort.stop_detection.probability == base.escort.stop_detection.probability
    assert hospital.tracking == base.tracking


def test_most_restrictive_limit_wins() -> None:
    cfg = load_config("hospital")
    eff = cfg.effective_limits()
    assert eff.normal.linear.velocity == min(
        cfg.venue.limits.normal.linear.velocity, cfg.robot.limits.normal.linear.velocity
    )
    assert eff.normal.linear.jerk == 0.6


def test_config_is_frozen() -> None:
    cfg = load_config()
    with pytest.raises(ValidationError, match="frozen"):
        cfg.escort.cruise_speed_mps = 3.0  # type: ignore[misc]


def _write(tmp_path: Path, data: Any, name: str = "venue.yaml") -> Path:
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data))
    return path


# (venue overrides, dotted key blamed, fragment of the problem)
BAD_VENUES: list[tuple[Any, str, str]] = [
    ({"escort": {"cruise_sped_mps": 1.0}}, "escort.cruise_sped_mps", "unknown key"),
    ({"escortt": {}}, "escortt", "unknown key"),
    ({"control": {"rate_hz": "fast"}}, "control.rate_hz", "valid number"),
    ({"control": {"rate_hz": 5}}, "control.rate_hz", "greater than or equal"),
    ({"control": {"rate_hz": 33}}, "control.rate_hz", "whole number of milliseconds"),
    ({"escort": {"follow_gap_m": 4.0, "lag_gap_m": 3.0}}, "escort.lag_gap_m", "must exceed"),
    (
        {"escort": {"min_creep_speed_mps": 0.9, "cruise_speed_mps": 0.5}},
        "escort.min_creep_speed_mps",
        "below",
    ),
    ({"escort": {"cruise_speed_mps": 1.9}}, "escort.cruise_speed_mps", "velocity limit"),
    (
        {"escort": {"follow_gap_m": 1.5, "min_gap_m": 1.3}},
        "escort.min_gap_m",
        "must be below escort.follow_gap_m - slowdown.exit_margin_m (1.2 m)",
    ),
    (
        {"escort": {"cruise_speed_mps": 0.6, "lead_off": {"speed_mps": 0.7}}},
        "escort.lead_off.speed_mps",
        "below escort.cruise_speed_mps",
    ),
    (
        {"escort": {"prompt": {"interval_s": 30.0}, "lost_timeout_s": 20.0}},
        "escort.prompt.interval_s",
        "shorter than",
    ),
    ({"escort": {"prompt": {"max_prompts": 0}}}, "escort.prompt.max_prompts", "greater than"),
    ({"escort": {"prompt": {"max_prompts": True}}}, "escort.prompt.max_prompts", "integer"),
    ({"escort": {"slowdown": {"law": "cubic"}}}, "escort.slowdown.law", "linear"),
    (
        {"escort": {"stop_detection": {"probability": 1.5}}},
        "escort.stop_detection.probability",
        "less than",
    ),
    (
        {
            "venue": {
                "limits": {
                    "emergency": {"linear": {"velocity": 1.2, "acceleration": 0.1, "jerk": 5.0}}
                }
            }
        },
        "venue.limits.emergency.linear.acceleration",
        "at least the normal",
    ),
    (
        {
            "venue": {
                "limits": {
                    "normal": {"linear": {"velocity": -1.0, "acceleration": 0.5, "jerk": 1.0}}
                }
            }
        },
        "venue.limits.normal.linear.velocity",
        "greater than",
    ),
    (
        {"venue": {"limits": {"normal": {"linear": {"velocity": 1.0, "accel": 1.0}}}}},
        "venue.limits.normal.linear.accel",
        "unknown key",
    ),
    ({"control": {"max_perception_age_s": 0.01}}, "control.max_perception_age_s", "two camera"),
    ({"control": {"driver_ack_timeout_s": 0.9}}, "control.driver_ack_timeout_s", "shorter than"),
    ({"operator": {"host": "0.0.0.0"}}, "operator.host", "operator.token"),
    ({"operator": {"token": "short"}}, "operator.token", "16 characters"),
    ({"robot": {"name": "x"}}, "robot", "robot file"),
    ({"tracking": {"action_filter": "kalman"}}, "tracking.action_filter", "hmm"),
    (
        {"escort": {"stop_detection": {"probability": 0.4, "resume_probability": 0.5}}},
        "escort.stop_detection.resume_probability",
        "sum to more than 1",
    ),
    (
        {"escort": {"prompt": {"interval_s": 2.0, "lost_delay_s": 2.5}}},
        "escort.prompt.lost_delay_s",
        "below escort.prompt.interval_s",
    ),
]


@pytest.mark.parametrize(("data", "key", "fragment"), BAD_VENUES, ids=[b[1] for b in BAD_VENUES])
def test_bad_venue_is_rejected_with_file_key_value(
    tmp_path: Path, data: Any, key: str, fragment: str
) -> None:
    path = _write(tmp_path, data)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    matching = [i for i in info.value.issues if i.key == key]
    assert matching, f"no issue for {key}: {info.value}"
    issue = matching[0]
    assert issue.file == str(path)
    assert fragment.lower() in issue.problem.lower()
    assert key in str(info.value) and str(path) in str(info.value)


def test_all_errors_are_reported_together(tmp_path: Path) -> None:
    path = _write(tmp_path, {"escort": {"bogus": 1, "prompt": {"max_prompts": -1}}})
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert {i.key for i in info.value.issues} >= {"escort.bogus", "escort.prompt.max_prompts"}


def test_bad_robot_file_is_blamed(tmp_path: Path) -> None:
    robot = yaml.safe_load((config_dir() / "robots" / f"{ROBOTS[0]}.yaml").read_text())
    robot["command_watchdog_s"] = 0.01
    path = _write(tmp_path, robot, "robot.yaml")
    with pytest.raises(ConfigError) as info:
        load_config(robot=path)
    issue = next(i for i in info.value.issues if i.key == "robot.command_watchdog_s")
    assert issue.file == str(path) and issue.value == 0.01


@pytest.mark.parametrize(
    ("text", "fragment"),
    [("escort: [1,\n", "line 2"), ("- a\n- b\n", "mapping"), ("\x00\x01", "")],
)
def test_unparseable_files(tmp_path: Path, text: str, fragment: str) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert str(path) in str(info.value) and fragment in str(info.value)


def test_yaml_is_parsed_safely(tmp_path: Path) -> None:
    path = _write(tmp_path, "escort: !!python/object/apply:os.system ['echo pwned']\n")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert "not valid YAML" in str(info.value)


def test_missing_file_names_it(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="file not found"):
        load_config(tmp_path / "nope.yaml")


def test_cli_check_prints_merged_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["config", "check", "--venue", "airport", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["venue"]["name"] == "airport"
    assert data["escort"]["cruise_speed_mps"] == 1.1


def test_cli_check_lists_every_error_and_exits_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _write(tmp_path, {"escort": {"follow_gap_m": 9.0, "prompt": {"interval_s": 30.0}}})
    assert main(["config", "check", "--venue", str(path)]) == 2
    err = capsys.readouterr().err
    assert "escort.lag_gap_m" in err and "escort.prompt.interval_s" in err
    assert "Traceback" not in err


def test_cli_check_json_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _write(tmp_path, {"escort": {"bogus": 1}})
    assert main(["config", "check", "--venue", str(path), "--json"]) == 2
    data = json.loads(capsys.readouterr().out)
    assert data["ok"] is False and data["errors"][0]["key"] == "escort.bogus"
