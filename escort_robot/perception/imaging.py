"""Shrinking a camera frame to a network's input, fast.

OpenCV's INTER_AREA has a fast path for exact integer factors and a slow general one: a
1280x720 frame straight to 320x192 (factors 4 and 3.75) takes 2-3 ms on one core of the
project's EPYC, halved first (exactly 2x, the fast path) and then shrunk the rest of the
way 0.9 ms, for a mean difference of half a grey level (docs/benchmarks.md, "Real frames
end to end"). A frame less than twice the input in either dimension (the synthetic
world's 640x360 to 320x192) is shrunk in one step, as before: bit for bit the same.
"""

from __future__ import annotations

import cv2
import numpy as np


def shrink_area(image: np.ndarray, width_px: int, height_px: int) -> np.ndarray:
    """``image`` [H, W, C] area-averaged down to [height_px, width_px, C]; a frame at least
    twice as large in both dimensions (and even in both) is halved exactly first, as often
    as that holds. Both sizes must be at most the image's."""
    h, w = image.shape[:2]
    if width_px > w or height_px > h or width_px < 1 or height_px < 1:
        raise ValueError(f"shrink_area: {w}x{h} cannot shrink to {width_px}x{height_px}")
    while h >= 2 * height_px and w >= 2 * width_px and h % 2 == 0 and w % 2 == 0:
        image = cv2.resize(image, (w // 2, h // 2), interpolation=cv2.INTER_AREA)
        h, w = h // 2, w // 2
    if (h, w) == (height_px, width_px):
        return image
    return cv2.resize(image, (width_px, height_px), interpolation=cv2.INTER_AREA)
