"""The on-disk dataset: round trip, identity splits, validation errors, CLI, torch datasets."""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import pytest
import torch

import escort_robot.world
from escort_robot.cli import UsageError
from escort_robot.commands import dataset as dataset_command
from escort_robot.world import torch_datasets
from escort_robot.world.dataset_format import (
    DatasetFormatError,
    read_manifest,
    read_sequence,
    split_counts,
)
from escort_robot.world.dataset_writer import plan_dataset, render_dataset
from escort_robot.world.fingerprint import world_fingerprint
from escort_robot.world.identity import split_of
from escort_robot.world.torch_datasets import (
    EscortFrames,
    EscortSequences,
    SyntheticFrames,
    collate_frames,
)

torch.set_num_threads(1)
SIZE = (96, 64)
FRAMES = 5


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("escort") / "ds"
    render_dataset(
        root, sequences=3, seed=9, size_wh=SIZE, frames_per_sequence=FRAMES, progress=False
    )
    return root


def test_split_counts_follow_the_papers_proportions() -> None:
    assert split_counts(359) == {"train": 250, "dev": 49, "test": 60}
    assert split_counts(3) == {"train": 1, "dev": 1, "test": 1}
    assert sum(split_counts(1000).values()) == 1000


def test_layout_and_manifest(dataset: Path) -> None:
    manifest = read_manifest(dataset)
    assert (manifest.width_px, manifest.height_px) == SIZE
    assert {s: len(v) for s, v in manifest.splits.items()} == {"train": 1, "dev": 1, "test": 1}
    for entry in manifest.sequences:
        frames = sorted((dataset / entry.name / "frames").glob("*.jpg"))
        assert [f.name for f in frames] == [f"{i:06d}.jpg" for i in range(FRAMES)]
        assert (dataset / entry.name / "annotations.json").is_file()
    assert manifest.camera is not None and manifest.camera.width_px == SIZE[0]


