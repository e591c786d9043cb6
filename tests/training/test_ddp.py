"""DistributedDataParallel on two CPU processes (gloo): the replicas stay identical."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from escort_robot.commands.train_launch import spawn_local

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from escort_robot.world.dataset_writer import render_dataset

    root = tmp_path_factory.mktemp("escort_ddp") / "data"
    render_dataset(
        root, sequences=3, seed=1, size_wh=(96, 64), frames_per_sequence=20, progress=False
    )
    return root


def test_two_process_training_keeps_replicas_identical(dataset: Path, tmp_path: Path) -> None:
    out, dump = tmp_path / "run", tmp_path / "params"
    argv = [
        "detector",
        "--data",
        str(dataset),
        "--out",
        str(out),
        "--size",
        "96x64",
        "--depth",
        "2",
        "--hidden",
        "32",
        "--heads",
        "2",
        "--mlp",
        "64",
        "--batch-size",
        "2",
        "--steps",
        "3",
        "--eval-every",
        "0",
        "--eval-frames",
        "4",
        "--threads",
        "1",
        "--precision",
        "fp32",
        "--device",
        "cpu",
    ]
    spawn_local(2, argv, dump_dir=dump)
    rank0 = load_file(str(dump / "rank0.safetensors"))
    rank1 = load_file(str(dump / "rank1.safetensors"))
    assert rank0.keys() == rank1.keys()
    for name in rank0:
        assert torch.equal(rank0[name], rank1[name]), name
    # Both ran all three steps (rank 0 logs them).
    import json

    steps = [json.loads(line)["step"] for line in (out / "log.jsonl").read_text().splitlines()]
    assert steps[-1] == 3
    assert (out / "last" / "train_state.pt").is_file()
