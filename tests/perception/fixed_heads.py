"""A tiny network shape and a dense head with people where a test puts them, shared by
the perception and evaluation tests."""

from __future__ import annotations

import torch

from escort_robot.perception.box_features import PersonFeatureSpec
from escort_robot.perception.dense_head import DenseHeadSpec, DenseOutput, DensePersonHead
from escort_robot.perception.yolos_spec import YolosSpec

TINY = YolosSpec(hidden_size=32, num_layers=1, num_heads=2, mlp_size=64, image_size_hw=(64, 96))
FEATURES = PersonFeatureSpec(colour_bins=2, colour_samples_hw=(8, 4), token_samples_hw=(4, 2))
STRIDE_PX = 8  # dense maps of a 16 px patch, upsampled twice


class FixedPeople(DensePersonHead):
    """A dense head whose output is fixed: people at given cells with given boxes (set
    ``cells`` between frames to move them)."""

    def __init__(self, cells: list[tuple[int, int, float]] | None = None) -> None:
        super().__init__(DenseHeadSpec(in_size=TINY.hidden_size, patch_size=TINY.patch_size))
        self.cells = cells if cells is not None else []  # (row, column, half size in cells)

    def forward(self, patch_tokens: torch.Tensor, fine: torch.Tensor | None = None) -> DenseOutput:
        b, gh, gw, _ = patch_tokens.shape
        heat = torch.full((b, 1, 2 * gh, 2 * gw), -10.0)
        ltrb = torch.ones(b, 4, 2 * gh, 2 * gw)
        for r, c, half in self.cells:
            heat[:, 0, r, c] = 10.0
            ltrb[:, :, r, c] = half
        return DenseOutput(heat_logits=heat, ltrb_cells=ltrb, stride_px=STRIDE_PX)
