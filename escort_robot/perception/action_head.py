"""Action head: following / lagging / stopping from the subject's last w person vectors.

The paper's head: four transformer layers over the window H [w, d], then attention
pooling

    B = H A          (A a learned [d, 1] vector)       B: [w, 1]
    C = softmax(B)   (over the window)                 C: [w, 1]
    u = H^T C        (a weighted mean of the frames)   u: [d, 1]

then a pooling layer with ReLU and a 3-way classifier (cross-entropy).

Frames without the subject are masked: they are zeroed, hidden from attention as
keys, and get B = -inf so C is exactly 0 on them. A window with no valid frame gives
C = 0, u = 0 and the classifier's bias: a defined output, never NaN.

One addition to the paper: a learned position embedding per window slot. Without it
the transformer and the pooling are both order-blind, and lagging vs following is a
trend over time.

Optionally (``ActionHeadSpec.geometry_filter``) the box part of each pushed vector
(cx, cy, w, h at ``geometry_offset``) first goes through an alpha-beta filter
(constant velocity on the centre and the log size, restarted after a gap of
``GEOMETRY_FILTER_RESTART_FRAMES``): a detector's box of one person scatters by
10-20 % from frame to frame, which reads as steps in range. The filter is part of the
head's definition: training (``filter_track``) and streaming (:class:`ActionStream`)
run the same code.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import torch
from torch import nn

from escort_robot.perception.box_features import GEOMETRY_SIZE
from escort_robot.types import N_ACTIONS

GEOMETRY_FILTER_RESTART_FRAMES = 15  # a longer gap starts the filter afresh


def geometry_filter_values(values: Sequence[float | str]) -> tuple[float, float]:
    """(alpha, beta) of the geometry filter as floats, checked: 0 < alpha <= 1 and
    0 <= beta <= 1 (ValueError naming the values otherwise)."""
    try:
        alpha, beta = (float(v) for v in values)
    except (TypeError, ValueError):
        raise ValueError(f"{list(values)}: need two numbers, alpha and beta") from None
    if not (0.0 < alpha <= 1.0 and 0.0 <= beta <= 1.0):
        raise ValueError(f"{list(values)}: need 0 < alpha <= 1 and 0 <= beta <= 1")
    return alpha, beta


@dataclass(frozen=True)
class ActionHeadSpec:
    input_size: int = 192  # d_person; projected to model_size when they differ
    model_size: int = 192  # d of the paper: transformer width
    window: int = 60  # w: 2 s at 30 fps
    num_layers: int = 4
    num_heads: int = 4
    mlp_size: int = 384
    pool_size: int = 128  # width of the ReLU pooling layer
    num_classes: int = N_ACTIONS  # following, lagging, stopping (types.Action order)
    dropout: float = 0.1
    temporal_positions: bool = True
    # (alpha, beta) of the alpha-beta filter on the box part of each input vector; None:
    # the boxes as detected. geometry_offset: where cx, cy, w, h start in the vector.
    geometry_filter: tuple[float, float] | None = None
    geometry_offset: int = 0

    def __post_init__(self) -> None:
        if self.geometry_filter is not None:
            try:  # JSON gives a list: it becomes the tuple
                values = geometry_filter_values(self.geometry_filter)
            except ValueError as exc:
                raise ValueError(f"ActionHeadSpec.geometry_filter = {exc}") from None
            object.__setattr__(self, "geometry_filter", values)
            if not 0 <= self.geometry_offset <= self.input_size - GEOMETRY_SIZE:
                raise ValueError(
                    f"ActionHeadSpec.geometry_offset = {self.geometry_offset}: the box part "
                    f"must fit in input_size = {self.input_size}"
                )
        for name in (
            "input_size",
            "model_size",
            "window",
            "num_layers",
            "num_heads",
            "mlp_size",
            "pool_size",
            "num_classes",
        ):
            if getattr(self, name) < 1:
                raise ValueError(f"ActionHeadSpec.{name} = {getattr(self, name)}: must be >= 1")
        if self.model_size % self.num_heads:
            raise ValueError(
                f"ActionHeadSpec.model_size = {self.model_size}: must be a multiple of "
                f"num_heads = {self.num_heads}"
            )
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"ActionHeadSpec.dropout = {self.dropout}: must be in [0, 1)")


class ActionHeadOutput(NamedTuple):
    logits: torch.Tensor  # [B, num_classes]
    attention: torch.Tensor  # [B, w] the pooling weights C; 0 on masked frames


class ActionHead(nn.Module):
    def __init__(self, spec: ActionHeadSpec | None = None) -> None:
        super().__init__()
        self.spec = spec = spec or ActionHeadSpec()
        d = spec.model_size
        self.project: nn.Module = (
            nn.Identity() if spec.input_size == d else nn.Linear(spec.input_size, d)
        )
        self.positions = (
            nn.Parameter(torch.zeros(spec.window, d)) if spec.temporal_positions else None
        )
        self.layers = nn.ModuleList(
            nn.TransformerEncoderLayer(
                d, spec.num_heads, spec.mlp_size, spec.dropout, batch_first=True, norm_first=True
            )
            for _ in range(spec.num_layers)
        )
        self.norm = nn.LayerNorm(d)  # pre-norm layers leave the residual stream unnormalised
        self.attention_vector = nn.Parameter(torch.randn(d, 1) * d**-0.5)  # A, [d, 1]
        self.pool = nn.Linear(d, spec.pool_size)
        self.classifier = nn.Linear(spec.pool_size, spec.num_classes)
        if self.positions is not None:
            nn.init.normal_(self.positions, std=0.02)

    def forward(self, vectors: torch.Tensor, valid: torch.Tensor) -> ActionHeadOutput:
        """vectors [B, w, input_size] oldest first; valid [B, w] bool, True = subject seen.

        w may be shorter than spec.window: the slots are the newest w, so the current
        frame always has the same position embedding.
        """
        spec = self.spec
        if vectors.ndim != 3 or vectors.shape[-1] != spec.input_size:
            raise ValueError(
                f"vectors must be [B, w, {spec.input_size}], got {list(vectors.shape)}"
            )
        b, w, _ = vectors.shape
        if valid.shape != (b, w):
            raise ValueError(f"valid must be [{b}, {w}], got {list(valid.shape)}")
        if w > spec.window:
            raise ValueError(f"window of {w} frames is longer than spec.window = {spec.window}")
        valid = valid.to(device=vectors.device, dtype=torch.bool)
        x = torch.where(valid[..., None], vectors, torch.zeros_like(vectors))  # masked -> 0
        h = self.project(x)  # [B, w, d]
        if self.positions is not None:
            h = h + self.positions[spec.window - w :]
        any_valid = valid.any(dim=1)  # [B]
        # An all-masked row would make every attention row -inf (NaN); let it attend
        # freely instead: its result is discarded below by C = 0.
        padding = ~valid & any_valid[:, None]  # [B, w] True = ignore as key
        for layer in self.layers:
            h = layer(h, src_key_padding_mask=padding)
        h = self.norm(h)  # H: [B, w, d]
        scores = (h @ self.attention_vector).squeeze(-1)  # B = H A: [B, w]
        scores = scores.masked_fill(~valid, float("-inf"))
        c = torch.softmax(scores, dim=1)  # C: [B, w]; NaN only on all-masked rows
        c = torch.where(any_valid[:, None], c, torch.zeros_like(c))
        u = torch.einsum("bwd,bw->bd", h, c)  # u = H^T C: [B, d]
        logits = self.classifier(torch.relu(self.pool(u)))
        return ActionHeadOutput(logits=logits, attention=c)


class GeometryFilter:
    """The alpha-beta filter of ``ActionHeadSpec.geometry_filter`` for one subject."""

    def __init__(self, alpha: float, beta: float, offset: int) -> None:
        self.alpha, self.beta, self.offset = alpha, beta, offset
        self.reset()

    @classmethod
    def of(cls, spec: object) -> GeometryFilter | None:
        """The filter a head's spec asks for; None for none (or for a head whose spec has
        no such setting, as the evaluation's GRU baseline)."""
        values = getattr(spec, "geometry_filter", None)
        if values is None:
            return None
        alpha, beta = values
        return cls(float(alpha), float(beta), int(getattr(spec, "geometry_offset", 0)))

    def reset(self) -> None:
        self._state: list[float] | None = None  # cx, cy, log w, log h
        self._velocity = [0.0] * GEOMETRY_SIZE

    def apply(self, vector: torch.Tensor, frames_since_last: int | None) -> torch.Tensor:
        """``vector`` with its box part filtered; ``frames_since_last``: frames since the
        previous vector this filter saw (None: none yet)."""
        k = self.offset
        cx, cy, w, h = (float(v) for v in vector[k : k + GEOMETRY_SIZE])
        z = [cx, cy, math.log(max(w, 1e-6)), math.log(max(h, 1e-6))]
        gap = frames_since_last
        if self._state is None or gap is None or not 1 <= gap <= GEOMETRY_FILTER_RESTART_FRAMES:
            self._state, self._velocity = z, [0.0] * GEOMETRY_SIZE
        else:
            predicted = [x + v * gap for x, v in zip(self._state, self._velocity, strict=True)]
            residual = [a - b for a, b in zip(z, predicted, strict=True)]
            self._state = [p + self.alpha * r for p, r in zip(predicted, residual, strict=True)]
            self._velocity = [
                v + self.beta * r / gap for v, r in zip(self._velocity, residual, strict=True)
            ]
        x = self._state
        out = vector.clone()
        out[k : k + GEOMETRY_SIZE] = torch.tensor(
            (x[0], x[1], math.exp(x[2]), math.exp(x[3])), dtype=vector.dtype
        )
        return out


