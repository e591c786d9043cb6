"""What every training loop here shares: threads, seeds, devices, DDP, logging, checkpoints.

One process or many: the same code runs alone (``escort-robot train ...``) and under
``torchrun`` (which sets RANK, WORLD_SIZE, LOCAL_RANK, MASTER_ADDR, MASTER_PORT), where
:func:`init_distributed` joins the process group (gloo on CPU, nccl on CUDA) and the
model is wrapped in DistributedDataParallel. Only rank 0 logs, shows progress, evaluates
and writes checkpoints; every rank reads them on resume.

Data order is a pure function of (seed, step, rank) (:func:`batch_indices`), so a resumed
run draws exactly the batches the uninterrupted run would have drawn, without any
loader state in the checkpoint.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import random
import shutil
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
import torch.distributed as dist
from torch import nn

from escort_robot.cores import available_cores
from escort_robot.perception.checkpoint import (
    CheckpointError,
    load_checkpoint,
    save_checkpoint,
)
from escort_robot.perception.engine import cpu_has_native_bf16

log = logging.getLogger(__name__)

TRAIN_STATE_FILE = "train_state.pt"
LAST_DIR = "last"  # the resumable checkpoint
BEST_DIR = "best"  # the weights with the best periodic evaluation
CURVE_FILE = "curve.json"


# --- threads, seeds, devices ------------------------------------------------------------------


def free_cores() -> int:
    """Cores not busy right now: usable cores minus the 1-minute load, at least 1.

    More torch threads than free cores cost 5x in training on the shared 2-core
    machine (DESIGN.md), so the default counts what others are using.
    """
    usable = available_cores()
    try:
        busy = os.getloadavg()[0]
    except OSError:  # pragma: no cover - not on every platform
        busy = 0.0
    return max(1, min(usable, round(usable - busy)))


def resolve_threads(requested: int | None, local_world_size: int = 1) -> int:
    """Torch intra-op threads: ``requested`` (capped at the cores there are), or the free
    cores shared out among the processes of this machine."""
    cores = available_cores()
    if requested is not None:
        if requested < 1:
            raise ValueError(f"--threads {requested}: must be >= 1")
        return min(requested, cores)
    return max(1, free_cores() // max(1, local_world_size))


_M_MMAP_THRESHOLD = -3  # glibc mallopt parameter


def limit_heap_growth(threshold_bytes: int = 1 << 20) -> bool:
    """Have glibc serve allocations >= 1 MiB with mmap, always.

    glibc raises its mmap threshold each time a large block is freed, after which image
    batches come from the heap, between small long-lived tensors that stop it from
    shrinking: extracting person vectors over 60k frames grew by ~11 MB a batch to 19 GB
    (measured) before this. A fixed threshold returns every batch to the system. No-op
    (False) where the C library is not glibc.
    """
    import ctypes
    import ctypes.util

    name = ctypes.util.find_library("c")
    if name is None:
        return False
    try:
        libc = ctypes.CDLL(name)
        return bool(libc.mallopt(_M_MMAP_THRESHOLD, int(threshold_bytes)))
    except (OSError, AttributeError):
        return False


def seed_everything(seed: int) -> None:
    """Seed Python, NumPy and torch (all devices)."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def derived_seed(*parts: int) -> int:
    """A 63-bit seed from integers (seed, step, rank, ...), stable across runs and machines."""
    words = np.random.SeedSequence([int(p) % 2**63 for p in parts]).generate_state(1, np.uint64)
    return int(words[0]) & (2**63 - 1)


def generator_for(*parts: int) -> torch.Generator:
    return torch.Generator().manual_seed(derived_seed(*parts))


def batch_indices(n_items: int, batch_size: int, seed: int, step: int, rank: int) -> list[int]:
    """The dataset indices rank ``rank`` trains on at ``step``: without replacement
    within the batch when the dataset allows it."""
    if n_items < 1:
        raise ValueError("the training set is empty")
    g = generator_for(seed, step, rank, 0xBA7C)
    if batch_size <= n_items:
        return torch.randperm(n_items, generator=g)[:batch_size].tolist()
    return torch.randint(n_items, (batch_size,), generator=g).tolist()


def bf16_supported(device: torch.device) -> bool:
    """Whether bf16 autocast is fast here: AVX512-BF16/AMX on CPU, or a bf16-capable GPU."""
    if device.type == "cuda":
        return bool(torch.cuda.is_bf16_supported())
    if device.type == "cpu":
        return cpu_has_native_bf16()
    return False


def autocast(device: torch.device, precision: str) -> contextlib.AbstractContextManager[Any]:
    """bf16 autocast for ``precision == "bf16"``, nothing for "fp32"."""
    if precision == "fp32":
        return contextlib.nullcontext()
    if precision != "bf16":
        raise ValueError(f"precision {precision!r}: expected 'bf16' or 'fp32'")
    return torch.autocast(device.type, dtype=torch.bfloat16)


def resolve_precision(requested: str, device: torch.device) -> str:
    """'auto' -> bf16 where the hardware has it, else fp32."""
    if requested == "auto":
        return "bf16" if bf16_supported(device) else "fp32"
    if requested not in ("bf16", "fp32"):
        raise ValueError(f"--precision {requested!r}: expected auto, bf16 or fp32")
    return requested


