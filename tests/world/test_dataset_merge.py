"""`dataset merge`: renders with other seeds joined into one dataset, refused when unsafe."""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import pytest
import torch

from escort_robot.cli import UsageError
from escort_robot.commands import dataset as dataset_command
from escort_robot.world.dataset_format import (
    DatasetFormatError,
    read_manifest,
    read_sequence,
)
from escort_robot.world.dataset_merge import merge_datasets
from escort_robot.world.dataset_writer import render_dataset
from escort_robot.world.torch_datasets import EscortFrames

torch.set_num_threads(1)
SIZE = (96, 64)
FRAMES = 4


@pytest.fixture(scope="module")
def renders(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A full render (train, dev, test) and a train-only render with another seed."""
    root = tmp_path_factory.mktemp("merge")
    full, extra = root / "full", root / "extra"
    render_dataset(
        full, sequences=3, seed=9, size_wh=SIZE, frames_per_sequence=FRAMES, progress=False
    )
    render_dataset(
        extra,
        sequences=6,
        seed=10,
        size_wh=SIZE,
        frames_per_sequence=FRAMES,
        progress=False,
        splits=("train",),
    )
    return full, extra


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="escort-robot")
    sub = parser.add_subparsers(dest="command")
    dataset_command.register(sub)
    return parser


def test_merged_dataset_holds_every_sequence_and_reads_the_same_frames(
    renders: tuple[Path, Path], tmp_path: Path
) -> None:
    full, extra = renders
    out = tmp_path / "merged"
    merge_datasets(out, [full, extra], progress=False)
    merged = read_manifest(out)
    a, b = read_manifest(full), read_manifest(extra)
    assert len(b.splits["train"]) >= 2  # two seq_0000k names that would clash with `full`
    # The first source keeps its names and its dev and test splits, the second's
    # sequences are added to train under prefixed names.
    assert merged.splits["dev"] == a.splits["dev"]
    assert merged.splits["test"] == a.splits["test"]
    assert merged.splits["train"] == a.splits["train"] + [f"src2_{n}" for n in b.splits["train"]]
    assert len(set(merged.splits["train"])) == len(merged.splits["train"])
    for name in b.splits["train"]:
        ann = read_sequence(out, f"src2_{name}")
        src = read_sequence(extra, name)
        assert ann.frames == src.frames and ann.escortee_identity == src.escortee_identity
        assert (out / f"src2_{name}" / "frames").is_symlink()
    # The training loader sees the union, frame for frame the sources' images.
    frames = EscortFrames(out, "train")
    assert len(frames) == FRAMES * len(merged.splits["train"])
    first_extra, _ = frames[FRAMES * len(a.splits["train"])]
    expected, _ = EscortFrames(extra, "train")[0]
    assert torch.equal(first_extra, expected)
    assert merged.seed is None and "merge of" in merged.generator


def test_copy_makes_a_self_contained_dataset(renders: tuple[Path, Path], tmp_path: Path) -> None:
    full, extra = renders
    src = tmp_path / "extra_copy"
    shutil.copytree(extra, src)
    out = tmp_path / "merged"
    merge_datasets(out, [full, src], copy=True, progress=False)
    shutil.rmtree(src)  # the merged dataset no longer needs its sources
    name = read_manifest(out).splits["train"][-1]
    assert not (out / name / "frames").is_symlink()
    assert len(EscortFrames(out, "train")) == FRAMES * len(read_manifest(out).splits["train"])


def test_different_frame_sizes_are_refused(renders: tuple[Path, Path], tmp_path: Path) -> None:
    full, _ = renders
    other = tmp_path / "other"
    render_dataset(
        other, sequences=1, seed=11, size_wh=(80, 64), frames_per_sequence=2, progress=False
    )
    with pytest.raises(
        DatasetFormatError,
        match=r"frame sizes \(width_px, height_px\) differ \(\(96, 64\) against \(80, 64\)\)",
    ):
        merge_datasets(tmp_path / "out", [full, other], progress=False)
    assert not (tmp_path / "out").exists()


def test_an_escortee_in_two_splits_is_refused(renders: tuple[Path, Path], tmp_path: Path) -> None:
    """A copy of the render whose training sequence is relabelled as test: merged with the
    original, a training escortee would also be a test escortee."""
    full, _ = renders
    moved = tmp_path / "moved"
    shutil.copytree(full, moved)
    manifest = json.loads((moved / "manifest.json").read_text())
    name = manifest["splits"]["train"].pop()
    manifest["splits"]["test"].append(name)
    for entry in manifest["sequences"]:
        if entry["name"] == name:
            entry["split"] = "test"
            escortee = entry["escortee_identity"]
    (moved / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(
        DatasetFormatError, match=f"escortee {escortee} is in the train split of .* test split"
    ):
        merge_datasets(tmp_path / "out", [full, moved], progress=False)


def test_cli_merges_and_refuses_bad_input(
    renders: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    full, extra = renders
    out = tmp_path / "cli"
    args = _parser().parse_args(
        ["dataset", "merge", "--out", str(out), str(full), str(extra), "--no-progress"]
    )
    assert args.func(args) == 0
    assert "from 2 datasets" in capsys.readouterr().out
    # The same folder twice, a folder without a manifest, a non-empty --out.
    for sources, message in (
        ([full, full], "is given twice"),
        ([full, tmp_path], "manifest.json: the dataset manifest is missing"),
    ):
        args = _parser().parse_args(
            ["dataset", "merge", "--out", str(tmp_path / "x"), *map(str, sources)]
        )
        with pytest.raises(UsageError, match=message):
            args.func(args)
    args = _parser().parse_args(["dataset", "merge", "--out", str(out), str(full)])
    with pytest.raises(UsageError, match="not an empty folder"):
        args.func(args)
