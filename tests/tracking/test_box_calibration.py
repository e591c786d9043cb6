"""The detector's box calibration travels with its model folder (issue 29, item 4): the
tracker ranges the shipped network's boxes with the insets measured for it, unless the
configuration sets the tracking.box_* keys itself."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from escort_robot.config import TrackingConfig
from escort_robot.config_load import load_config
from escort_robot.runtime.control_stack import ControlStack
from escort_robot.shipped import shipped_model
from escort_robot.tracking.calibration import (
    CALIBRATION_FILE,
    BoxCalibration,
    BoxCalibrationError,
    box_bias,
    read_box_calibration,
    write_box_calibration,
)
from escort_robot.tracking.geometry import PERSON_WIDTH_M, BoxBias, RearCamera
from escort_robot.tracking.tracker import SubjectTracker
from escort_robot.types import BoxPx, Observation, Odometry, PersonDetection

NETWORK = BoxCalibration(0.07, 0.09, 0.44, "test")
BY_SCALE = BoxCalibration(
    0.07, 0.09, 0.44, "test", ((0.25, -0.03, -0.05), (0.45, 0.02, 0.01), (0.75, 0.08, 0.09))
)
POSE = Odometry(stamp_s=0.0, x_m=0.0, y_m=0.0, yaw_rad=0.0, linear_mps=0.0, angular_radps=0.0)


def _gap_tracked(tracker: SubjectTracker, box: BoxPx) -> float:
    obs = Observation(
        stamp_s=0.0,
        frame_index=1,
        subject=PersonDetection(box=box, score=0.9, reid_distance=0.4),
        people=(),
        action_probs=(0.9, 0.05, 0.05),
    )
    tracker.observe(obs, POSE)
    return tracker.estimate(0.0, POSE).gap_m


@pytest.mark.parametrize("gap_m", [2.5, 3.0, 4.0])
def test_the_models_calibration_ranges_its_boxes_where_the_config_leaves_it_unset(
    gap_m: float,
) -> None:
    """The shipped network's boxes stop short of head and feet: the tracker of a stack
    given the model's calibration ranges them right; the ideal detector's bias (what the
    tracker used before, the configuration's keys being 0) reads them long."""
    cfg = load_config()
    assert cfg.tracking.box_top_inset_fraction is None  # the defaults leave it to the model
    network = RearCamera.from_mount(cfg.robot.camera, NETWORK.bias())
    box = network.clip(network.project_person(-gap_m, 0.0, cfg.tracking.person_height_m, 0.19))
    assert box is not None
    mount, age_s = cfg.robot.camera, cfg.control.max_perception_age_s
    calibrated = SubjectTracker(cfg.tracking, mount, age_s, NETWORK)
    ideal = SubjectTracker(cfg.tracking, mount, age_s)
    assert _gap_tracked(calibrated, box) == pytest.approx(gap_m, abs=0.05)
    assert _gap_tracked(ideal, box) - gap_m > 0.1 * gap_m


def test_the_configuration_wins_key_by_key_over_the_models_calibration() -> None:
    assert box_bias(TrackingConfig()) == BoxBias(0.0, 0.0, PERSON_WIDTH_M)
    assert box_bias(TrackingConfig(), NETWORK) == BoxBias(0.07, 0.09, 0.44)
    set_top = TrackingConfig(box_top_inset_fraction=0.0)
    assert box_bias(set_top, NETWORK) == BoxBias(0.0, 0.09, 0.44)
    set_width = TrackingConfig(box_width_m=0.5)
    assert box_bias(set_width, NETWORK) == BoxBias(0.07, 0.09, 0.5)


def test_the_shipped_model_carries_its_measured_calibration() -> None:
    folder = shipped_model()
    if folder is None:
        pytest.skip("this installation ships no model")
    cal = read_box_calibration(folder)
    assert cal is not None and "calibrate-boxes" in cal.measured_on
    assert len(cal.insets_by_height) >= 3  # measured by scale, from far to near people


def test_a_calibration_round_trips_and_a_folder_without_one_has_none(tmp_path: Path) -> None:
    assert read_box_calibration(tmp_path) is None
    assert read_box_calibration(None) is None
    write_box_calibration(tmp_path, NETWORK)
    assert read_box_calibration(tmp_path) == NETWORK
    write_box_calibration(tmp_path, BY_SCALE)
    assert read_box_calibration(tmp_path) == BY_SCALE


def _file(version: int, **changes: object) -> str:
    """A calibration file's text: 0.07 / 0.09 / 0.44 m at ``version``, with ``changes``."""
    body: dict[str, object] = {
        "format": "escort-robot-box-calibration",
        "format_version": version,
        "top_inset_fraction": 0.07,
        "bottom_inset_fraction": 0.09,
        "width_m": 0.44,
    }
    return json.dumps(body | changes)


def test_a_version_1_file_without_insets_by_height_is_still_read(tmp_path: Path) -> None:
    (tmp_path / CALIBRATION_FILE).write_text(_file(1, measured_on="an older build"))
    cal = read_box_calibration(tmp_path)
    assert cal == BoxCalibration(0.07, 0.09, 0.44, "an older build")
    assert cal.bias().at(0.3) == cal.bias().at(0.9) == (0.07, 0.09)


def test_the_models_insets_by_height_give_way_to_an_inset_the_configuration_sets() -> None:
    assert box_bias(TrackingConfig(), BY_SCALE).by_height == BY_SCALE.insets_by_height
    fixed = box_bias(TrackingConfig(box_bottom_inset_fraction=0.05), BY_SCALE)
    assert fixed.by_height == () and fixed.at(0.9) == (0.07, 0.05)


@pytest.mark.parametrize(
    ("body", "problem"),
    [
        ("{not json", "cannot be read as JSON"),
        (json.dumps({"format": "other"}), "not a box calibration"),
        (
            json.dumps({"format": "escort-robot-box-calibration", "format_version": 9}),
            "format_version 9",
        ),
        (_file(1, top_inset_fraction="0.07"), "top_inset_fraction must be a number"),
        (_file(1, top_inset_fraction=0.5), "box bias fractions must be in [-0.25, 0.4)"),
        (_file(1, widht=1), "unknown keys widht"),
        (
            _file(2, insets_by_height=[[0.3, 0.0, 0.0], [0.5, "x", 0.1]]),
            "insets_by_height[1] must be [height, top, bottom]",
        ),
        (_file(2, insets_by_height=[[0.5, 0.0, 0.0], [0.3, 0.0, 0.0]]), "ascending"),
        (_file(2, insets_by_height={"0.3": [0.0, 0.0]}), "insets_by_height must be a list"),
    ],
)
def test_a_bad_calibration_file_is_one_line_naming_it(
    tmp_path: Path, body: str, problem: str
) -> None:
    (tmp_path / CALIBRATION_FILE).write_text(body)
    with pytest.raises(BoxCalibrationError) as err:
        read_box_calibration(tmp_path)
    text = str(err.value)
    assert str(tmp_path / CALIBRATION_FILE) in text and problem in text
    assert "\n" not in text


def test_the_perception_gate_predicts_the_box_of_the_escortees_learned_height() -> None:
    """predicted_subject_box draws the escortee at their learned height (a tall escortee
    drawn at the assumed 1.7 m would put the gate's box top below their head)."""
    from escort_robot.clock import FakeClock
    from escort_robot.hardware.bases.mock_base import MockBase, MockBaseConfig
    from escort_robot.hardware.prompters.prompter import RecordingPrompter
    from escort_robot.motion import ExternalHeading

    cfg = load_config()
    clock = FakeClock()
    base = MockBase(MockBaseConfig.from_robot(cfg.robot), clock)
    base.connect()
    stack = ControlStack(cfg, base, clock, ExternalHeading(), RecordingPrompter())
    stack.tracker.person_height_m = 1.95  # as learned at acquisition
    stack.reference_captured = True
    cam = stack.tracker.camera
    box = cam.clip(cam.project_person(-3.5, 0.0, 1.95, cfg.tracking.range_offset_m))
    assert box is not None
    obs = Observation(
        stamp_s=0.0,
        frame_index=1,
        subject=PersonDetection(box=box, score=0.9, reid_distance=0.4),
        people=(),
        action_probs=(0.9, 0.05, 0.05),
    )
    stack.submit(obs)
    stack.tick()
    predicted = stack.predicted_subject_box()
    assert predicted is not None
    assert math.isclose(predicted.y1_px, box.y1_px, abs_tol=8.0)
