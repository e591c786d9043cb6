"""`models calibrate-boxes --sim N`: the box calibration of the closed loop's own stream
of perception, escorts drawn as the fuzz draws them (sim/loop_calibration.py)."""

from __future__ import annotations

import numpy as np
import pytest

from escort_robot.sim.loop_calibration import measure_in_closed_loop


def test_the_oracles_boxes_calibrate_to_no_inset_and_a_persons_width() -> None:
    """The oracle reports the labels' boxes (1.5 px of jitter): measured through the
    closed loop, its insets are zero at every scale and its close people's boxes are a
    person wide. A tally that paired boxes with the wrong frame's labels, or the camera's
    pixels with the render's, would read the escortee's motion or a factor of 2."""
    tally = measure_in_closed_loop(1, 101, oracle=True)
    assert tally.enough()
    cal = tally.calibration("test")
    assert abs(cal.top_inset_fraction) < 0.01 and abs(cal.bottom_inset_fraction) < 0.01
    assert len(cal.insets_by_height) >= 3
    heights = [k[0] for k in cal.insets_by_height]
    assert heights[0] < 0.25 and heights[-1] > 0.6  # far and near people both counted
    for _, top, bottom in cal.insets_by_height:
        assert abs(top) < 0.02 and abs(bottom) < 0.02
    assert 0.4 < cal.width_m < 0.6
    assert tally.frames > 1000 and np.isfinite(tally.widths).all()


@pytest.mark.parametrize(
    ("args", "problem"),
    [
        (["--sim", "0"], "--sim 0: must be in [1, 1000]"),
        (["--sim", "2", "--jobs", "0"], "--jobs 0: must be >= 1"),
        (["--sim", "2", "--seed", "-1"], "--seed -1: must be >= 0"),
    ],
)
def test_the_command_refuses_a_bad_draw_in_one_line(
    args: list[str], problem: str, capsys: pytest.CaptureFixture[str]
) -> None:
    from escort_robot import cli

    assert cli.main(["models", "calibrate-boxes", *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and problem in err[0]


def test_the_command_takes_a_dataset_or_the_closed_loop_not_both(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from escort_robot import cli

    with pytest.raises(SystemExit) as both:
        cli.main(["models", "calibrate-boxes", "--data", "x", "--sim", "2"])
    assert both.value.code == 2 and "not allowed with" in capsys.readouterr().err
    with pytest.raises(SystemExit) as neither:
        cli.main(["models", "calibrate-boxes"])
    assert neither.value.code == 2 and "one of the arguments" in capsys.readouterr().err
