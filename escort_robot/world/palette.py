"""Indexed drawing: polygons are filled with palette indices into a uint16 buffer.

Drawing indices instead of colours costs one draw call per polygon and gives, for free,
which person (or wall) owns every pixel: labels come from the same pixels as the image.
The palette is turned into colours once per frame (``np.take``).

Coordinates: the project's continuous pixel coordinates (pixel i covers [i, i+1)) are
converted to OpenCV's (pixel centre at integer i) with SHIFT fractional bits, so
polygons are placed to 1/8 pixel.
"""

from __future__ import annotations

import numpy as np

SHIFT = 3
_SCALE = float(1 << SHIFT)
_LIMIT = float(1 << 26)  # keep shifted coordinates far inside int32


def to_draw_coords(uv: np.ndarray) -> np.ndarray:
    """[..., 2] continuous pixel coordinates -> int32 OpenCV coordinates with SHIFT bits."""
    return np.clip(np.rint((uv - 0.5) * _SCALE), -_LIMIT, _LIMIT).astype(np.int32)


class Palette:
    """Colours (BGR floats) appended as drawing goes; index 0 means "nothing drawn"."""

    MAX_ENTRIES = 65535

    def __init__(self) -> None:
        self._chunks: list[np.ndarray] = [np.zeros((1, 3))]
        self._n = 1

    def __len__(self) -> int:
        return self._n

    def add(self, bgr: np.ndarray | tuple[float, float, float]) -> int:
        return self.add_many(np.asarray(bgr, float).reshape(1, 3))

    def add_many(self, bgr: np.ndarray) -> int:
        """Append [k, 3] colours; return the index of the first."""
        first = self._n
        if first + len(bgr) > self.MAX_ENTRIES:
            raise RuntimeError("palette full: too many polygons in one frame")
        self._chunks.append(np.asarray(bgr, float).reshape(-1, 3))
        self._n += len(bgr)
        return first

    def to_array(self) -> np.ndarray:
        """[n, 3] uint8 BGR."""
        return np.clip(np.concatenate(self._chunks, axis=0), 0, 255).astype(np.uint8)
