"""A two-stage pipeline of the kind the paper compares against, for timing only.

detector -> crop every person -> a ReID CNN per crop -> match to the reference -> a
separate recurrent action model. Here: the same YOLOS backbone + dense head as the
detector (so only the second stage differs), a ResNet-50 (He et al. 2016, bottleneck
blocks 3-4-6-3, random weights) on 256x128 crops -- the usual person-ReID input -- and
a GRU run online (one step per frame per track, as miniROAD does at inference), which
is the cheapest way to run it and so flatters the two-stage side of the comparison.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from escort_robot.perception.box_features import sample_boxes
from escort_robot.perception.dense_head import DensePersonHead
from escort_robot.perception.yolos import YolosBackbone, normalise_pixels

CROP_HW = (256, 128)


class _Bottleneck(nn.Module):
    expansion = 4

    def __init__(self, c_in: int, width: int, stride: int) -> None:
        super().__init__()
        c_out = width * self.expansion
        self.conv1 = nn.Conv2d(c_in, width, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(width)
        self.conv2 = nn.Conv2d(width, width, 3, stride=stride, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(width)
        self.conv3 = nn.Conv2d(width, c_out, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(c_out)
        self.down: nn.Module = nn.Identity()
        if stride != 1 or c_in != c_out:
            self.down = nn.Sequential(
                nn.Conv2d(c_in, c_out, 1, stride=stride, bias=False), nn.BatchNorm2d(c_out)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.bn1(self.conv1(x)))
        y = F.relu(self.bn2(self.conv2(y)))
        return F.relu(self.bn3(self.conv3(y)) + self.down(x))


class ResNet50Reid(nn.Module):
    """ResNet-50 trunk + global average pool: [B, 3, 256, 128] -> [B, 2048] embeddings."""

    def __init__(self, layers: tuple[int, ...] = (3, 4, 6, 3)) -> None:
        super().__init__()
        self.stem = nn.Sequential(
            nn.Conv2d(3, 64, 7, stride=2, padding=3, bias=False),
            nn.BatchNorm2d(64),
            nn.ReLU(),
            nn.MaxPool2d(3, stride=2, padding=1),
        )
        blocks: list[nn.Module] = []
        c_in = 64
        for stage, count in enumerate(layers):
            width = 64 * 2**stage
            for i in range(count):
                stride = 2 if i == 0 and stage > 0 else 1
                blocks.append(_Bottleneck(c_in, width, stride))
                c_in = width * _Bottleneck.expansion
        self.blocks = nn.Sequential(*blocks)
        self.out_size = c_in

    def forward(self, crops: torch.Tensor) -> torch.Tensor:
        return self.blocks(self.stem(crops)).mean(dim=(2, 3))


class GruTracks(nn.Module):
    """One GRU step per frame for each track: [T, 2048] -> [T, 3] logits, state kept."""

    def __init__(self, input_size: int = 2048, hidden_size: int = 512, classes: int = 3) -> None:
        super().__init__()
        self.cell = nn.GRUCell(input_size, hidden_size)
        self.classifier = nn.Linear(hidden_size, classes)
        self.state: torch.Tensor | None = None

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        if self.state is None or self.state.shape[0] != features.shape[0]:
            self.state = features.new_zeros(features.shape[0], self.cell.hidden_size)
        self.state = self.cell(features, self.state)
        return self.classifier(self.state)


class TwoStagePipeline:
    """Times one frame of detector + crop CNN + GRU; returns per-stage seconds."""

    def __init__(
        self,
        backbone: YolosBackbone,
        dense_head: DensePersonHead,
        input_size_hw: tuple[int, int],
        precision: str = "fp32",
        timer: Callable[[], float] | None = None,
    ) -> None:
        import time

        self.backbone, self.dense_head = backbone.eval(), dense_head.eval()
        self.input_size_hw = input_size_hw
        self.reid = ResNet50Reid().eval()
        self.gru = GruTracks(self.reid.out_size).eval()
        self.bf16 = precision == "bf16"
        self.timer = timer or time.perf_counter
        self.reference = torch.randn(self.reid.out_size)
        backbone.precompute_position_embeddings(*input_size_hw)

    @torch.no_grad()
    def step(self, image_bgr: np.ndarray, boxes_n: torch.Tensor) -> dict[str, float]:
        """One frame; ``boxes_n`` [K, 4] normalised: the people to crop (fixed, so the
        crop CNN's cost does not depend on what random weights happen to detect)."""
        import cv2

        t0 = self.timer()
        h, w = self.input_size_hw
        small = cv2.resize(image_bgr, (w, h), interpolation=cv2.INTER_AREA)
        rgb = torch.from_numpy(np.ascontiguousarray(small[..., ::-1].transpose(2, 0, 1)))
        pixels = rgb.float().div_(255.0)[None]
        with torch.autocast("cpu", torch.bfloat16, self.bf16):
            out = self.backbone(normalise_pixels(pixels))
            dense = self.dense_head(out.patch_tokens, out.fine_features)
        self.dense_head.decode(dense, self.input_size_hw)
        t1 = self.timer()
        full = torch.from_numpy(np.ascontiguousarray(image_bgr[..., ::-1].transpose(2, 0, 1)))
        frame = normalise_pixels(full.float().div_(255.0)[None])
        index = torch.zeros(boxes_n.shape[0], dtype=torch.long)
        crops = sample_boxes(frame, boxes_n, index, CROP_HW)  # [K, 3, 256, 128]
        with torch.autocast("cpu", torch.bfloat16, self.bf16):
            features = self.reid(crops).float()
        distances = (features - self.reference).norm(dim=-1)
        int(distances.argmin())
        t2 = self.timer()
        with torch.autocast("cpu", torch.bfloat16, self.bf16):
            self.gru(features).float().softmax(-1)
        t3 = self.timer()
        return {"detector_s": t1 - t0, "reid_cnn_s": t2 - t1, "gru_s": t3 - t2, "total_s": t3 - t0}
