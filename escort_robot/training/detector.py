"""`train detector`: the backbone and the dense person head (and, optionally, YOLOS's
detection tokens with the Hungarian set loss, for published weights).

Loss per batch:

    dense:  focal heatmap (weight 1) + GIoU of the boxes (weight 5)      (dense_head.py)
    tokens: class 1, L1 5, GIoU 2 after Hungarian matching, no-object 0.1 (losses.py)

Trained from scratch only the dense path learns here (DESIGN.md); the token path is
for fine-tuning from a Hugging Face YOLOS folder given with ``init``.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import torch
from torch import nn

from escort_robot.perception.box_ops import cxcywh_to_xyxy, pairwise_iou, xyxy_to_cxcywh
from escort_robot.perception.checkpoint import (
    CheckpointError,
    config_path_for,
    load_checkpoint,
    read_config,
    save_checkpoint,
)
from escort_robot.perception.dense_head import (
    DenseHeadSpec,
    DenseOutput,
    DensePersonHead,
    dense_loss,
    encode_targets,
)
from escort_robot.perception.losses import DetectionTarget, set_loss
from escort_robot.perception.yolos import YolosBackbone, YolosOutput, normalise_pixels
from escort_robot.perception.yolos_spec import YolosSpec
from escort_robot.training.common import (
    Component,
    DistContext,
    autocast,
    batch_indices,
    generator_for,
    resolve_precision,
    wrap_ddp,
)
from escort_robot.training.data import (
    FrameBatch,
    FrameDataset,
    augment,
    frames_for_step,
    load_batch,
    random_zoom,
)
from escort_robot.training.loop import LoopConfig, Trainer
from escort_robot.training.metrics import ImageDetections, ImageTruth, average_precision

log = logging.getLogger(__name__)

DENSE_HEAD_KIND = "dense_person_head"
# AP50 "near": people shorter than this fraction of the image are ignored too -- the
# crowd within ~10 m (default camera), where the escortee and anyone taken for them walk.
NEAR_HEIGHT_FRACTION = 0.15
_NO_DECAY_NAMES = ("position_embeddings", "cls_token", "detection_tokens")


@dataclass(frozen=True)
class DetectorConfig:
    """Everything one detector run depends on (written to run.json)."""

    size_hw: tuple[int, int] = (192, 320)  # model input, pixels (frames are resized)
    hidden_size: int = 192
    num_layers: int = 6
    num_heads: int = 3
    mlp_size: int = 768
    patch_size: int = 16
    det_tokens: int = 0  # YOLOS detection tokens trained with the set loss (0: none)
    head_channels: int = 64
    stem_width: int = 0  # YolosSpec.conv_stem_width (0: the patch projection alone)
    batch_size: int = 8  # frames per rank per step
    steps: int = 2000
    lr: float = 1e-3
    weight_decay: float = 0.05
    warmup_steps: int = 100
    grad_clip: float = 1.0
    precision: str = "auto"  # auto | bf16 | fp32 (autocast; weights stay fp32)
    seed: int = 0
    eval_every: int = 200
    eval_frames: int = 300  # dev frames per evaluation, evenly spaced over the split
    checkpoint_every_s: float = 300.0
    stop_at_step: int = 0  # > 0: stop after this step of the schedule (resumable)
    augment: float = 1.0  # 0 disables flips and lighting jitter
    zoom: float = 0.0  # scale jitter: frames zoomed by 1/(1+zoom) .. 1+zoom (0: none)
    dense_weight: float = 1.0
    set_weight: float = 1.0
    init: str = ""  # our checkpoint (file or folder) or a Hugging Face YOLOS folder
    keep_layers: int = 0  # > 0 with init: keep the init's first N encoder layers (0: all)
    # Train the dense head alone on the init's backbone, left exactly as it was: the
    # patch tokens the ReID head was trained on stay the same, so a venue detector can
    # ship with the init's ReID and action heads unchanged (docs/venue-adaptation.md).
    freeze_backbone: bool = False

    def backbone_spec(self) -> YolosSpec:
        return YolosSpec(
            hidden_size=self.hidden_size,
            num_layers=self.num_layers,
            num_heads=self.num_heads,
            mlp_size=self.mlp_size,
            patch_size=self.patch_size,
            num_detection_tokens=self.det_tokens,
            image_size_hw=self.size_hw,
            conv_stem_width=self.stem_width,
        )


class PersonDetector(nn.Module):
    """Backbone + dense person head: one forward gives both detection paths' outputs."""

    def __init__(self, backbone: YolosBackbone, head: DensePersonHead) -> None:
        super().__init__()
        if head.spec.in_size != backbone.spec.hidden_size:
            raise ValueError(
                f"dense head in_size {head.spec.in_size} != backbone hidden_size "
                f"{backbone.spec.hidden_size}"
            )
        self.backbone = backbone
        self.head = head

    def train(self, mode: bool = True) -> PersonDetector:
        super().train(mode)
        if not any(p.requires_grad for p in self.backbone.parameters()):
            self.backbone.eval()  # a frozen backbone (freeze_backbone) stays as it was
        return self

    def forward(self, images_rgb01: torch.Tensor) -> tuple[YolosOutput, DenseOutput]:
        out = self.backbone(normalise_pixels(images_rgb01))
        return out, self.head(out.patch_tokens, out.fine_features)

    def components(self) -> list[Component]:
        return [
            Component(
                "backbone",
                self.backbone,
                {"kind": "yolos_backbone", "spec": self.backbone.spec.to_dict()},
            ),
            Component("dense_head", self.head, dense_head_config(self.head.spec)),
        ]


