"""One source for every parameter: the schema's defaults are defaults.yaml's and the
perception pipeline's, and every perception tuning value is documented and bounded."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import annotated_types
import pytest
import yaml

from escort_robot.config import Config, PerceptionConfig
from escort_robot.config_load import ConfigError, config_dir, load_config
from escort_robot.perception.pipeline import PipelineConfig

# The robot section comes from config/robots/NAME.yaml (a base's kinematics, limits and
# camera mount); defaults.yaml describes no base, so it has no robot section.
NOT_IN_DEFAULTS = {"robot"}


def _differences(schema: dict[str, Any], yml: dict[str, Any], prefix: str = "") -> list[str]:
    out = []
    for key in sorted(set(schema) | set(yml)):
        name = prefix + key
        if key not in yml:
            out.append(f"{name}: in the schema ({schema[key]!r}), not in defaults.yaml")
        elif key not in schema:
            out.append(f"{name}: in defaults.yaml ({yml[key]!r}), not in the schema")
        elif isinstance(schema[key], dict) and isinstance(yml[key], dict):
            out += _differences(schema[key], yml[key], name + ".")
        elif schema[key] != yml[key]:
            out.append(f"{name}: schema default {schema[key]!r}, defaults.yaml {yml[key]!r}")
    return out


def test_defaults_yaml_and_the_schema_agree_key_for_key() -> None:
    yml = yaml.safe_load((config_dir() / "defaults.yaml").read_text())
    schema = {k: v for k, v in Config().model_dump().items() if k not in NOT_IN_DEFAULTS}
    problems = _differences(schema, yml)
    assert not problems, "defaults.yaml and escort_robot/config.py disagree:\n" + "\n".join(
        problems
    )


def test_the_comparison_sees_a_disagreement() -> None:
    # The check above must be able to fail: a changed default, a missing and an extra key.
    schema = {"perception": {"motion_gate": 1.5, "height_gate": 1.8}}
    yml = {"perception": {"motion_gate": 2.0, "typo_gate": 1.0}}
    problems = _differences(schema, yml)
    assert len(problems) == 3
    assert any("perception.motion_gate" in p and "2.0" in p for p in problems)


def test_the_pipeline_defaults_are_the_configuration_s() -> None:
    # window_frames is the one exception: the library checks no window unless asked.
    assert PipelineConfig() == PipelineConfig.from_config(PerceptionConfig(), window_frames=None)
    shipped = load_config().perception
    assert PipelineConfig() == PipelineConfig.from_config(shipped, window_frames=None)
    assert PipelineConfig.from_config(shipped).window_frames == shipped.window_frames


def test_every_perception_value_has_a_description_and_numbers_a_range() -> None:
    for name, field in PerceptionConfig.model_fields.items():
        assert field.description, f"perception.{name} has no description"
        kinds = {type(m) for m in field.metadata}
        if field.annotation in (int, float, int | None, float | None):
            assert kinds & {annotated_types.Ge, annotated_types.Gt}, f"{name}: no lower bound"
            assert kinds & {annotated_types.Le, annotated_types.Lt}, f"{name}: no upper bound"


def test_a_venue_tunes_the_matcher(tmp_path: Path) -> None:
    venue = tmp_path / "venue.yaml"
    values = {"motion_gate": 1.2, "height_gate": 2.5, "track_floor": 0.4, "track_memory_frames": 45}
    venue.write_text(yaml.safe_dump({"perception": values}))
    settings = PipelineConfig.from_config(load_config(venue).perception)
    assert settings.motion_gate == 1.2 and settings.height_gate == 2.5
    assert settings.track_floor == 0.4 and settings.track_memory_frames == 45


@pytest.mark.parametrize(
    ("perception", "key", "fragment"),
    [
        ({"height_gate": 1.0}, "perception.height_gate", "greater than 1"),
        ({"motion_gate": -0.1}, "perception.motion_gate", "greater than or equal to 0"),
        ({"track_floor": 1.5}, "perception.track_floor", "less than or equal to 1"),
        ({"gallery_every_frames": 0}, "perception.gallery_every_frames", "greater than or equal"),
        (
            {"track_min_history": 40, "track_history_frames": 30},
            "perception.track_min_history",
            "at most perception.track_history_frames (30)",
        ),
        (
            {"action_min_valid_frames": 61},
            "perception.action_min_valid_frames",
            "at most perception.window_frames (60)",
        ),
        ({"motion_wieght": 0.5}, "perception.motion_wieght", "unknown key"),
    ],
)
def test_a_bad_matcher_value_is_one_line_naming_file_key_and_rule(
    tmp_path: Path, perception: dict[str, Any], key: str, fragment: str
) -> None:
    venue = tmp_path / "venue.yaml"
    venue.write_text(yaml.safe_dump({"perception": perception}))
    with pytest.raises(ConfigError) as info:
        load_config(venue)
    issue = next((i for i in info.value.issues if i.key == key), None)
    assert issue is not None, f"no issue for {key}: {info.value}"
    assert issue.file == str(venue)
    assert fragment.lower() in issue.problem.lower(), issue.problem