def test_the_manifest_names_the_world_that_rendered_it(
    dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Figures measured on two renders compare only if the same world drew them.
    generator = read_manifest(dataset).generator
    assert generator.endswith(f"world {world_fingerprint()}")
    # A change to the world's code (here a copy of the package with one line more) is
    # another world.
    world = tmp_path / "world"
    shutil.copytree(Path(escort_robot.world.__path__[0]), world)
    crowd = world / "crowd.py"
    crowd.write_text(crowd.read_text() + "\n# one line more\n")
    monkeypatch.setattr(escort_robot.world, "__path__", [str(world)])
    assert world_fingerprint() != generator.rsplit(" ", 1)[1]


def test_splits_are_disjoint_by_identity(dataset: Path) -> None:
    manifest = read_manifest(dataset)
    people: dict[str, set[int]] = {}
    for split in ("train", "dev", "test"):
        ids: set[int] = set()
        for name in manifest.sequences_in(split):
            ann = read_sequence(dataset, name)
            ids.add(ann.escortee_identity)
            for frame in ann.frames:
                ids |= {p.identity for p in frame.people}
        assert ids and all(split_of(i) == split for i in ids), split
        people[split] = ids
    assert not people["train"] & people["test"]
    assert not people["train"] & people["dev"]
    assert not people["dev"] & people["test"]


def test_escort_frames_reads_what_was_written(dataset: Path) -> None:
    frames = EscortFrames(dataset, "train")
    assert len(frames) == FRAMES
    image, target = frames[0]
    assert image.shape == (3, SIZE[1], SIZE[0]) and image.dtype == torch.float32
    assert float(image.min()) >= 0.0 and float(image.max()) <= 1.0
    n = target["boxes"].shape[0]
    assert target["boxes"].shape == (n, 4) and target["identities"].shape == (n,)
    assert target["is_escortee"].dtype == torch.bool
    ann = read_sequence(dataset, read_manifest(dataset).sequences_in("train")[0])
    first = ann.frames[0]
    assert int(target["action"]) == ["following", "lagging", "stopping"].index(first.action)
    assert float(target["gap_m"]) == pytest.approx(first.gap_m)
    visible = [p for p in first.people if p.box is not None]
    assert target["identities"].tolist() == [p.identity for p in visible]
    if first.escortee is not None and first.escortee.box is not None:
        k = int(target["escortee_index"])
        assert target["boxes"][k].tolist() == pytest.approx(list(first.escortee.box))
    images, targets = collate_frames([frames[0], frames[1]])
    assert images.shape == (2, 3, SIZE[1], SIZE[0]) and len(targets) == 2


def test_escort_sequences_whole_and_windowed(dataset: Path) -> None:
    whole = EscortSequences(dataset, "test")
    item = whole[0]
    assert item["frames"].shape == (FRAMES, 3, SIZE[1], SIZE[0])
    assert item["actions"].shape == (FRAMES,) and item["escortee_boxes"].shape == (FRAMES, 4)
    windows = EscortSequences(dataset, "test", window=3, stride=1)
    assert len(windows) == FRAMES - 2
    assert windows[1]["frames"].shape[0] == 3


def test_same_seed_gives_byte_identical_jpegs(tmp_path: Path, dataset: Path) -> None:
    again = tmp_path / "again"
    render_dataset(
        again, sequences=3, seed=9, size_wh=SIZE, frames_per_sequence=FRAMES, progress=False
    )
    for jpg in sorted(dataset.glob("seq_*/frames/*.jpg")):
        assert (again / jpg.relative_to(dataset)).read_bytes() == jpg.read_bytes()
    name = "seq_00000/annotations.json"
    assert (again / name).read_bytes() == (dataset / name).read_bytes()


def test_rendering_only_the_test_split_gives_the_same_test_sequences(
    tmp_path: Path, dataset: Path
) -> None:
    only = tmp_path / "only_test"
    render_dataset(
        only,
        sequences=3,
        seed=9,
        size_wh=SIZE,
        frames_per_sequence=FRAMES,
        progress=False,
        splits=("test",),
    )
    manifest, full = read_manifest(only), read_manifest(dataset)
    assert manifest.splits["train"] == [] and manifest.splits["dev"] == []
    assert manifest.splits["test"] == full.splits["test"]
    (name,) = manifest.splits["test"]
    assert (only / name / "annotations.json").read_bytes() == (
        dataset / name / "annotations.json"
    ).read_bytes()
    for jpg in sorted((dataset / name / "frames").glob("*.jpg")):
        assert (only / jpg.relative_to(dataset)).read_bytes() == jpg.read_bytes()
    assert not (only / full.splits["train"][0]).exists()
    with pytest.raises(ValueError, match="splits must be"):
        render_dataset(tmp_path / "bad", sequences=3, seed=9, splits=("validation",))


def test_max_per_split_keeps_the_first_sequences_of_each_split(tmp_path: Path) -> None:
    root = tmp_path / "first"
    render_dataset(
        root,
        sequences=6,
        seed=9,
        size_wh=SIZE,
        frames_per_sequence=2,
        progress=False,
        max_per_split=1,
    )
    plan = plan_dataset(6, 9, 2, 30.0)  # train 4, dev 1, test 1
    first = {s: next(p.name for p in plan if p.split == s) for s in ("train", "dev", "test")}
    manifest = read_manifest(root)
    assert manifest.splits == {s: [name] for s, name in first.items()}
    assert len(list(root.glob("seq_*"))) == 3


def _copy(dataset: Path, tmp_path: Path) -> Path:
    root = tmp_path / "copy"
    shutil.copytree(dataset, root)
    return root


def test_garbled_annotations_name_the_file(dataset: Path, tmp_path: Path) -> None:
    root = _copy(dataset, tmp_path)
    path = root / "seq_00000" / "annotations.json"
    path.write_text('{"format": "escort-robot-seq')
    with pytest.raises(DatasetFormatError, match=r"seq_00000/annotations\.json: not valid JSON"):
        EscortFrames(root, "train")


def test_a_wrong_field_names_file_key_and_value(dataset: Path, tmp_path: Path) -> None:
    root = _copy(dataset, tmp_path)
    path = root / "seq_00000" / "annotations.json"
    data = json.loads(path.read_text())
    data["frames"][2]["gap_m"] = "far"
    path.write_text(json.dumps(data))
    with pytest.raises(DatasetFormatError, match=r"annotations\.json: frames\[2\]\.gap_m: .*'far'"):
        read_sequence(root, "seq_00000")


def test_missing_files_are_named(dataset: Path, tmp_path: Path) -> None:
    root = _copy(dataset, tmp_path)
    (root / "seq_00000" / "frames" / "000001.jpg").unlink()
    frames = EscortFrames(root, "train")
    with pytest.raises(DatasetFormatError, match=r"000001\.jpg: frame image is missing"):
        frames[1]
    (root / "manifest.json").unlink()
    with pytest.raises(
        DatasetFormatError, match=r"manifest\.json: the dataset manifest is missing"
    ):
        EscortFrames(root, "train")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="escort-robot")
    sub = parser.add_subparsers(dest="command")
    dataset_command.register(sub)
    return parser


