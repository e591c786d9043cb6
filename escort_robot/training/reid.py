"""`train reid`: the ReID embedding head with the batch-hard triplet loss over P x K crops.

Crops are ground-truth boxes; their person vectors come from the backbone (frozen by
default: computed once, see features.py) and the colour descriptor. Each batch holds P
identities x K crops; half of the identities are people seen together in one frame
(the escortee and the look-alike beside them), so the hardest negatives are in the
batch for batch-hard mining to find.

ReID precision (the paper's metric) on a split: in every sequence the reference is the
escortee's embedding in the first frame that shows them well; in every later frame
the person nearest the reference under the threshold is the subject, none under it
means "absent". A frame is correct when the subject is the escortee, or when "absent"
is said and the escortee is not visible. The threshold is calibrated on dev.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from escort_robot.perception.box_features import PersonFeatureSpec
from escort_robot.perception.checkpoint import (
    CheckpointError,
    config_path_for,
    load_checkpoint,
    read_config,
)
from escort_robot.perception.export import features_from_json, features_to_json
from escort_robot.perception.reid import (
    DEFAULT_THRESHOLD,
    ReidHead,
    ReidHeadSpec,
    batch_hard_triplet_loss,
)
from escort_robot.training.common import Component, DistContext, generator_for, wrap_ddp
from escort_robot.training.features import PersonTable
from escort_robot.training.loop import LoopConfig, Trainer

log = logging.getLogger(__name__)

REID_HEAD_KIND = "reid_head"
ENROL_MIN_VISIBLE = 0.6  # the reference frame shows the escortee at least this much


@dataclass(frozen=True)
class ReidConfig:
    features: tuple[str, ...] = ("tokens", "colour")  # of tokens, colour, geometry
    hidden_size: int = 256
    embedding_size: int = 128
    margin: float = 1.0
    identities_per_batch: int = 16  # P
    crops_per_identity: int = 4  # K
    cooccurring_fraction: float = 0.5  # of the P identities, drawn from one frame
    steps: int = 2000
    lr: float = 1e-3
    weight_decay: float = 1e-4
    warmup_steps: int = 50
    seed: int = 0
    eval_every: int = 250
    checkpoint_every_s: float = 300.0
    stop_at_step: int = 0  # > 0: stop after this step of the schedule (resumable)
    token_weight: float = 1.0
    colour_weight: float = 1.0
    # The stored threshold minimises misses + this x wrong-person frames on dev; 1 is the
    # paper's precision. A robot that follows someone else is worse off than one that
    # briefly sees nobody (its tracker coasts), so a venue may prefer a higher cost.
    wrong_person_cost: float = 1.0

    def feature_spec(self) -> PersonFeatureSpec:
        unknown = set(self.features) - {"tokens", "colour", "geometry"}
        if unknown or not self.features:
            raise ValueError(
                f"features {list(self.features)}: choose from tokens, colour, geometry"
            )
        return PersonFeatureSpec(
            use_tokens="tokens" in self.features,
            use_colour="colour" in self.features,
            use_geometry="geometry" in self.features,
            token_weight=self.token_weight,
            colour_weight=self.colour_weight,
        )


def reid_head_config(
    head: ReidHead, features: PersonFeatureSpec, threshold: float, backbone_hidden: int
) -> dict[str, Any]:
    return {
        "kind": REID_HEAD_KIND,
        "spec": asdict(head.spec),
        "features": features_to_json(features),
        "threshold": float(threshold),
        "backbone_hidden_size": int(backbone_hidden),
    }


def load_reid_head(path: Path | str) -> tuple[ReidHead, PersonFeatureSpec, float]:
    """(head, the person-vector spec it expects, its calibrated L2 threshold)."""
    config = read_config(config_path_for(path))
    if config.get("kind") != REID_HEAD_KIND:
        raise CheckpointError(path, f"configuration is not a {REID_HEAD_KIND}")
    try:
        head = ReidHead(ReidHeadSpec(**config["spec"]))
        features = features_from_json(config["features"], Path(path))
        threshold = float(config.get("threshold", DEFAULT_THRESHOLD))
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(path, f"bad ReID head configuration ({exc})") from exc
    load_checkpoint(path, head)
    return head, features, threshold


# --- P x K sampling ---------------------------------------------------------------------------


class PKSampler:
    """Draws P identities x K rows of a PersonTable; a pure function of the step."""

    def __init__(self, table: PersonTable, p: int, k: int, cooccurring_fraction: float) -> None:
        if p < 2 or k < 2:
            raise ValueError(f"P = {p}, K = {k}: batch-hard mining needs P >= 2 and K >= 2")
        self.p, self.k = p, k
        self.cooccurring = round(p * cooccurring_fraction)
        rows = torch.nonzero(table.seen() & (table.identity >= 0)).flatten()
        ids = table.identity[rows]
        unique, counts = torch.unique(ids, return_counts=True)
        keep = unique[counts >= 2]  # an identity needs a positive pair
        if keep.numel() < p:
            raise ValueError(
                f"only {keep.numel()} identities with two or more crops; P = {p} needs more "
                "(render more sequences or lower --identities-per-batch)"
            )
        self.identities = keep
        mask = torch.isin(ids, keep)
        rows, ids = rows[mask], ids[mask]
        order = torch.argsort(ids, stable=True)
        self.rows, sorted_ids = rows[order], ids[order]
        _, counts = torch.unique_consecutive(sorted_ids, return_counts=True)
        self.starts = torch.cumsum(counts, 0) - counts  # [I] first row of each identity
        self.counts = counts
        self.id_pos = {int(i): n for n, i in enumerate(keep.tolist())}
        # Frames with several eligible people: where hard negatives stand together.
        frames = table.frame[self.rows]
        self.frame_ids: dict[int, list[int]] = {}
        for f, i in zip(frames.tolist(), sorted_ids.tolist(), strict=True):
            group = self.frame_ids.setdefault(f, [])
            if i not in group:
                group.append(i)
        self.crowded = [f for f, group in self.frame_ids.items() if len(group) >= 2]

    def sample(self, seed: int, step: int, rank: int) -> torch.Tensor:
        """[P * K] row indices into the table."""
        g = generator_for(seed, step, rank, 0x9E1D)
        chosen: list[int] = []
        while self.crowded and len(chosen) < self.cooccurring:
            f = self.crowded[int(torch.randint(len(self.crowded), (1,), generator=g))]
            for i in self.frame_ids[f]:
                if i not in chosen and len(chosen) < self.cooccurring:
                    chosen.append(i)
        perm = torch.randperm(len(self.identities), generator=g).tolist()
        for n in perm:
            if len(chosen) >= self.p:
                break
            i = int(self.identities[n])
            if i not in chosen:
                chosen.append(i)
        out = []
        for i in chosen:
            n = self.id_pos[i]
            count = int(self.counts[n])
            if count >= self.k:
                pick = torch.randperm(count, generator=g)[: self.k]
            else:
                pick = torch.randint(count, (self.k,), generator=g)
            out.append(self.rows[self.starts[n] + pick])
        return torch.cat(out)


# --- evaluation -------------------------------------------------------------------------------


@dataclass
class ReidScores:
    """Per evaluated frame, what any threshold's decision needs."""

    nearest_distance: np.ndarray  # [F] L2 of the nearest person (inf: nobody seen)
    nearest_is_escortee: np.ndarray  # [F] bool
    escortee_seen: np.ndarray  # [F] bool
    lookalike_seen: np.ndarray  # [F] bool: a look-alike of the escortee is in view too

    def correct(self, threshold: float) -> np.ndarray:
        said = self.nearest_distance < threshold
        return np.where(self.escortee_seen, said & self.nearest_is_escortee, ~said)

    def precision(self, threshold: float, frames: np.ndarray | None = None) -> float:
        correct = self.correct(threshold)
        if frames is not None:
            correct = correct[frames]
        return float(correct.mean()) if correct.size else float("nan")

    def rank1(self) -> float:
        """Nearest person is the escortee, over frames where they are seen (no threshold)."""
        seen = self.escortee_seen
        return float(self.nearest_is_escortee[seen].mean()) if seen.any() else 0.0

    def wrong_person(self, threshold: float) -> np.ndarray:
        """[F] bool: someone under the threshold who is not the escortee (or the escortee
        is not in view at all)."""
        said = self.nearest_distance < threshold
        return said & ~(self.escortee_seen & self.nearest_is_escortee)

    def _candidates(self) -> np.ndarray:
        finite = self.nearest_distance[np.isfinite(self.nearest_distance)]
        candidates = np.unique(np.concatenate([finite, finite * 1.0001, [DEFAULT_THRESHOLD]]))
        if candidates.size > 2000:
            candidates = np.quantile(finite, np.linspace(0, 1, 2000))
        return candidates

    def best_threshold(self) -> tuple[float, float]:
        """(threshold, precision) maximising precision over the observed distances."""
        if not np.isfinite(self.nearest_distance).any():
            return DEFAULT_THRESHOLD, self.precision(DEFAULT_THRESHOLD)
        candidates = self._candidates()
        values = [self.precision(float(t)) for t in candidates]
        best = int(np.argmax(values))
        return float(candidates[best]), float(values[best])

    def calibrated_threshold(self, wrong_person_cost: float = 1.0) -> float:
        """The threshold minimising errors, a wrong person counting ``wrong_person_cost``
        times a miss (1: the one maximising precision)."""
        if wrong_person_cost <= 0:
            raise ValueError(f"wrong_person_cost = {wrong_person_cost}: must be > 0")
        if not np.isfinite(self.nearest_distance).any():
            return DEFAULT_THRESHOLD
        candidates = self._candidates()
        costs = []
        for t in candidates:
            wrong = self.wrong_person(float(t))
            missed = ~self.correct(float(t)) & ~wrong
            costs.append(float(missed.sum()) + wrong_person_cost * float(wrong.sum()))
        return float(candidates[int(np.argmin(costs))])


