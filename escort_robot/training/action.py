"""`train action`: the action head on windows of the escortee's person vectors.

As in the paper, the subject is given by the ground truth: each window holds the
escortee's person vector (from their labelled box) in each of the last w frames, masked
where they are not seen, and is labelled with the action of its newest frame (online
detection: the head never sees the future). Cross-entropy, classes sampled evenly so
lagging and stopping (rarer than following) are learned as well.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F

from escort_robot.perception.action_head import ActionHead, ActionHeadSpec, filter_track
from escort_robot.perception.box_features import EGO_SIZE, GEOMETRY_SIZE, PersonFeatureSpec
from escort_robot.perception.checkpoint import (
    CheckpointError,
    config_path_for,
    load_checkpoint,
    read_config,
)
from escort_robot.perception.export import features_from_json, features_to_json
from escort_robot.training.common import Component, DistContext, generator_for, wrap_ddp
from escort_robot.training.features import PersonTable
from escort_robot.training.loop import LoopConfig, Trainer
from escort_robot.training.metrics import action_precision
from escort_robot.types import ACTION_NAMES, N_ACTIONS

log = logging.getLogger(__name__)

ACTION_HEAD_KIND = "action_head"


@dataclass(frozen=True)
class ActionConfig:
    features: tuple[str, ...] = ("tokens", "colour", "geometry")
    # Experimental inputs the run-time pipeline does not compute ("halves", "scene"):
    # an action head trained with them measures what they are worth, but is no model part.
    extras: tuple[str, ...] = ()
    # Where the geometry part comes from: the labels ("truth"), or the trained detector's
    # box matched to the escortee ("detected": what the robot sees; frames it missed are
    # masked, as at run time).
    boxes: str = "truth"
    window: int = 60  # w frames (2 s at 30 fps)
    # (alpha, beta): the head filters the box part of its inputs (ActionHeadSpec); None: raw
    geometry_filter: tuple[float, float] | None = None
    model_size: int = 192
    num_layers: int = 4
    num_heads: int = 4
    mlp_size: int = 384
    dropout: float = 0.1
    batch_size: int = 32
    steps: int = 2000
    lr: float = 5e-4
    weight_decay: float = 0.01
    warmup_steps: int = 100
    seed: int = 0
    eval_every: int = 250
    eval_stride: int = 5  # frames between evaluated windows
    frame_drop: float = 0.1  # training: fraction of seen frames masked at random
    balance_classes: bool = True
    checkpoint_every_s: float = 300.0
    stop_at_step: int = 0  # > 0: stop after this step of the schedule (resumable)

    def feature_spec(self) -> PersonFeatureSpec:
        if self.boxes not in ("truth", "detected"):
            raise ValueError(f"boxes {self.boxes!r}: choose truth or detected")
        if self.geometry_filter is not None and ("geometry" not in self.features or self.extras):
            raise ValueError(
                "geometry_filter needs the geometry feature (and no experimental extras)"
            )
        unknown = set(self.features) - {"tokens", "colour", "geometry", "ego"}
        if unknown or not set(self.features) - {"ego"}:
            raise ValueError(
                f"features {list(self.features)}: choose from tokens, colour, geometry "
                "(at least one), and ego"
            )
        return PersonFeatureSpec(
            use_tokens="tokens" in self.features,
            use_colour="colour" in self.features,
            use_geometry="geometry" in self.features,
            use_ego="ego" in self.features,
        )


@dataclass
class SubjectTracks:
    """The escortee's person vector in every frame of every sequence, padded."""

    vectors: torch.Tensor  # [S, T_max, d] zeros where not seen
    valid: torch.Tensor  # [S, T_max] bool: seen
    actions: torch.Tensor  # [S, T_max] long (-1 past a sequence's end)
    lengths: torch.Tensor  # [S]

    def windows(self, window: int, stride: int = 1) -> torch.Tensor:
        """[N, 2] (sequence, end frame) of every window whose newest frame is labelled.

        A window starting before frame 0 is padded with masked slots, so the first
        frames of a sequence are classified too (the stream's start).
        """
        ends = []
        for s, n in enumerate(self.lengths.tolist()):
            t = torch.arange(0, n, stride)
            ends.append(torch.stack((torch.full_like(t, s), t), dim=1))
        return torch.cat(ends) if ends else torch.zeros(0, 2, dtype=torch.long)

    def gather(self, keys: torch.Tensor, window: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Windows ending at ``keys`` [N, 2] -> (vectors [N, w, d], valid [N, w])."""
        offsets = torch.arange(-window + 1, 1)  # oldest first
        t = keys[:, 1:2] + offsets  # [N, w]
        inside = t >= 0
        s = keys[:, 0:1].expand_as(t)
        tc = t.clamp(min=0)
        return self.vectors[s, tc] * inside[..., None], self.valid[s, tc] & inside

    def labels(self, keys: torch.Tensor) -> torch.Tensor:
        return self.actions[keys[:, 0], keys[:, 1]]


def subject_tracks(
    table: PersonTable,
    spec: PersonFeatureSpec,
    extras: tuple[str, ...] = (),
    detected: bool = False,
) -> SubjectTracks:
    """Per sequence, the escortee's vector each frame (ground-truth identity).

    ``extras`` ("halves", "scene"; see PersonTable.extra_vectors) are appended.
    ``detected``: geometry from the detector's boxes; frames where it missed the escortee
    are masked.
    """
    seqs = torch.unique(table.sequence)
    if seqs.numel() == 0:
        raise ValueError("no frames to build action windows from")
    t_max = int(table.time_index.max()) + 1
    seq_pos = torch.full((int(seqs.max()) + 1,), -1, dtype=torch.long)
    seq_pos[seqs] = torch.arange(seqs.numel())
    s_of_frame = seq_pos[table.sequence]  # [F]
    keep = table.is_escortee & table.seen()
    if detected:
        if table.detected_boxes is None:
            raise ValueError("boxes=detected needs a person table extracted with the detector")
        keep &= torch.isfinite(table.detected_boxes).all(dim=1)
    rows = torch.nonzero(keep).flatten()
    subject = table.vectors(spec, rows, detected=detected)  # [R, d] only the escortee's rows
    if extras:
        subject = torch.cat((subject, table.extra_vectors(extras, rows)), dim=-1)
    d = subject.shape[1]
    vectors = torch.zeros(seqs.numel(), t_max, d)
    valid = torch.zeros(seqs.numel(), t_max, dtype=torch.bool)
    actions = torch.full((seqs.numel(), t_max), -1, dtype=torch.long)
    actions[s_of_frame, table.time_index] = table.action
    f = table.frame[rows]
    vectors[s_of_frame[f], table.time_index[f]] = subject
    valid[s_of_frame[f], table.time_index[f]] = True
    lengths = table.time_index.new_zeros(seqs.numel()).scatter_reduce_(
        0, s_of_frame, table.time_index + 1, "amax"
    )
    return SubjectTracks(vectors=vectors, valid=valid, actions=actions, lengths=lengths)


def action_head_config(
    head: ActionHead, features: PersonFeatureSpec, extras: tuple[str, ...] = ()
) -> dict[str, Any]:
    config = {
        "kind": ACTION_HEAD_KIND,
        "spec": asdict(head.spec),
        "features": features_to_json(features),
    }
    if extras:
        config["extra_features"] = list(extras)  # the pipeline cannot feed these
    return config


def load_action_head(path: Path | str) -> tuple[ActionHead, PersonFeatureSpec]:
    config = read_config(config_path_for(path))
    if config.get("kind") != ACTION_HEAD_KIND:
        raise CheckpointError(path, f"configuration is not an {ACTION_HEAD_KIND}")
    try:
        head = ActionHead(ActionHeadSpec(**config["spec"]))
        features = features_from_json(config["features"], Path(path))
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(path, f"bad action head configuration ({exc})") from exc
    load_checkpoint(path, head)
    return head, features


@torch.no_grad()
def evaluate_action(
    head: ActionHead, tracks: SubjectTracks, window: int, stride: int, batch_size: int = 256
) -> dict[str, Any]:
    """Per-class precision (and recall, confusion) over every ``stride``-th window."""
    head.eval()
    tracks = filtered(tracks, head.spec)
    keys = tracks.windows(window, stride)
    labels = tracks.labels(keys)
    keep = labels >= 0
    keys, labels = keys[keep], labels[keep]
    preds = []
    for i in range(0, keys.shape[0], batch_size):
        v, m = tracks.gather(keys[i : i + batch_size], window)
        preds.append(head(v, m).logits.argmax(-1))
    pred = torch.cat(preds) if preds else torch.zeros(0, dtype=torch.long)
    result = action_precision(pred, labels)
    out: dict[str, Any] = {
        "action_mean_precision": result.mean_precision,
        "action_accuracy": result.accuracy,
        "windows": float(labels.numel()),
    }
    for name, value in result.per_class_precision.items():
        out[f"precision_{name}"] = value
    for name, value in result.per_class_recall.items():
        out[f"recall_{name}"] = value
    out["confusion"] = result.confusion.tolist()
    return out


def filtered(tracks: SubjectTracks, spec: ActionHeadSpec) -> SubjectTracks:
    """The tracks as a head with this spec sees them (its geometry filter, if any)."""
    if spec.geometry_filter is None:
        return tracks
    vectors = torch.stack(
        [filter_track(tracks.vectors[s], tracks.valid[s], spec) for s in range(len(tracks.lengths))]
    )
    return replace(tracks, vectors=vectors)


def geometry_offset(spec: PersonFeatureSpec, input_size: int) -> int:
    """Where the box part starts in a person vector of ``input_size`` (ego comes last)."""
    return input_size - GEOMETRY_SIZE - (EGO_SIZE if spec.use_ego else 0)


class WindowSampler:
    """B windows per step, classes equally likely when balancing; pure in the step."""

    def __init__(self, tracks: SubjectTracks, window: int, balance: bool) -> None:
        keys = tracks.windows(window, 1)
        labels = tracks.labels(keys)
        # A window with no seen frame teaches nothing: leave it out of training.
        _, valid = tracks.gather(keys, window)
        keep = (labels >= 0) & valid.any(1)
        self.keys, self.labels = keys[keep], labels[keep]
        if self.keys.shape[0] == 0:
            raise ValueError("no training windows show the escortee")
        self.by_class = [torch.nonzero(self.labels == c).flatten() for c in range(N_ACTIONS)]
        self.present = [c for c in range(N_ACTIONS) if self.by_class[c].numel()]
        self.balance = balance

    def sample(self, n: int, seed: int, step: int, rank: int) -> torch.Tensor:
        g = generator_for(seed, step, rank, 0xAC7)
        if not self.balance:
            return self.keys[torch.randint(self.keys.shape[0], (n,), generator=g)]
        cls = torch.tensor(self.present)[torch.randint(len(self.present), (n,), generator=g)]
        out = []
        for c in cls.tolist():
            pool = self.by_class[c]
            out.append(pool[int(torch.randint(pool.numel(), (1,), generator=g))])
        return self.keys[torch.stack(out)]


def train_action(
    config: ActionConfig,
    train_table: PersonTable,
    dev_table: PersonTable | None,
    out_dir: Path,
    ctx: DistContext,
    resume: bool = False,
    meta: dict[str, Any] | None = None,
) -> ActionHead:
    spec = config.feature_spec()
    detected = config.boxes == "detected"
    tracks = subject_tracks(train_table, spec, config.extras, detected)
    dev_tracks = (
        subject_tracks(dev_table, spec, config.extras, detected) if dev_table is not None else None
    )
    head_spec = ActionHeadSpec(
        input_size=tracks.vectors.shape[-1],
        model_size=config.model_size,
        window=config.window,
        num_layers=config.num_layers,
        num_heads=config.num_heads,
        mlp_size=config.mlp_size,
        dropout=config.dropout,
        geometry_filter=config.geometry_filter,
        geometry_offset=geometry_offset(spec, tracks.vectors.shape[-1])
        if config.geometry_filter is not None
        else 0,
    )
    tracks = filtered(tracks, head_spec)  # dev tracks: evaluate_action filters them
    sampler = WindowSampler(tracks, config.window, config.balance_classes)
    torch.manual_seed(config.seed)
    head = ActionHead(head_spec).to(ctx.device)
    optimizer = torch.optim.AdamW(head.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    loop_cfg = LoopConfig(
        steps=config.steps,
        lr=config.lr,
        warmup_steps=config.warmup_steps,
        eval_every=config.eval_every,
        checkpoint_every_s=config.checkpoint_every_s,
        stop_at_step=config.stop_at_step,
        best_metric="action_mean_precision",
    )
    info = {
        "task": "action",
        "config": asdict(config),
        "world_size": ctx.world_size,
        "classes": list(ACTION_NAMES),
    }
    trainer = Trainer(
        ctx,
        out_dir,
        [Component("action_head", head, action_head_config(head, spec, config.extras))],
        optimizer,
        loop_cfg,
        {**info, **(meta or {})},
        "action",
    )
    if resume:
        trainer.resume()
    wrapped = wrap_ddp(head, ctx)

    def loss_at(step: int) -> tuple[torch.Tensor, dict[str, float]]:
        keys = sampler.sample(config.batch_size, config.seed, step, ctx.rank)
        v, m = tracks.gather(keys, config.window)
        if config.frame_drop > 0:
            g = generator_for(config.seed, step, ctx.rank, 0xD60)
            m = m & (torch.rand(m.shape, generator=g) >= config.frame_drop)
        logits = wrapped(v.to(ctx.device), m.to(ctx.device)).logits
        loss = F.cross_entropy(logits.float(), tracks.labels(keys).to(ctx.device))
        return loss, {}

    def evaluate(step: int) -> dict[str, float]:
        assert dev_tracks is not None
        result = evaluate_action(head, dev_tracks, config.window, config.eval_stride)
        return {k: v for k, v in result.items() if isinstance(v, float)}

    trainer.run(
        loss_at, evaluate if dev_tracks is not None else None, list(head.parameters()), head
    )
    return head
