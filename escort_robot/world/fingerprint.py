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

# The world's own package and the configuration's YAML (the venues it draws from).
SOURCES = (("escort_robot.world", "*.py"), ("escort_robot.configs", "*.yaml"))


def world_fingerprint() -> str:
    """sha256 (hex, 16 digits) over the world package's .py files and the configuration's
    YAML, by relative path; stable across machines and checkouts."""
    digest = hashlib.sha256()
    for name, pattern in SOURCES:
        root = Path(next(iter(importlib.import_module(name).__path__)))
        for path in sorted(p for p in root.rglob(pattern) if p.is_file()):
            rel = path.relative_to(root)
            if "__pycache__" in rel.parts:
                continue
            digest.update(f"{name}/{rel.as_posix()}\0".encode())
            digest.update(path.read_bytes())
            digest.update(b"\0")
    return digest.hexdigest()[:16]