def is_lookalike_of(identities: torch.Tensor, escortee: int) -> torch.Tensor:
    """[N] bool: the synthetic world's look-alikes of ``escortee`` (identity.py numbering).

    A real dataset has no such numbers: nobody is flagged and the subset stays empty.
    """
    from escort_robot.world.identity import LOOKALIKE_BASE, LOOKALIKES_PER_IDENTITY

    offset = identities - LOOKALIKE_BASE
    return (offset >= 0) & (
        torch.div(offset, LOOKALIKES_PER_IDENTITY, rounding_mode="floor") == escortee
    )


def reid_scores(embeddings: torch.Tensor, table: PersonTable) -> ReidScores:
    """Enrol per sequence, then score every later frame (see the module docstring).

    ``embeddings`` [M, e] belongs to the rows of ``table``.
    """
    seen = table.seen()
    order = torch.argsort(table.frame, stable=True)
    counts = torch.bincount(table.frame, minlength=table.num_frames)
    starts = (torch.cumsum(counts, 0) - counts).tolist()
    counts_list = counts.tolist()

    def rows_of(f: int) -> torch.Tensor:
        rows = order[starts[f] : starts[f] + counts_list[f]]
        return rows[seen[rows]]

    dist_out: list[float] = []
    esc_out: list[bool] = []
    seen_out: list[bool] = []
    look_out: list[bool] = []
    for s in torch.unique(table.sequence).tolist():
        in_seq = torch.nonzero(table.sequence == s).flatten()
        frames = in_seq[torch.argsort(table.time_index[in_seq])].tolist()
        rows_by_frame = [rows_of(f) for f in frames]
        ref_row = None
        start = 0
        for n, rows in enumerate(rows_by_frame):
            esc = rows[table.is_escortee[rows]]
            if esc.numel() and float(table.visible_fraction[esc[0]]) >= ENROL_MIN_VISIBLE:
                ref_row, start = int(esc[0]), n + 1
                break
        if ref_row is None:
            continue  # never shown well: the robot could not have enrolled them
        reference = embeddings[ref_row]
        escortee_id = int(table.identity[ref_row])
        for rows in rows_by_frame[start:]:
            esc_here = table.is_escortee[rows]
            seen_out.append(bool(esc_here.any()))
            look_out.append(bool(is_lookalike_of(table.identity[rows], escortee_id).any()))
            if rows.numel() == 0:
                dist_out.append(float("inf"))
                esc_out.append(False)
                continue
            d = (embeddings[rows] - reference).norm(dim=-1)
            best = int(d.argmin())
            dist_out.append(float(d[best]))
            esc_out.append(bool(esc_here[best]))
    return ReidScores(
        nearest_distance=np.asarray(dist_out, dtype=np.float64),
        nearest_is_escortee=np.asarray(esc_out, dtype=bool),
        escortee_seen=np.asarray(seen_out, dtype=bool),
        lookalike_seen=np.asarray(look_out, dtype=bool),
    )


