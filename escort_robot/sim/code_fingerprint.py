"""Which code (and model) a long experiment ran on: a digest of what decides its runs.

A fuzz of 100 network escorts spans sessions (``sim --fuzz --resume``); its rows only
make one fuzz if every session ran the same controller, world and model. The digest
covers every Python file of the installed packages (``escort_robot`` and the two
folders it maps in, ``behaviours`` and ``hardware``), the shipped configuration's YAML,
and, for a run with a model, the model folder's files. Comments and docs count too (a
digest of files, not of behaviour): a change anywhere in them reads as other code.
"""

from __future__ import annotations

import hashlib
import importlib
from pathlib import Path
from typing import Any

# The packages whose code decides a run; escort_robot.configs holds the YAML defaults.
PACKAGES = ("escort_robot", "escort_robot.behaviours", "escort_robot.hardware")
CONFIG_PACKAGE = "escort_robot.configs"


def code_fingerprint(model: Path | None = None) -> str:
    """sha256 (hex, 16 digits) over the packages' .py files, the configuration's YAML
    and, when given, the model folder's files; stable across machines and checkouts."""
    digest = hashlib.sha256()
    for name in PACKAGES:
        _add_tree(digest, name, _package_dir(name), "*.py")
    _add_tree(digest, CONFIG_PACKAGE, _package_dir(CONFIG_PACKAGE), "*.yaml")
    if model is not None:
        _add_tree(digest, "model", Path(model), "*")
    return digest.hexdigest()[:16]


def _package_dir(name: str) -> Path:
    module = importlib.import_module(name)
    paths = list(getattr(module, "__path__", []))
    if not paths:
        raise RuntimeError(f"{name} is not a package with a folder")
    return Path(paths[0])


def _add_tree(digest: Any, label: str, root: Path, pattern: str) -> None:
    for path in sorted(p for p in root.rglob(pattern) if p.is_file()):
        rel = path.relative_to(root)
        if "__pycache__" in rel.parts:
            continue
        digest.update(f"{label}/{rel.as_posix()}\0".encode())
        digest.update(path.read_bytes())
        digest.update(b"\0")