def dense_head_config(spec: DenseHeadSpec) -> dict[str, Any]:
    return {"kind": DENSE_HEAD_KIND, "spec": asdict(spec)}


def save_dense_head(path: Path | str, head: DensePersonHead) -> None:
    save_checkpoint(path, head, dense_head_config(head.spec))


def load_dense_head(path: Path | str) -> DensePersonHead:
    """Read a dense head written by training (``dense_head.safetensors`` + JSON)."""
    config = read_config(config_path_for(path))
    if config.get("kind") != DENSE_HEAD_KIND or not isinstance(config.get("spec"), dict):
        raise CheckpointError(path, f"configuration is not a {DENSE_HEAD_KIND}")
    try:
        spec = DenseHeadSpec(**config["spec"])
    except (TypeError, ValueError) as exc:
        raise CheckpointError(path, f"bad dense head spec ({exc})") from exc
    head = DensePersonHead(spec)
    load_checkpoint(path, head)
    return head


def load_detector(folder: Path | str) -> PersonDetector:
    """A trained detector from a folder holding backbone.* and dense_head.* (best/, last/)."""
    root = Path(folder)
    backbone = YolosBackbone.load(root / "backbone.safetensors")
    return PersonDetector(backbone, load_dense_head(root / "dense_head.safetensors"))


def build_detector(config: DetectorConfig) -> PersonDetector:
    """A fresh detector, or one initialised from ``config.init``."""
    init = Path(config.init) if config.init else None
    if init is None:
        backbone = YolosBackbone.from_config(config.backbone_spec(), seed=config.seed)
    elif init.is_dir() and (init / "config.json").is_file():
        backbone = YolosBackbone.from_pretrained(init)  # Hugging Face layout
    elif init.is_dir() and (init / "backbone.safetensors").is_file():
        backbone = YolosBackbone.load(init / "backbone.safetensors")
    elif init.is_file():
        backbone = YolosBackbone.load(init)
    else:
        raise CheckpointError(
            init, "not a Hugging Face YOLOS folder, a training folder or a backbone checkpoint"
        )
    init_layers = backbone.spec.num_layers
    if init is not None and config.keep_layers:
        if config.keep_layers > backbone.spec.num_layers:
            raise CheckpointError(
                init,
                f"has {backbone.spec.num_layers} encoder layers, the run asks for "
                f"{config.keep_layers} (--depth may only keep fewer)",
            )
        backbone = backbone.with_depth(config.keep_layers)
    stem = backbone.spec.conv_stem_width
    frozen_changed = backbone.spec.num_layers != init_layers or (
        bool(config.stem_width) and stem != config.stem_width
    )
    if config.stem_width and stem != config.stem_width:
        if stem:
            raise CheckpointError(
                init or "", f"has a stem of width {stem}, the run asks for {config.stem_width}"
            )
        backbone = backbone.with_conv_stem(config.stem_width, seed=config.seed)
    torch.manual_seed(config.seed)
    head_spec = DenseHeadSpec(
        in_size=backbone.spec.hidden_size,
        channels=config.head_channels,
        patch_size=backbone.spec.patch_size,
        fine_channels=backbone.spec.fine_channels,
    )
    head = DensePersonHead(head_spec)
    if init is not None and init.is_dir() and (init / "dense_head.safetensors").is_file():
        head = load_dense_head(init / "dense_head.safetensors")
        if backbone.spec.fine_channels and not head.spec.fine_channels:
            head = head.with_fine_channels(backbone.spec.fine_channels)
    if not config.freeze_backbone:
        return PersonDetector(backbone.train(), head)
    if init is None:
        raise ValueError("--freeze-backbone needs --init: a random backbone has nothing to keep")
    if frozen_changed:
        raise ValueError(
            f"--freeze-backbone keeps {init}'s backbone whole ({init_layers} layers, stem "
            f"{stem}): leave out --depth and --stem-width, or give the init's own"
        )
    for p in backbone.parameters():
        p.requires_grad_(False)
    return PersonDetector(backbone.eval(), head)