@torch.no_grad()
def embed_table(head: ReidHead | None, table: PersonTable, spec: PersonFeatureSpec) -> torch.Tensor:
    """Embeddings of every row; without a head, the person vectors themselves."""
    vectors = table.vectors(spec)
    if head is None:
        return vectors
    head.eval()
    return torch.cat([head(vectors[i : i + 4096]) for i in range(0, vectors.shape[0], 4096)])


def evaluate_reid(
    head: ReidHead | None,
    table: PersonTable,
    spec: PersonFeatureSpec,
    threshold: float | None = None,
    wrong_person_cost: float = 1.0,
) -> dict[str, float]:
    """ReID precision at ``threshold`` (None: the best on this table) and rank-1; the
    threshold calibrated with ``wrong_person_cost`` and its wrong-person rate."""
    scores = reid_scores(embed_table(head, table, spec), table)
    best_t, best_p = scores.best_threshold()
    calibrated = scores.calibrated_threshold(wrong_person_cost)
    look = scores.lookalike_seen
    result = {
        "lookalike_frames": float(look.sum()),
        "precision_lookalike_best": scores.precision(best_t, look) if look.any() else float("nan"),
        "reid_precision_best": best_p,
        "best_threshold": best_t,
        "calibrated_threshold": calibrated,
        "precision_at_calibrated": scores.precision(calibrated),
        "wrong_person_rate_at_calibrated": float(scores.wrong_person(calibrated).mean())
        if scores.escortee_seen.size
        else 0.0,
        "rank1": scores.rank1(),
        "precision_at_1.5": scores.precision(DEFAULT_THRESHOLD),
        "frames": float(scores.escortee_seen.size),
        "escortee_seen_fraction": float(scores.escortee_seen.mean())
        if scores.escortee_seen.size
        else 0.0,
    }
    if threshold is not None:
        result["reid_precision"] = scores.precision(threshold)
        result["threshold"] = threshold
        if look.any():
            result["precision_lookalike"] = scores.precision(threshold, look)
    return result


