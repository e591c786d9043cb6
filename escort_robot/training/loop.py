"""The optimisation loop the three trainers share.

A trainer supplies ``loss_at(step) -> (loss, {name: value})`` (forward on its own batch
for that step) and ``evaluate(step) -> {metric: value}`` (rank 0 only); the loop owns
the learning-rate schedule, gradient clipping, the optimizer step, progress, periodic
evaluation, checkpoints every few minutes, and resume.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from escort_robot.training.common import (
    BEST_DIR,
    Component,
    CpuClock,
    DistContext,
    Progress,
    barrier,
    find_resume_folder,
    load_training_checkpoint,
    restore_rng_state,
    save_components,
    save_training_checkpoint,
    set_lr,
    warmup_cosine,
    write_json_atomic,
)

log = logging.getLogger(__name__)

# Settings a resumed run may change: how long it runs and how often it reports.
RESUMABLE_CHANGES = frozenset(
    {"steps", "eval_every", "eval_frames", "checkpoint_every_s", "stop_at_step"}
)

LossFn = Callable[[int], tuple[torch.Tensor, Mapping[str, float]]]
EvalFn = Callable[[int], Mapping[str, float]]


@dataclass(frozen=True)
class LoopConfig:
    steps: int  # total optimizer steps (a resumed run continues to the same total)
    lr: float  # peak learning rate
    warmup_steps: int = 100
    min_lr_factor: float = 0.05  # the cosine ends at lr * this
    grad_clip: float = 1.0  # max global grad norm; 0 disables
    eval_every: int = 200  # steps between evaluations; 0: only at the end
    checkpoint_every_s: float = 300.0  # wall seconds between resumable checkpoints
    log_every: int = 10
    stop_at_step: int = 0  # > 0: end after this step (resumable), the schedule unchanged
    best_metric: str = ""  # key of the evaluation to keep the best weights by ("" none)
    higher_is_better: bool = True

    def __post_init__(self) -> None:
        if self.steps < 1:
            raise ValueError(f"steps = {self.steps}: must be >= 1")
        if not (self.lr > 0 and math.isfinite(self.lr)):
            raise ValueError(f"lr = {self.lr}: must be a finite number > 0")
        if self.eval_every < 0 or self.warmup_steps < 0:
            raise ValueError("eval_every and warmup_steps must be >= 0")


class Trainer:
    """Runs ``LoopConfig.steps`` optimizer steps of one model, resumable."""

    def __init__(
        self,
        ctx: DistContext,
        out_dir: Path,
        components: list[Component],
        optimizer: torch.optim.Optimizer,
        config: LoopConfig,
        meta: Mapping[str, Any],
        desc: str,
    ) -> None:
        self.ctx = ctx
        self.out_dir = out_dir
        self.components = components
        self.optimizer = optimizer
        self.config = config
        self.meta = dict(meta)
        self.desc = desc
        self.start_step = 0
        self.clock = CpuClock()
        self.best: float | None = None
        self.last_metrics: dict[str, float] = {}
        run_file = out_dir / "run.json"
        self.previous_meta: dict[str, Any] = (
            json.loads(run_file.read_text()) if run_file.is_file() else {}
        )
        if ctx.is_main:
            out_dir.mkdir(parents=True, exist_ok=True)

    def resume(self) -> bool:
        """Continue from ``out_dir/last`` if it exists. Returns whether it did."""
        folder = find_resume_folder(self.out_dir)
        if folder is None:
            return False
        self._check_same_run()
        state = load_training_checkpoint(folder, self.components)
        self.optimizer.load_state_dict(state.optimizer)
        restore_rng_state(state.rng)
        self.start_step = state.step
        self.clock = CpuClock(state.cpu_s, state.wall_s)
        best = state.extra.get("best")
        self.best = None if best is None else float(best)
        if self.ctx.is_main:
            log.info("resumed from %s at step %d", folder, state.step)
        return True

    def _check_same_run(self) -> None:
        """A resumed run must be the run it continues: same data, model and optimiser."""
        old = self.previous_meta.get("config")
        new = json.loads(json.dumps(self.meta.get("config")))  # tuples -> lists, as stored
        if not isinstance(old, dict) or not isinstance(new, dict):
            return
        changed = sorted(
            k
            for k in set(old) | set(new)
            if k not in RESUMABLE_CHANGES and old.get(k) != new.get(k)
        )
        if changed:
            diffs = ", ".join(f"{k}: {old.get(k)!r} -> {new.get(k)!r}" for k in changed)
            raise ValueError(
                f"--resume: {self.out_dir} holds a different run ({diffs}); "
                "use another --out, or the same settings"
            )

    def checkpoint(self, step: int) -> None:
        """Rank 0 writes; the others carry on (they meet it again at the next all-reduce)."""
        if self.ctx.is_main:
            with self.clock.excluding():
                save_training_checkpoint(
                    self.out_dir,
                    self.components,
                    self.optimizer,
                    step,
                    self.clock,
                    extra={"best": self.best},
                )

    def run(
        self,
        loss_at: LossFn,
        evaluate: EvalFn | None,
        params: list[nn.Parameter],
        module: nn.Module,
    ) -> dict[str, float]:
        """Train from ``start_step`` to ``config.steps``; returns the last evaluation.

        ``module`` is the model being trained (put in train / eval mode around evaluations).
        """
        train_mode = module.train
        if self.ctx.is_main:
            run = {**self.meta, "loop": asdict(self.config), "resumed_at_step": self.start_step}
            write_json_atomic(self.out_dir / "run.json", run)
        cfg, ctx = self.config, self.ctx
        progress = Progress(self.out_dir, ctx, cfg.steps, self.start_step, self.desc)
        last_ckpt = time.monotonic()
        end = min(cfg.steps, cfg.stop_at_step) if cfg.stop_at_step > 0 else cfg.steps
        try:
            for step in range(self.start_step, end):
                train_mode(True)
                lr = set_lr(
                    self.optimizer,
                    cfg.lr,
                    warmup_cosine(step, cfg.steps, cfg.warmup_steps, cfg.min_lr_factor),
                )
                loss, parts = loss_at(step)
                if not torch.isfinite(loss):
                    raise FloatingPointError(f"loss is {float(loss)} at step {step}")
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                if cfg.grad_clip > 0:
                    torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
                self.optimizer.step()
                done = step + 1
                values = {"loss": float(loss.detach()), **{k: float(v) for k, v in parts.items()}}
                progress.step(values)
                if done % cfg.log_every == 0 or done == end:
                    progress.log(
                        {"step": done, "lr": lr, "cpu_min": self.clock.cpu_s / 60, **values}
                    )
                is_eval = evaluate is not None and (
                    done == end or (cfg.eval_every and done % cfg.eval_every == 0)
                )
                if is_eval and evaluate is not None:
                    self._evaluate(done, evaluate, values, progress, train_mode)
                # Time-based on rank 0 alone: no collective, so the ranks need not agree.
                if time.monotonic() - last_ckpt >= cfg.checkpoint_every_s or done == end:
                    self.checkpoint(done)
                    last_ckpt = time.monotonic()
        finally:
            progress.close()
        barrier(ctx)  # every rank returns once rank 0's last checkpoint is on disk
        train_mode(False)
        return self.last_metrics

    def _evaluate(
        self,
        step: int,
        evaluate: EvalFn,
        train_values: Mapping[str, float],
        progress: Progress,
        train_mode: Callable[[bool], object],
    ) -> None:
        ctx, cfg = self.ctx, self.config
        # Rank 0 alone; the others wait for it inside the next step's all-reduce.
        if ctx.is_main:
            train_mode(False)
            cpu_train = self.clock.cpu_s
            t0 = time.perf_counter()
            with torch.no_grad(), self.clock.excluding():
                metrics = {k: float(v) for k, v in evaluate(step).items()}
            self.last_metrics = metrics
            point = {
                "step": step,
                "cpu_min": cpu_train / 60,
                "wall_min": self.clock.wall_s / 60,  # training only, like cpu_min
                "eval_s": time.perf_counter() - t0,
                "train_loss": float(train_values.get("loss", float("nan"))),
                **metrics,
            }
            progress.evaluation(point, self.meta)
            key = cfg.best_metric
            if key and key in metrics:
                value = metrics[key]
                better = self.best is None or (
                    value > self.best if cfg.higher_is_better else value < self.best
                )
                if better:
                    self.best = value
                    save_components(self.out_dir / BEST_DIR, self.components)
                    write_json_atomic(
                        self.out_dir / BEST_DIR / "metrics.json", {"step": step, **metrics}
                    )
            train_mode(True)