# --- distributed ------------------------------------------------------------------------------


@dataclass(frozen=True)
class DistContext:
    """Where this process sits in the job. world_size 1: no process group."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    local_world_size: int = 1
    device: torch.device = field(default_factory=lambda: torch.device("cpu"))

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1


def init_distributed(device_request: str = "auto") -> DistContext:
    """Join the process group torchrun describes in the environment, if any.

    ``device_request``: "auto" (CUDA when there is one, else CPU), "cpu" or "cuda".
    """
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", str(rank)))
    local_world = int(os.environ.get("LOCAL_WORLD_SIZE", str(world)))
    if device_request not in ("auto", "cpu", "cuda"):
        raise ValueError(f"--device {device_request!r}: expected auto, cpu or cuda")
    use_cuda = device_request == "cuda" or (device_request == "auto" and torch.cuda.is_available())
    if use_cuda and not torch.cuda.is_available():
        raise ValueError("--device cuda: no CUDA device is available")
    if use_cuda:
        torch.cuda.set_device(local_rank)
        device = torch.device("cuda", local_rank)
    else:
        device = torch.device("cpu")
    if world > 1 and not dist.is_initialized():
        for name in ("MASTER_ADDR", "MASTER_PORT"):
            if name not in os.environ:
                raise ValueError(f"WORLD_SIZE={world} but {name} is not set (run under torchrun)")
        dist.init_process_group(backend="nccl" if use_cuda else "gloo", rank=rank, world_size=world)
    return DistContext(rank, world, local_rank, local_world, device)


def teardown_distributed() -> None:
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def wrap_ddp(model: nn.Module, ctx: DistContext) -> nn.Module:
    """DistributedDataParallel around ``model`` when there are several processes."""
    if not ctx.distributed:
        return model
    ids = [ctx.device.index] if ctx.device.type == "cuda" else None
    return nn.parallel.DistributedDataParallel(model, device_ids=ids)


def unwrap(model: nn.Module) -> nn.Module:
    if isinstance(model, nn.parallel.DistributedDataParallel):
        return model.module
    return model


def barrier(ctx: DistContext) -> None:
    if ctx.distributed:
        dist.barrier()


def broadcast_object(value: Any, ctx: DistContext) -> Any:
    """Rank 0's ``value`` on every rank."""
    if not ctx.distributed:
        return value
    box = [value]
    dist.broadcast_object_list(box, src=0)
    return box[0]


# --- learning-rate schedule -------------------------------------------------------------------


def warmup_cosine(
    step: int, total_steps: int, warmup_steps: int, min_factor: float = 0.05
) -> float:
    """LR multiplier: linear warm-up, then cosine decay to ``min_factor`` at ``total_steps``.

    A pure function of the step, so resuming needs no scheduler state.
    """
    if warmup_steps > 0 and step < warmup_steps:
        return (step + 1) / warmup_steps
    span = max(1, total_steps - warmup_steps)
    t = min(1.0, (step - warmup_steps) / span)
    return min_factor + (1 - min_factor) * 0.5 * (1 + math.cos(math.pi * t))


def set_lr(optimizer: torch.optim.Optimizer, base_lr: float, factor: float) -> float:
    lr = base_lr * factor
    for group in optimizer.param_groups:
        group["lr"] = lr * group.get("lr_scale", 1.0)
    return lr


# --- progress and logs ------------------------------------------------------------------------


class Progress:
    """A tqdm bar and a JSON-lines log on rank 0; silent elsewhere.

    ``log.jsonl`` gets one object per logged step; ``curve.json`` holds every evaluation
    (step, cpu-minutes, wall-minutes, metrics), rewritten whole each time so a killed
    run leaves a valid file.
    """

    def __init__(
        self, out_dir: Path, ctx: DistContext, total_steps: int, start_step: int, desc: str
    ) -> None:
        self.ctx = ctx
        self.out_dir = out_dir
        self._bar: Any = None
        self.curve: list[dict[str, Any]] = []
        if ctx.is_main:
            from tqdm import tqdm

            self._bar = tqdm(
                total=total_steps,
                initial=start_step,
                desc=desc,
                dynamic_ncols=True,
                mininterval=2.0,
            )
            curve_path = out_dir / CURVE_FILE
            if start_step > 0 and curve_path.is_file():
                # A resumed run continues the curve it left, up to its checkpoint.
                old = json.loads(curve_path.read_text()).get("points", [])
                self.curve = [p for p in old if int(p.get("step", 0)) <= start_step]

    def step(self, values: Mapping[str, float]) -> None:
        if self._bar is None:
            return
        self._bar.update(1)
        self._bar.set_postfix({k: f"{v:.4g}" for k, v in values.items()}, refresh=False)

    def log(self, record: Mapping[str, Any]) -> None:
        if not self.ctx.is_main:
            return
        with (self.out_dir / "log.jsonl").open("a") as f:
            f.write(json.dumps(dict(record)) + "\n")

    def evaluation(self, point: Mapping[str, Any], meta: Mapping[str, Any]) -> None:
        if not self.ctx.is_main:
            return
        self.curve.append(dict(point))
        write_json_atomic(self.out_dir / CURVE_FILE, {**meta, "points": self.curve})
        if self._bar is not None:
            shown = {k: v for k, v in point.items() if isinstance(v, float)}
            self._bar.write(f"eval step {point.get('step')}: " + json.dumps(shown))

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