# --- training ---------------------------------------------------------------------------------


def train_reid(
    config: ReidConfig,
    train_table: PersonTable,
    dev_table: PersonTable | None,
    out_dir: Path,
    ctx: DistContext,
    backbone_hidden: int,
    resume: bool = False,
    meta: dict[str, Any] | None = None,
) -> tuple[ReidHead, float]:
    """Train the head on a frozen backbone's person vectors; returns (head, threshold).

    The threshold is calibrated on dev (``config.wrong_person_cost``; 1: the one that
    maximised precision) -- the paper's 1.5 without dev.
    """
    spec = config.feature_spec()
    vectors = train_table.vectors(spec)
    sampler = PKSampler(
        train_table,
        config.identities_per_batch,
        config.crops_per_identity,
        config.cooccurring_fraction,
    )
    torch.manual_seed(config.seed)
    head = ReidHead(ReidHeadSpec(vectors.shape[1], config.hidden_size, config.embedding_size))
    head.to(ctx.device)
    optimizer = torch.optim.AdamW(head.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    state = {"threshold": DEFAULT_THRESHOLD}

    def components() -> list[Component]:
        cfg = reid_head_config(head, spec, state["threshold"], backbone_hidden)
        return [Component("reid_head", head, cfg)]

    loop_cfg = LoopConfig(
        steps=config.steps,
        lr=config.lr,
        warmup_steps=config.warmup_steps,
        eval_every=config.eval_every,
        checkpoint_every_s=config.checkpoint_every_s,
        stop_at_step=config.stop_at_step,
        best_metric="reid_precision_best",
        grad_clip=0.0,
    )
    info = {"task": "reid", "config": asdict(config), "world_size": ctx.world_size}
    trainer = Trainer(
        ctx, out_dir, components(), optimizer, loop_cfg, {**info, **(meta or {})}, "reid"
    )
    if resume:
        trainer.resume()
    wrapped = wrap_ddp(head, ctx)

    def loss_at(step: int) -> tuple[torch.Tensor, dict[str, float]]:
        rows = sampler.sample(config.seed, step, ctx.rank)
        emb = wrapped(vectors[rows].to(ctx.device))
        loss = batch_hard_triplet_loss(
            emb, train_table.identity[rows].to(ctx.device), config.margin
        )
        return loss, {}

    def evaluate(step: int) -> dict[str, float]:
        assert dev_table is not None
        result = evaluate_reid(head, dev_table, spec, wrong_person_cost=config.wrong_person_cost)
        state["threshold"] = result["calibrated_threshold"]
        # The saved configuration carries the threshold calibrated now.
        trainer.components = components()
        return result

    trainer.run(
        loss_at,
        evaluate if dev_table is not None else None,
        list(head.parameters()),
        head,
    )
    return head, state["threshold"]


def feature_baseline(table: PersonTable, spec: PersonFeatureSpec) -> dict[str, float]:
    """ReID precision of the raw person vectors (no head): what the head must beat."""
    return evaluate_reid(None, table, spec)