def detector_losses(
    model: nn.Module, batch: FrameBatch, config: DetectorConfig, precision: str
) -> tuple[torch.Tensor, dict[str, float]]:
    """The training loss of one batch and its parts."""
    device = next(model.parameters()).device
    images = batch.images.to(device)
    with autocast(device, precision):
        out, dense = model(images)
    size_hw = (int(images.shape[-2]), int(images.shape[-1]))
    boxes = [batch.training_boxes(b).to(device) for b in range(len(batch))]
    map_hw = (int(dense.heat_logits.shape[-2]), int(dense.heat_logits.shape[-1]))
    ignore = [batch.ignored_boxes(b).to(device) for b in range(len(batch))]
    targets = encode_targets(boxes, size_hw, map_hw, dense.stride_px, ignore)
    d = dense_loss(dense, targets)
    total = config.dense_weight * d.total
    parts = {"heat": float(d.heatmap.detach()), "giou": float(d.box.detach())}
    if out.logits.shape[1] > 0 and config.set_weight > 0:
        person = out.person_class_index
        token_targets = [
            DetectionTarget(
                class_labels=torch.full((b.shape[0],), person, dtype=torch.long, device=device),
                boxes_cxcywh=xyxy_to_cxcywh(b),
            )
            for b in boxes
        ]
        s = set_loss(out.logits.float(), out.pred_boxes.float(), token_targets)
        total = total + config.set_weight * s.total
        parts.update(set_ce=float(s.classification.detach()), set_l1=float(s.l1.detach()))
    return total, parts


@torch.no_grad()
def evaluate_detector(
    model: PersonDetector,
    dataset: FrameDataset,
    size_hw: tuple[int, int],
    max_frames: int = 300,
    batch_size: int = 16,
    precision: str = "fp32",
    min_score: float = 0.05,
) -> dict[str, float]:
    """AP50 of the dense head (and of the detection tokens, when there are any)."""
    model.eval()
    device = next(model.parameters()).device
    n = len(dataset)
    count = min(n, max_frames) if max_frames > 0 else n
    indices = torch.linspace(0, n - 1, count).round().long().tolist() if count else []
    dense_dets: list[ImageDetections] = []
    token_dets: list[ImageDetections] = []
    truths: list[ImageTruth] = []
    near_truths: list[ImageTruth] = []  # people at least NEAR_HEIGHT_FRACTION tall
    escortee_hits: list[bool] = []
    for start in range(0, len(indices), batch_size):
        batch = load_batch(dataset, indices[start : start + batch_size], size_hw)
        with autocast(device, precision):
            out, dense = model(batch.images.to(device))
        found = model.head.decode(
            DenseOutput(dense.heat_logits.float(), dense.ltrb_cells.float(), dense.stride_px),
            size_hw,
            min_score=min_score,
        )
        for b, det in enumerate(found):
            dense_dets.append(ImageDetections(det.boxes_xyxy.cpu(), det.scores.cpu()))
            hard = batch.hard(b)
            truths.append(ImageTruth(batch.boxes[b], hard))
            heights = batch.boxes[b][:, 3] - batch.boxes[b][:, 1]
            near_truths.append(ImageTruth(batch.boxes[b], hard | (heights < NEAR_HEIGHT_FRACTION)))
            escortee_hits += _escortee_found(
                batch, b, det.boxes_xyxy.cpu(), det.scores.cpu(), model.head.spec.person_score
            )
            if out.logits.shape[1] > 0:
                score = out.logits[b].float().softmax(-1)[:, out.person_class_index]
                token_dets.append(
                    ImageDetections(cxcywh_to_xyxy(out.pred_boxes[b].float()).cpu(), score.cpu())
                )
    ap = average_precision(dense_dets, truths)
    result = {
        "ap50": ap.ap,
        "max_recall": ap.max_recall,
        "positives": float(ap.num_positives),
        "ap50_near": average_precision(dense_dets, near_truths).ap,
        "escortee_recall": sum(escortee_hits) / max(1, len(escortee_hits)),
    }
    if token_dets:
        result["ap50_tokens"] = average_precision(token_dets, truths).ap
    return result