def test_cli_renders_a_dataset(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cli"
    args = _parser().parse_args(
        [
            "dataset",
            "render",
            "--out",
            str(out),
            "--sequences",
            "1",
            "--seed",
            "3",
            "--size",
            "64x48",
            "--frames-per-sequence",
            "2",
            "--no-progress",
        ]
    )
    assert args.func(args) == 0
    assert read_manifest(out).splits["train"] == ["seq_00000"]
    assert "manifest.json" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--size", "12x"], "--size must be WIDTHxHEIGHT"),
        (["--size", "8x8"], "between 32 and 4096"),
        (["--sequences", "0"], "--sequences must be at least 1"),
    ],
)
def test_cli_rejects_bad_input(tmp_path: Path, argv: list[str], message: str) -> None:
    base = ["dataset", "render", "--out", str(tmp_path / "x"), "--sequences", "1", "--seed", "1"]
    args = _parser().parse_args(base + argv)
    with pytest.raises(UsageError, match=message):
        args.func(args)


def test_cli_refuses_a_non_empty_folder(tmp_path: Path) -> None:
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "keep.txt").write_text("mine")
    args = _parser().parse_args(
        ["dataset", "render", "--out", str(tmp_path / "full"), "--sequences", "1", "--seed", "1"]
    )
    with pytest.raises(UsageError, match="not an empty folder"):
        args.func(args)


class _Worker:
    def __init__(self, worker_id: int, num_workers: int) -> None:
        self.id, self.num_workers = worker_id, num_workers


def test_synthetic_frames_match_the_disk_format_and_split_across_workers(
    dataset: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    data = SyntheticFrames(seed=4, size_wh=SIZE, length=4, frames_per_sequence=6, frame_stride=3)
    samples = list(data)
    assert len(samples) == len(data) == 4
    image, target = samples[0]
    disk_image, disk_target = EscortFrames(dataset, "dev")[0]
    assert image.shape == disk_image.shape and image.dtype == disk_image.dtype
    assert {k: v.dtype for k, v in target.items()} == {k: v.dtype for k, v in disk_target.items()}

    def first_of(worker: int) -> torch.Tensor:
        monkeypatch.setattr(torch_datasets, "get_worker_info", lambda: _Worker(worker, 2))
        return next(iter(SyntheticFrames(seed=4, size_wh=SIZE, length=4, frames_per_sequence=3)))[0]

    w0, w1 = first_of(0), first_of(1)
    assert not torch.equal(w0, w1)  # workers render different sequences
    assert torch.equal(w0, first_of(0))  # and the same ones every time
