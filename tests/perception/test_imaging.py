"""Shrinking camera frames to the network's input: the fast path keeps the picture."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from escort_robot.perception.imaging import shrink_area


def _scene(h: int, w: int) -> np.ndarray:
    """A frame with edges and texture (a flat one would hide any resampling error)."""
    rng = np.random.default_rng(0)
    image = cv2.GaussianBlur(rng.integers(0, 256, (h, w, 3), dtype=np.uint8), (5, 5), 0)
    cv2.rectangle(image, (w // 3, h // 4), (w // 2, h - 10), (250, 30, 30), -1)
    return image


def test_a_720p_frame_shrinks_to_the_one_step_picture_within_a_grey_level() -> None:
    frame = _scene(720, 1280)
    direct = cv2.resize(frame, (320, 192), interpolation=cv2.INTER_AREA).astype(np.int16)
    fast = shrink_area(frame, 320, 192)
    assert fast.shape == (192, 320, 3) and fast.dtype == np.uint8
    diff = np.abs(fast.astype(np.int16) - direct)
    assert diff.mean() < 1.0
    assert np.percentile(diff, 99) <= 4


def test_a_frame_under_twice_the_input_is_shrunk_as_before_bit_for_bit() -> None:
    """The synthetic world's 640x360 frames (the model's training input) do not change."""
    frame = _scene(360, 640)
    before = cv2.resize(frame, (320, 192), interpolation=cv2.INTER_AREA)
    assert np.array_equal(shrink_area(frame, 320, 192), before)


def test_odd_sizes_and_the_input_size_itself() -> None:
    frame = _scene(721, 1281)
    assert shrink_area(frame, 320, 192).shape == (192, 320, 3)
    small = _scene(192, 320)
    assert shrink_area(small, 320, 192) is small


def test_growing_is_refused_with_both_sizes() -> None:
    with pytest.raises(ValueError, match="320x192 cannot shrink to 640x360"):
        shrink_area(_scene(192, 320), 640, 360)
