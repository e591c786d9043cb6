"""`models calibrate-boxes`: a detector's box insets and width measured on a labelled
split, against detectors whose boxes are known (the labels' boxes, moved in)."""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from escort_robot.evaluation.box_calibration import (
    CalibrationMeasureError,
    measure_box_calibration,
)
from escort_robot.types import BoxPx
from escort_robot.world.dataset_format import read_manifest, read_sequence
from escort_robot.world.dataset_writer import render_dataset

EVERY = 1


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("calib") / "ds"
    render_dataset(  # the test split alone: 3 sequences of 40 frames
        root,
        sequences=20,
        seed=4,
        size_wh=(320, 180),
        frames_per_sequence=40,
        progress=False,
        splits=("test",),
    )
    return root


Inset = float | Callable[[float], float]


def fake_detector(root: Path, top: Inset, bottom: Inset, width_factor: float):
    """A detector that reports every labelled person's visible box, its top ``top`` and
    bottom ``bottom`` of their amodal height in from the amodal box's (or that of their
    amodal height over the image's, when callables), its width times ``width_factor``:
    frame by frame in the order the measurement reads them."""
    queue: deque[list[BoxPx]] = deque()
    camera = read_manifest(root).camera
    assert camera is not None
    image_h = camera.height_px

    def inset(value: Inset, t: float) -> float:
        return value(t / image_h) if callable(value) else value

    for name in read_manifest(root).sequences_in("test"):
        for frame in read_sequence(root, name).frames[::EVERY]:
            boxes = []
            for p in frame.to_labels().people:
                if p.box is None or p.full_box is None:
                    continue
                f, b = p.full_box, p.box
                t = f.y2_px - f.y1_px
                y1 = max(b.y1_px, f.y1_px + inset(top, t) * t)
                y2 = min(b.y2_px, f.y2_px - inset(bottom, t) * t)
                half = 0.5 * width_factor * b.width_px
                boxes.append(BoxPx(b.centre_x_px - half, y1, b.centre_x_px + half, y2))
            queue.append(boxes)

    def detect(image: np.ndarray) -> list[BoxPx]:
        return queue.popleft()

    return detect


def test_the_insets_and_width_of_a_detector_are_measured(dataset: Path) -> None:
    ideal = measure_box_calibration(
        dataset, fake_detector(dataset, 0.0, 0.0, 1.0), every=EVERY, min_people=3
    )
    biased = measure_box_calibration(
        dataset, fake_detector(dataset, 0.06, 0.09, 0.8), every=EVERY, min_people=3
    )
    assert ideal.inset_people >= 3 and ideal.width_people >= 3
    assert ideal.calibration.top_inset_fraction == pytest.approx(0.0, abs=0.01)
    assert ideal.calibration.bottom_inset_fraction == pytest.approx(0.0, abs=0.01)
    assert 0.3 < ideal.calibration.width_m < 0.7  # a rendered person, arms in
    cal = biased.calibration
    assert cal.top_inset_fraction == pytest.approx(0.06, abs=0.01)
    assert cal.bottom_inset_fraction == pytest.approx(0.09, abs=0.01)
    assert cal.width_m == pytest.approx(0.8 * ideal.calibration.width_m, rel=0.05)


def test_insets_that_grow_with_the_persons_scale_are_measured_by_height(dataset: Path) -> None:
    """A detector whose box top lies further below the head the nearer (taller in the
    image) the person is: the knots follow it, the bottom stays flat."""
    grows = fake_detector(dataset, lambda scale: 0.1 * scale, 0.02, 1.0)
    knots = measure_box_calibration(dataset, grows, every=EVERY, min_people=3).calibration
    assert len(knots.insets_by_height) >= 2
    heights = [k[0] for k in knots.insets_by_height]
    assert heights == sorted(heights) and heights[-1] - heights[0] > 0.1
    for height, top, bottom in knots.insets_by_height:
        assert top == pytest.approx(0.1 * height, abs=0.01)
        assert bottom == pytest.approx(0.02, abs=0.01)
    flat = fake_detector(dataset, 0.06, 0.09, 1.0)
    for _, top, bottom in measure_box_calibration(
        dataset, flat, every=EVERY, min_people=3
    ).calibration.insets_by_height:
        assert (top, bottom) == pytest.approx((0.06, 0.09), abs=0.01)


def test_too_few_people_is_an_error_not_a_guess(dataset: Path) -> None:
    with pytest.raises(CalibrationMeasureError, match="at least 10000 of each are needed"):
        measure_box_calibration(
            dataset, fake_detector(dataset, 0.0, 0.0, 1.0), every=EVERY, min_people=10000
        )


def test_the_command_refuses_bad_input_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from escort_robot import cli

    args = ["models", "calibrate-boxes", "--data", str(tmp_path / "nothing")]
    assert cli.main([*args, "--every", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--every must be at least 1" in err[0]
    assert cli.main([*args, "--model", str(tmp_path / "no-model")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no such model folder" in err[0]