def filter_track(vectors: torch.Tensor, valid: torch.Tensor, spec: ActionHeadSpec) -> torch.Tensor:
    """One subject's vectors [T, d] (valid [T], one slot per frame) as an
    :class:`ActionStream` of this head would see them."""
    f = GeometryFilter.of(spec)
    if f is None:
        return vectors
    out = vectors.clone()
    last: int | None = None
    for t in torch.nonzero(valid).flatten().tolist():
        out[t] = f.apply(vectors[t], None if last is None else t - last)
        last = t
    return out


class ActionStream:
    """Streaming use for one subject: push one person vector (or None) per frame.

    Keeps a ring buffer of the last ``window`` frames; a frame pushed as None (subject
    not seen) is masked. Returns the class probabilities (types.Action order) once the
    window holds at least ``min_valid_frames`` seen frames, else None.
    """

    def __init__(self, head: ActionHead, min_valid_frames: int | None = None) -> None:
        self.head = head
        self.window = head.spec.window
        self.min_valid_frames = self.window // 2 if min_valid_frames is None else min_valid_frames
        if not 1 <= self.min_valid_frames <= self.window:
            raise ValueError(
                f"min_valid_frames = {self.min_valid_frames}: must be in [1, {self.window}]"
            )
        param = next(head.parameters())
        self._vectors = torch.zeros(
            self.window, head.spec.input_size, device=param.device, dtype=param.dtype
        )
        self._valid = torch.zeros(self.window, dtype=torch.bool, device=param.device)
        self._next = 0  # slot the next frame goes into
        self.frames_pushed = 0
        self.filter = GeometryFilter.of(head.spec)
        self._last_seen: int | None = None  # frames_pushed when the last vector came

    def reset(self) -> None:
        """Forget everything (a new subject, or a re-acquired one after a long gap)."""
        self._vectors.zero_()
        self._valid.zero_()
        self._next = 0
        self.frames_pushed = 0
        self._last_seen = None
        if self.filter is not None:
            self.filter.reset()

    @property
    def num_valid(self) -> int:
        return int(self._valid.sum())

    def window_tensors(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(vectors [w, d], valid [w]), oldest first, newest last."""
        order = (torch.arange(self.window, device=self._valid.device) + self._next) % self.window
        return self._vectors[order], self._valid[order]

    def push(self, vector: torch.Tensor | Sequence[float] | None) -> tuple[float, ...] | None:
        if vector is None:
            self._valid[self._next] = False
        else:
            v = torch.as_tensor(vector, dtype=self._vectors.dtype, device=self._vectors.device)
            if v.shape != (self.head.spec.input_size,):
                raise ValueError(
                    f"person vector must be [{self.head.spec.input_size}], got {list(v.shape)}"
                )
            if not bool(torch.isfinite(v).all()):
                raise ValueError("person vector has non-finite values")
            if self.filter is not None:
                last = self._last_seen
                v = self.filter.apply(v, None if last is None else self.frames_pushed - last)
            self._last_seen = self.frames_pushed
            self._vectors[self._next] = v
            self._valid[self._next] = True
        self._next = (self._next + 1) % self.window
        self.frames_pushed += 1
        if self.num_valid < self.min_valid_frames:
            return None
        vectors, valid = self.window_tensors()
        was_training = self.head.training
        self.head.eval()
        try:
            with torch.no_grad():
                logits = self.head(vectors[None], valid[None]).logits[0]
        finally:
            self.head.train(was_training)
        probs = torch.softmax(logits.double(), dim=0)
        return tuple(float(p) for p in probs)