class CpuClock:
    """CPU-seconds of this process (all its threads) and wall seconds spent training,
    carried over a resume so the curves count the whole run. Evaluation is excluded
    (see :meth:`excluding`): the curves are AP against training minutes."""

    def __init__(self, cpu_s: float = 0.0, wall_s: float = 0.0) -> None:
        self._cpu0 = time.process_time() - cpu_s
        self._wall0 = time.perf_counter() - wall_s

    @contextlib.contextmanager
    def excluding(self) -> Iterator[None]:
        """Time spent inside does not count."""
        cpu, wall = time.process_time(), time.perf_counter()
        try:
            yield
        finally:
            self._cpu0 += time.process_time() - cpu
            self._wall0 += time.perf_counter() - wall

    @property
    def cpu_s(self) -> float:
        return time.process_time() - self._cpu0

    @property
    def wall_s(self) -> float:
        return time.perf_counter() - self._wall0


def write_json_atomic(path: Path, data: Any) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    os.replace(tmp, path)


# --- checkpoints ------------------------------------------------------------------------------


@dataclass
class Component:
    """One saved module: its file stem in the checkpoint folder and its JSON configuration."""

    name: str  # "backbone" -> backbone.safetensors + backbone.json
    module: nn.Module
    config: Mapping[str, Any]


def save_components(folder: Path, components: list[Component]) -> None:
    for c in components:
        save_checkpoint(folder / f"{c.name}.safetensors", c.module, c.config)


def save_training_checkpoint(
    out_dir: Path,
    components: list[Component],
    optimizer: torch.optim.Optimizer,
    step: int,
    clock: CpuClock,
    extra: Mapping[str, Any] | None = None,
    folder_name: str = LAST_DIR,
) -> Path:
    """Write the resumable checkpoint ``out_dir/last/`` atomically (folder swap).

    Weights: one safetensors + JSON per component. Optimizer, step, clocks and RNG
    states: ``train_state.pt`` of plain tensors and containers only, read back with
    ``torch.load(weights_only=True)``.
    """
    final = out_dir / folder_name
    tmp = out_dir / f".{folder_name}.tmp"
    old = out_dir / f".{folder_name}.old"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    save_components(tmp, components)
    state = {
        "step": int(step),
        "cpu_s": float(clock.cpu_s),
        "wall_s": float(clock.wall_s),
        "optimizer": optimizer.state_dict(),
        "rng": rng_state(),
        "extra": dict(extra or {}),
    }
    torch.save(state, tmp / TRAIN_STATE_FILE)
    shutil.rmtree(old, ignore_errors=True)
    if final.exists():
        os.replace(final, old)
    os.replace(tmp, final)
    shutil.rmtree(old, ignore_errors=True)
    return final


@dataclass
class ResumeState:
    step: int
    cpu_s: float
    wall_s: float
    optimizer: dict[str, Any]
    rng: dict[str, Any]
    extra: dict[str, Any]


def find_resume_folder(out_dir: Path) -> Path | None:
    """The newest complete checkpoint in ``out_dir`` (a crash mid-swap leaves .last.old)."""
    for name in (LAST_DIR, f".{LAST_DIR}.old"):
        folder = out_dir / name
        if (folder / TRAIN_STATE_FILE).is_file():
            return folder
    return None


def load_training_checkpoint(folder: Path, components: list[Component]) -> ResumeState:
    """Load every component's weights (strictly) and return the training state."""
    for c in components:
        load_checkpoint(folder / f"{c.name}.safetensors", c.module)
    path = folder / TRAIN_STATE_FILE
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # any unreadable file is the same user error
        raise CheckpointError(path, f"unreadable training state ({exc})") from exc
    return ResumeState(
        step=int(state["step"]),
        cpu_s=float(state.get("cpu_s", 0.0)),
        wall_s=float(state.get("wall_s", 0.0)),
        optimizer=state["optimizer"],
        rng=state["rng"],
        extra=dict(state.get("extra", {})),
    )


def rng_state() -> dict[str, Any]:
    """Torch, NumPy and Python RNG states as tensors and plain containers (weights_only)."""
    np_state = cast(tuple[Any, ...], np.random.get_state())
    py_state = random.getstate()
    state: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "numpy_keys": torch.from_numpy(np.asarray(np_state[1], dtype=np.int64)),
        "numpy_pos": int(np_state[2]),
        "python": [int(v) for v in py_state[1]],
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore_rng_state(state: Mapping[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    keys = state["numpy_keys"].numpy().astype(np.uint32)
    np.random.set_state(("MT19937", keys, int(state["numpy_pos"]), 0, 0.0))
    random.setstate((3, tuple(int(v) for v in state["python"]), None))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(list(state["cuda"]))
