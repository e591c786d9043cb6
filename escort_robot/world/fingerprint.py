"""Which world rendered a dataset: a digest of the code and configuration behind its frames.

Two renders with the same seed hold the same frames only if the world that drew them is
the same: a change to the crowd, the renderer or a venue moves every figure measured on a
render, though no model changed (the shipped model's AP50 0.718 on an older render of the
test split is 0.709 on today's). A dataset render writes this digest into its manifest's
``generator``, and ``escort-robot eval`` copies that into its JSON, so two evaluations say
whether they saw the same frames.
"""

from __future__ import annotations

import hashlib
import importlib
from pathlib import Path
from typing import Any

# The world's own package and the configuration's YAML (the venues it draws from).
SOURCES = (("escort_robot.world", "*.py"), ("escort_robot.configs", "*.yaml"))


def world_fingerprint() -> str:
    """sha256 (hex, 16 digits) over the world package's .py files and the configuration's
    YAML, by relative path; stable across machines and checkouts."""
    digest = hashlib.sha256()
    for name, pattern in SOURCES:
        add_tree(digest, name, package_dir(name), pattern)
    return digest.hexdigest()[:16]


def package_dir(name: str) -> Path:
    """The folder of the package ``name`` (imported)."""
    module = importlib.import_module(name)
    paths = list(getattr(module, "__path__", []))
    if not paths:
        raise RuntimeError(f"{name} is not a package with a folder")
    return Path(paths[0])


def add_tree(digest: Any, label: str, root: Path, pattern: str) -> None:
    """Feed ``digest`` every file under ``root`` matching ``pattern``, in path order: its
    path relative to ``root`` (under ``label``) and its bytes; __pycache__ left out."""
    for path in sorted(p for p in root.rglob(pattern) if p.is_file()):
        rel = path.relative_to(root)
        if "__pycache__" in rel.parts:
            continue
        digest.update(f"{label}/{rel.as_posix()}\0".encode())
        digest.update(path.read_bytes())
        digest.update(b"\0")