def _escortee_found(
    batch: FrameBatch, b: int, boxes: torch.Tensor, scores: torch.Tensor, min_score: float
) -> list[bool]:
    """[hit] when frame b shows the escortee well: a detection scored at least the
    model's person score (what the robot counts as a person) at IoU >= 0.5."""
    rows = torch.nonzero(batch.is_escortee[b] & ~batch.hard(b)).flatten()
    if rows.numel() == 0:
        return []
    keep = boxes[scores >= min_score]
    if keep.numel() == 0:
        return [False]
    iou, _ = pairwise_iou(batch.boxes[b][rows[:1]], keep)
    return [bool(iou.max() >= 0.5)]


def train_detector(
    config: DetectorConfig,
    train_set: FrameDataset,
    dev_set: FrameDataset | None,
    out_dir: Path,
    ctx: DistContext,
    resume: bool = False,
    meta: dict[str, Any] | None = None,
) -> PersonDetector:
    """Train (or continue training) a detector; returns the trained, unwrapped model."""
    model = build_detector(config).to(ctx.device)
    precision = resolve_precision(config.precision, ctx.device)
    config = replace(config, precision=precision)
    optimizer = make_optimizer(model, config.lr, config.weight_decay)
    loop_cfg = LoopConfig(
        steps=config.steps,
        lr=config.lr,
        warmup_steps=config.warmup_steps,
        grad_clip=config.grad_clip,
        eval_every=config.eval_every,
        checkpoint_every_s=config.checkpoint_every_s,
        stop_at_step=config.stop_at_step,
        best_metric="ap50",
    )
    info = {"task": "detector", "config": asdict(config), "world_size": ctx.world_size}
    trainer = Trainer(
        ctx,
        out_dir,
        model.components(),
        optimizer,
        loop_cfg,
        {**info, **(meta or {})},
        "detector",
    )
    if resume:
        trainer.resume()
    wrapped = wrap_ddp(model, ctx)

    def loss_at(step: int) -> tuple[torch.Tensor, dict[str, float]]:
        frames = frames_for_step(train_set, step)
        idx = batch_indices(len(frames), config.batch_size, config.seed, step, ctx.rank)
        batch = load_batch(frames, idx, config.size_hw)
        g = generator_for(config.seed, step, ctx.rank, 0xA06)
        random_zoom(batch, g, config.zoom)
        augment(batch, g, config.augment)
        return detector_losses(wrapped, batch, config, precision)

    def evaluate(step: int) -> dict[str, float]:
        assert dev_set is not None
        return evaluate_detector(
            model, dev_set, config.size_hw, config.eval_frames, precision=precision
        )

    trainer.run(
        loss_at,
        evaluate if dev_set is not None and len(dev_set) > 0 else None,
        [p for p in model.parameters() if p.requires_grad],
        model,
    )
    return model


def make_optimizer(model: nn.Module, lr: float, weight_decay: float) -> torch.optim.AdamW:
    """AdamW; no weight decay on biases, norms, embeddings and tokens (ViT practice)."""
    decay, no_decay = [], []
    for name, p in model.named_parameters():
        if not p.requires_grad:
            continue
        if p.ndim < 2 or name.endswith(_NO_DECAY_NAMES):
            no_decay.append(p)
        else:
            decay.append(p)
    return torch.optim.AdamW(
        [
            {"params": decay, "weight_decay": weight_decay},
            {"params": no_decay, "weight_decay": 0.0},
        ],
        lr=lr,
        betas=(0.9, 0.999),
    )
