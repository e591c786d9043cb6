"""What `bench runtime` counts as dropped: frames lost while it ran, not before it started."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from escort_robot.runtime import bench_runtime as br


def test_frames_that_went_by_while_perception_loaded_are_not_counted_as_dropped(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    for k in range(30):
        image = np.full((192, 320, 3), 40 + 5 * k, np.uint8)
        cv2.imwrite(str(tmp_path / f"frame{k}.png"), image)

    class SlowToLoad(br.StandInPerception):
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            time.sleep(0.6)  # like a model loading after the camera connected
            super().__init__(*args, **kwargs)

    monkeypatch.setattr(br, "StandInPerception", SlowToLoad)
    result = br.bench_runtime(
        f"folder://{tmp_path}?fps=30&loop=1", duration_s=1.5, perception_cost_s=0.005
    )
    c = result["counters"]
    assert c["frames_skipped_before_start"] >= 12  # ~18 frames go by in 0.6 s at 30 fps
    assert c["frames_dropped_at_camera"] <= 3  # a 5 ms perception keeps up once running
    assert result["frames_dropped_per_s"] < 3.0
    assert result["faults"] == []


def _frames(folder: Path) -> str:
    for k in range(10):
        cv2.imwrite(str(folder / f"frame{k}.png"), np.full((192, 320, 3), 40 + 9 * k, np.uint8))
    return f"folder://{folder}?fps=30&loop=1"


def test_the_venue_given_sets_the_control_rate_benched(tmp_path: Path) -> None:
    venue = tmp_path / "fast.yaml"
    venue.write_text("control:\n  rate_hz: 100\n")
    result = br.bench_runtime(_frames(tmp_path), duration_s=1.0, venue=venue)
    assert result["rate_hz"] == 100.0
    assert 85 <= result["control"]["ticks"] <= 110  # a second at 100 Hz, not 50
    assert result["faults"] == []


def test_a_bad_venue_is_refused_naming_the_key(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from escort_robot.cli import main

    venue = tmp_path / "bad.yaml"
    venue.write_text("control:\n  rate_hz: 33\n")
    spec = _frames(tmp_path)
    code = main(["bench", "runtime", "--camera", spec, "--seconds", "1", "--venue", str(venue)])
    assert code == 2
    err = capsys.readouterr().err
    assert "control.rate_hz" in err and "whole number of milliseconds" in err


def test_the_frame_rate_is_read_from_capture_times_not_the_window() -> None:
    # 600 frames of a 30 fps camera span 599 frame periods: every frame, 30 a second,
    # though a 20 s window counted 599 or 601 of them by where it fell.
    assert br.sustained_rate(600, 599 / 30.0) == pytest.approx(30.0)
    assert br.sustained_rate(599, 599 / 30.0) < 30.0  # one frame lost on the way
    assert br.sustained_rate(1, 0.0) == 0.0 and br.sustained_rate(0, None) == 0.0
    # The goal: every frame of a 30 fps camera (or more), whatever the float rounding.
    assert br.keeps_up(600, 599 / 30.0 + 1e-9, 30.0)
    assert not br.keeps_up(599, 599 / 30.0, 30.0)
    assert br.keeps_up(801, 20.0, 30.0)  # a faster camera, frames dropped, still 40 a second
    assert not br.keeps_up(501, 20.0, 30.0) and not br.keeps_up(1, 0.0, 30.0)


def test_a_perception_that_keeps_up_perceives_every_frame_at_the_camera_rate(
    tmp_path: Path,
) -> None:
    result = br.bench_runtime(_frames(tmp_path), duration_s=1.5, perception_cost_s=0.002)
    # Read from the frames' capture times, the rate is the camera's (never above it),
    # whatever the window: a frame or two lost on a busy machine is ~1 fps here.
    assert 28.0 <= result["frames_processed_per_s"] <= 30.0 + 1e-6
    assert result["frames_perceived_span_s"] == pytest.approx(1.5, abs=0.2)
