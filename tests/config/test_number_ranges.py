"""Every number in the configuration is finite and physical, refused at load otherwise.

The outside probe's cases: .inf sigma (a track never lost), .inf resync, camera
intrinsics .nan/.inf/1e-300/-1e300 (crashed the control loop at the first
observation), encoder counts of 1e29 (a traceback at connect).
"""

from __future__ import annotations

import types
import typing
from pathlib import Path
from typing import Any

import pytest
import yaml
from annotated_types import Ge, Gt, Le, Lt
from pydantic import BaseModel

from escort_robot.config import Config
from escort_robot.config_load import ConfigError, config_dir, load_config

# Fields whose range is checked by a validator against another field, not by bounds.
_CHECKED_BY_VALIDATOR = {
    "robot.camera.fx_px": "field of view across width_px in (10, 179) deg",
    "robot.camera.fy_px": "field of view across height_px in (10, 179) deg",
    "robot.camera.cx_px": "inside [0, width_px]",
    "robot.camera.cy_px": "inside [0, height_px]",
}


def _numeric_fields(model: type[BaseModel], prefix: str = "") -> list[tuple[str, Any]]:
    out = []
    for name, field in model.model_fields.items():
        ann = field.annotation
        args = typing.get_args(ann) if isinstance(ann, types.UnionType) else (ann,)
        for arg in args:
            if isinstance(arg, type) and issubclass(arg, BaseModel):
                out += _numeric_fields(arg, f"{prefix}{name}.")
            elif arg in (int, float):
                out.append((f"{prefix}{name}", field))
    return out


def test_every_number_has_a_lower_and_an_upper_bound() -> None:
    unbounded = []
    for key, field in _numeric_fields(Config):
        kinds = {type(m) for m in field.metadata}
        if key in _CHECKED_BY_VALIDATOR:
            continue
        if not (kinds & {Ge, Gt} and kinds & {Le, Lt}):
            unbounded.append(key)
    assert not unbounded, f"give these a physical range: {unbounded}"


def test_there_are_many_numbers_to_walk() -> None:
    assert len(_numeric_fields(Config)) > 60  # the walk does reach into every section


def _robot_with(tmp_path: Path, section: str, key: str, value: Any) -> Path:
    data = yaml.safe_load((config_dir() / "robots" / "diffbot.yaml").read_text())
    data[section][key] = value
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _problem_for(exc: ConfigError, key: str) -> str:
    hits = [i for i in exc.issues if i.key == key]
    assert hits, [str(i) for i in exc.issues]
    return hits[0].problem


_INF = float("inf")


@pytest.mark.parametrize("value", [float("nan"), _INF, -_INF, 1e-300, -1e300, 1e300, 0.5])
@pytest.mark.parametrize("key", ["fx_px", "fy_px"])
def test_absurd_focal_lengths_are_refused(tmp_path: Path, key: str, value: float) -> None:
    path = _robot_with(tmp_path, "camera", key, value)
    with pytest.raises(ConfigError) as info:
        load_config(robot=path)
    assert _problem_for(info.value, f"robot.camera.{key}")


@pytest.mark.parametrize("value", [float("nan"), _INF, -1e300, 1e300, -1.0, 1281.0])
def test_a_principal_point_outside_the_image_is_refused(tmp_path: Path, value: float) -> None:
    path = _robot_with(tmp_path, "camera", "cx_px", value)
    with pytest.raises(ConfigError) as info:
        load_config(robot=path)
    assert _problem_for(info.value, "robot.camera.cx_px")


def test_plausible_intrinsics_still_load(tmp_path: Path) -> None:
    data = yaml.safe_load((config_dir() / "robots" / "diffbot.yaml").read_text())
    data["camera"].update(fx_px=640.0, fy_px=640.0, cx_px=640.0, cy_px=360.0)
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(data))
    assert load_config(robot=path).robot.camera.fx_px == 640.0


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("encoder_counts_per_rev", 10**29),
        ("encoder_counts_per_rev", 0),
        ("wheel_radius_m", 1e-300),
        ("track_width_m", float("nan")),
    ],
)
def test_absurd_kinematics_are_refused(tmp_path: Path, key: str, value: Any) -> None:
    path = _robot_with(tmp_path, "kinematics", key, value)
    with pytest.raises(ConfigError) as info:
        load_config(robot=path)
    assert _problem_for(info.value, f"robot.kinematics.{key}")


def test_absurd_robot_limits_are_refused(tmp_path: Path) -> None:
    data = yaml.safe_load((config_dir() / "robots" / "diffbot.yaml").read_text())
    data["limits"]["emergency"]["linear"]["jerk"] = 1e300
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError) as info:
        load_config(robot=path)
    assert _problem_for(info.value, "robot.limits.emergency.linear.jerk")


@pytest.mark.parametrize(
    ("section", "key", "value"),
    [
        ("tracking", "max_position_sigma_m", ".inf"),
        ("tracking", "max_position_sigma_m", "1.0e+9"),
        ("control", "odometry_resync_mps", ".inf"),
        ("control", "odometry_resync_mps", ".nan"),
        ("escort", "cruise_speed_mps", ".nan"),
        ("tracking", "accel_noise_mps2", ".nan"),
        ("recording", "flush_interval_s", "-.inf"),
    ],
)
def test_non_finite_and_absurd_venue_numbers_are_refused(
    tmp_path: Path, section: str, key: str, value: str
) -> None:
    path = tmp_path / "venue.yaml"
    path.write_text(f"{section}:\n  {key}: {value}\n")
    with pytest.raises(ConfigError) as info:
        load_config(venue=path)
    issue = next(i for i in info.value.issues if i.key == f"{section}.{key}")
    assert issue.file == str(path)


@pytest.mark.parametrize(
    "key", ["escort.prompt.text", "escort.prompt.lost_text", "escort.terminate.announce_text"]
)
def test_spoken_texts_are_bounded(tmp_path: Path, key: str) -> None:
    section, *rest = key.split(".")
    path = tmp_path / "venue.yaml"
    path.write_text(
        yaml.safe_dump({section: {rest[0]: {rest[1]: "Please follow me. " * 50}}})  # 900 chars
    )
    with pytest.raises(ConfigError) as info:
        load_config(venue=path)
    assert "at most 200 characters" in _problem_for(info.value, key)
