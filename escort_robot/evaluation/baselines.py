"""Baselines evaluated in the same harness as EscortE (docs/evaluation.md).

- :class:`HistogramReidentifier`: no network for identity -- joint RGB histograms of the
  whole, upper and lower box (the colour descriptor of the person vectors), nearest to
  the reference under a threshold. On the network's boxes.
- :class:`BoxRuleAction`: no network for actions -- the gap from the box height with a
  pinhole camera and an assumed person height, its rate from a least-squares slope,
  and the paper's labelling rule turned around.
- :class:`GruActionHead`: a miniROAD-style recurrent head (An et al. 2023: frame
  embedding, one GRU, a classifier on every step) on the same person vectors as the
  EscortE action head, with :func:`train_gru_action` to train it in a minute.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from escort_robot.perception.action_head import ActionHeadOutput
from escort_robot.perception.box_features import PersonFeatureSpec, colour_descriptor
from escort_robot.perception.checkpoint import (
    CheckpointError,
    config_path_for,
    load_checkpoint,
    read_config,
    save_checkpoint,
)
from escort_robot.perception.export import features_from_json, features_to_json
from escort_robot.tracking.associator import SubjectChoice, choose_paper
from escort_robot.types import N_ACTIONS, Action, BoxPx

# Hellinger-normalised histograms have unit norm, so distances lie in [0, sqrt(2)].
HISTOGRAM_THRESHOLD = 0.45
GRU_KIND = "gru_action_head"


class HistogramReidentifier:
    """Appearance by colour alone: reference = mean descriptor of the enrolment boxes."""

    def __init__(
        self,
        threshold: float = HISTOGRAM_THRESHOLD,
        bins: int = 4,
        samples_hw: tuple[int, int] = (32, 16),
    ) -> None:
        self.threshold = threshold
        self.bins = bins
        self.samples_hw = samples_hw
        self._enrolled: list[torch.Tensor] = []

    @property
    def enrolled(self) -> bool:
        return bool(self._enrolled)

    def reset(self) -> None:
        self._enrolled.clear()

    def descriptors(self, rgb01: torch.Tensor, boxes_n: torch.Tensor) -> torch.Tensor:
        """[1, 3, h, w] frame, [N, 4] normalised boxes -> [N, 3 * bins^3]."""
        index = torch.zeros(boxes_n.shape[0], dtype=torch.long)
        return colour_descriptor(rgb01, boxes_n, index, self.samples_hw, self.bins)

    def enrol(self, rgb01: torch.Tensor, box_n: torch.Tensor) -> None:
        self._enrolled.append(self.descriptors(rgb01, box_n.reshape(1, 4))[0])

    def distances(self, rgb01: torch.Tensor, boxes_n: torch.Tensor) -> torch.Tensor:
        if not self._enrolled:
            raise RuntimeError("HistogramReidentifier: enrol before matching")
        if boxes_n.shape[0] == 0:
            return torch.zeros(0)
        reference = torch.stack(self._enrolled).mean(0)
        return (self.descriptors(rgb01, boxes_n) - reference).norm(dim=-1)

    def choose(self, rgb01: torch.Tensor, boxes_n: torch.Tensor) -> SubjectChoice:
        return choose_paper(self.distances(rgb01, boxes_n), self.threshold)


class BoxRuleAction:
    """following / lagging / stopping from the subject's box alone.

    gap_m = fy_px * person_height_m / box height (pinhole, upright person); its rate is
    the least-squares slope over the last ``rate_window`` seen frames. Rule:
    gap <= follow_gap_m: following; else rate >= stop_rate_mps (the robot pulls away
    from someone standing still): stopping; else lagging. Given the robot's own speed
    (odometry, as the EscortE head with the ego input gets it), the escortee's speed is
    robot speed - rate, and the rule is the labels' own: under ``still_mps`` stopping,
    else lagging beyond follow_gap_m, else following.
    """

    def __init__(
        self,
        fy_px: float,
        fps: float = 30.0,
        person_height_m: float = 1.7,
        follow_gap_m: float = 2.0,
        stop_rate_mps: float = 0.6,
        rate_window: int = 30,
        still_mps: float = 0.3,
    ) -> None:
        if fy_px <= 0 or fps <= 0 or rate_window < 2:
            raise ValueError("fy_px and fps must be > 0 and rate_window >= 2")
        self.fy_px = fy_px
        self.fps = fps
        self.person_height_m = person_height_m
        self.follow_gap_m = follow_gap_m
        self.stop_rate_mps = stop_rate_mps
        self.still_mps = still_mps
        self._history: deque[tuple[int, float]] = deque(maxlen=rate_window)
        self._frame = 0

    def reset(self) -> None:
        self._history.clear()
        self._frame = 0

    def gap_m(self, box: BoxPx) -> float:
        return self.fy_px * self.person_height_m / max(box.height_px, 1.0)

    def push(
        self, box: BoxPx | None, ego_speed_mps: float | None = None
    ) -> tuple[float, float, float] | None:
        """One frame's subject box (None: not seen) -> one-hot probabilities or None."""
        self._frame += 1
        if box is None:
            return None
        gap = self.gap_m(box)
        self._history.append((self._frame, gap))
        if len(self._history) < 2:
            rate = 0.0
        else:
            t = np.array([f for f, _ in self._history], dtype=np.float64) / self.fps
            g = np.array([v for _, v in self._history])
            rate = float(np.polyfit(t, g, 1)[0])
        if ego_speed_mps is not None:
            if ego_speed_mps - rate < self.still_mps:
                action = Action.STOPPING
            elif gap > self.follow_gap_m:
                action = Action.LAGGING
            else:
                action = Action.FOLLOWING
        elif gap <= self.follow_gap_m:
            action = Action.FOLLOWING
        elif rate >= self.stop_rate_mps:
            action = Action.STOPPING
        else:
            action = Action.LAGGING
        probs = [0.0] * N_ACTIONS
        probs[int(action)] = 1.0
        return (probs[0], probs[1], probs[2])


