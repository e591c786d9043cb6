"""Merge datasets of the on-disk format into one, without copying frames.

``merge_datasets(out, sources)`` writes a new dataset folder whose splits are the union of
the sources' splits: renders with other seeds (more training data for the same test
split), or a converted real dataset beside a synthetic one. Each sequence's frames are
linked (a symbolic link to the source's ``frames/`` folder, or copied with
``copy=True``); its ``annotations.json`` is rewritten, since a sequence may be renamed.
The first source's sequences keep their names; those of source k (k = 2, 3, ...) are
prefixed ``src{k}_`` so that two renders' ``seq_00000`` stay apart.

Refused, with the sources and the value named: different frame rates, frame sizes or
cameras (a head trained on a mix would learn two geometries), different identity ranges,
and an escortee whose identity sits in one split of one source and another split of
another (the split is by identity: a test escortee must never be trained on). As with a
render, the manifest is written last, so an interrupted merge leaves a folder the reader
refuses.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from escort_robot.world.dataset_format import (
    FORMAT_NAME,
    FORMAT_VERSION,
    SPLITS,
    DatasetFormatError,
    Manifest,
    SequenceEntry,
    read_manifest,
    read_sequence,
    require_empty_folder,
    write_json,
)
from escort_robot.world.dataset_writer import generator_version


@dataclass(frozen=True, slots=True)
class MergedSequence:
    source: Path
    name: str  # in the source
    entry: SequenceEntry  # in the merged dataset: its new name and split


def _prefix(k: int) -> str:
    """Sequence-name prefix of the k-th source (0-based): none for the first."""
    return "" if k == 0 else f"src{k + 1}_"


def _same(what: str, values: list[tuple[Path, object]]) -> None:
    first_path, first = values[0]
    for path, value in values[1:]:
        if value != first:
            raise DatasetFormatError(
                f"cannot merge {first_path} and {path}: their {what} differ "
                f"({first!r} against {value!r})"
            )


def plan_merge(sources: Sequence[Path]) -> tuple[Manifest, list[MergedSequence]]:
    """Check that ``sources`` can be merged; the merged manifest and what goes where."""
    if not sources:
        raise DatasetFormatError("nothing to merge: give at least one dataset folder")
    roots = [Path(s) for s in sources]
    resolved = [r.resolve() for r in roots]
    for i, r in enumerate(resolved):
        if r in resolved[:i]:
            raise DatasetFormatError(f"{roots[i]} is given twice")
    manifests = [read_manifest(r) for r in roots]
    _same("frame rates (fps)", [(r, m.fps) for r, m in zip(roots, manifests, strict=True)])
    _same(
        "frame sizes (width_px, height_px)",
        [(r, (m.width_px, m.height_px)) for r, m in zip(roots, manifests, strict=True)],
    )
    _same("cameras", [(r, m.camera) for r, m in zip(roots, manifests, strict=True)])
    _same(
        "identity ranges",
        [(r, m.identity_ranges) for r, m in zip(roots, manifests, strict=True)],
    )

    split_of_escortee: dict[int, tuple[str, Path]] = {}
    plan: list[MergedSequence] = []
    taken: set[str] = set()
    for k, (root, manifest) in enumerate(zip(roots, manifests, strict=True)):
        split_of = {name: split for split, names in manifest.splits.items() for name in names}
        for entry in manifest.sequences:
            split = split_of.get(entry.name)
            if split is None:  # listed in no split: not part of the dataset
                continue
            seen = split_of_escortee.setdefault(entry.escortee_identity, (split, root))
            if seen[0] != split:
                raise DatasetFormatError(
                    f"cannot merge: escortee {entry.escortee_identity} is in the {seen[0]} "
                    f"split of {seen[1]} and the {split} split of {root} (splits are by "
                    "identity; a person must stay in one)"
                )
            new_name = _prefix(k) + entry.name
            if new_name in taken:
                raise DatasetFormatError(
                    f"cannot merge: two sequences would be named {new_name!r} ({root})"
                )
            taken.add(new_name)
            plan.append(
                MergedSequence(
                    source=root,
                    name=entry.name,
                    entry=entry.model_copy(update={"name": new_name, "split": split}),
                )
            )
    first = manifests[0]
    provenance = ", ".join(
        f"{r} (seed {m.seed}, {m.generator})" for r, m in zip(roots, manifests, strict=True)
    )
    merged = Manifest(
        format=FORMAT_NAME,
        format_version=FORMAT_VERSION,
        generator=f"{generator_version()} merge of {provenance}",
        seed=first.seed if all(m.seed == first.seed for m in manifests) else None,
        fps=first.fps,
        width_px=first.width_px,
        height_px=first.height_px,
        camera=first.camera,
        splits={s: [p.entry.name for p in plan if p.entry.split == s] for s in SPLITS},
        identity_ranges=first.identity_ranges,
        sequences=[p.entry for p in plan],
    )
    return merged, plan


def merge_datasets(
    out_dir: str | Path,
    sources: Sequence[str | Path],
    copy: bool = False,
    progress: bool = True,
) -> Path:
    """Write the merged dataset into ``out_dir`` (new or empty); its manifest's path."""
    from tqdm import tqdm

    out = Path(out_dir)
    require_empty_folder(out)
    manifest, plan = plan_merge([Path(s) for s in sources])
    out.mkdir(parents=True, exist_ok=True)
    for item in tqdm(plan, desc="merge", unit="seq", disable=not progress):
        annotations = read_sequence(item.source, item.name)
        target = out / item.entry.name
        target.mkdir()
        frames = (item.source / item.name / "frames").resolve()
        if not frames.is_dir():
            raise DatasetFormatError(f"{item.source / item.name / 'frames'}: folder is missing")
        if copy:
            shutil.copytree(frames, target / "frames")
        else:
            os.symlink(frames, target / "frames", target_is_directory=True)
        write_json(
            target / "annotations.json",
            annotations.model_copy(update={"sequence": item.entry.name}),
        )
    path = out / "manifest.json"
    tmp = out / "manifest.json.tmp"
    write_json(tmp, manifest)
    tmp.replace(path)
    return path
