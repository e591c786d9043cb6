"""Run a training command as N local processes, as ``torchrun --nproc-per-node N`` would.

torchrun is the way to scale out; this is for one machine without it (and for the
test that checks the replicas of a DistributedDataParallel run stay identical): each
process gets RANK, WORLD_SIZE, LOCAL_RANK, MASTER_ADDR and MASTER_PORT and runs the
same ``train`` arguments.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Sequence
from pathlib import Path

import torch
import torch.multiprocessing as mp
from safetensors.torch import save_file


def free_port() -> int:
    """A TCP port on localhost nobody is listening on (now)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def spawn_local(
    world_size: int, argv: Sequence[str], dump_dir: Path | None = None, port: int | None = None
) -> None:
    """Run ``escort-robot train ARGV`` in ``world_size`` processes and wait for them.

    With ``dump_dir``, every rank writes its final parameters to
    ``dump_dir/rank{R}.safetensors`` (to compare replicas).
    """
    if world_size < 1:
        raise ValueError(f"world_size = {world_size}: must be >= 1")
    mp.spawn(
        _worker,
        args=(world_size, port or free_port(), list(argv), dump_dir),
        nprocs=world_size,
        join=True,
    )


def _worker(rank: int, world_size: int, port: int, argv: list[str], dump_dir: Path | None) -> None:
    from escort_robot.commands.train import build_parser, run

    os.environ.update(
        RANK=str(rank),
        LOCAL_RANK=str(rank),
        WORLD_SIZE=str(world_size),
        LOCAL_WORLD_SIZE=str(world_size),
        MASTER_ADDR="127.0.0.1",
        MASTER_PORT=str(port),
    )
    model = run(build_parser().parse_args(["train", *argv]))
    if dump_dir is not None:
        dump_dir.mkdir(parents=True, exist_ok=True)
        state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
        save_file(state, str(dump_dir / f"rank{rank}.safetensors"))
    torch.set_num_threads(1)