@dataclass(frozen=True)
class GruActionSpec:
    input_size: int  # d_person, as the EscortE action head
    embed_size: int = 128
    hidden_size: int = 128
    window: int = 60  # frames given per decision (2 s at 30 fps)
    num_classes: int = N_ACTIONS
    dropout: float = 0.1


class GruActionHead(nn.Module):
    """Frame embedding (Linear-LayerNorm-ReLU on [vector, seen flag]) -> GRU -> classifier.

    Takes the same (vectors [B, w, d], valid [B, w]) as ActionHead, so ActionStream runs
    it; the window's decision is the last step's output (online: no future frames).
    """

    def __init__(self, spec: GruActionSpec) -> None:
        super().__init__()
        self.spec = spec
        self.embed = nn.Sequential(
            nn.Linear(spec.input_size + 1, spec.embed_size),
            nn.LayerNorm(spec.embed_size),
            nn.ReLU(),
            nn.Dropout(spec.dropout),
        )
        self.gru = nn.GRU(spec.embed_size, spec.hidden_size, batch_first=True)
        self.classifier = nn.Linear(spec.hidden_size, spec.num_classes)

    def step_logits(self, vectors: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """[B, w, d], [B, w] -> [B, w, C]: every step's prediction."""
        seen = valid.to(vectors.dtype)[..., None]  # [B, w, 1]
        x = torch.cat((vectors * seen, seen), dim=-1)
        h, _ = self.gru(self.embed(x))  # [B, w, hidden]
        return self.classifier(h)

    def forward(self, vectors: torch.Tensor, valid: torch.Tensor) -> ActionHeadOutput:
        logits = self.step_logits(vectors, valid)[:, -1]
        attention = torch.zeros(valid.shape, dtype=vectors.dtype)
        attention[:, -1] = 1.0  # the decision reads the last step
        return ActionHeadOutput(logits=logits, attention=attention)


@dataclass(frozen=True)
class GruTrainConfig:
    steps: int = 400
    batch_size: int = 32
    lr: float = 2e-3
    weight_decay: float = 1e-4
    frame_drop: float = 0.1  # fraction of seen frames masked at random
    seed: int = 0


def train_gru_action(tracks: Any, spec: GruActionSpec, config: GruTrainConfig) -> GruActionHead:
    """Cross-entropy on every step of windows of the escortee's vectors (ground-truth
    identity, classes drawn evenly: as the EscortE head is trained).

    ``tracks`` is ``escort_robot.training.action.SubjectTracks``.
    """
    from escort_robot.training.action import WindowSampler
    from escort_robot.training.common import generator_for

    torch.manual_seed(config.seed)
    head = GruActionHead(spec)
    sampler = WindowSampler(tracks, spec.window, balance=True)
    optimizer = torch.optim.AdamW(head.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    offsets = torch.arange(-spec.window + 1, 1)
    head.train()
    for step in range(config.steps):
        keys = sampler.sample(config.batch_size, config.seed, step, 0)
        vectors, valid = tracks.gather(keys, spec.window)
        if config.frame_drop > 0:
            g = generator_for(config.seed, step, 0, 0x6A0)
            valid = valid & (torch.rand(valid.shape, generator=g) >= config.frame_drop)
        t = keys[:, 1:2] + offsets  # [B, w] frame of every step
        labels = tracks.actions[keys[:, 0:1].expand_as(t), t.clamp(min=0)]
        labels = torch.where(t >= 0, labels, torch.full_like(labels, -1))
        logits = head.step_logits(vectors, valid)
        loss = F.cross_entropy(logits.flatten(0, 1), labels.flatten(), ignore_index=-1)
        lr = config.lr * 0.5 * (1 + math.cos(math.pi * step / max(1, config.steps)))
        for group in optimizer.param_groups:
            group["lr"] = lr
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(head.parameters(), 1.0)
        optimizer.step()
    return head.eval()


def save_gru_action(path: Path | str, head: GruActionHead, features: PersonFeatureSpec) -> None:
    config = {"kind": GRU_KIND, "spec": asdict(head.spec), "features": features_to_json(features)}
    save_checkpoint(path, head, config)


def load_gru_action(path: Path | str) -> tuple[GruActionHead, PersonFeatureSpec]:
    p = Path(path)
    config = read_config(config_path_for(p))
    if config.get("kind") != GRU_KIND:
        raise CheckpointError(p, f"configuration is not a {GRU_KIND}")
    try:
        head = GruActionHead(GruActionSpec(**config["spec"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(p, f"bad GRU spec ({exc})") from exc
    load_checkpoint(p, head)
    return head.eval(), features_from_json(config.get("features", {}), p)
