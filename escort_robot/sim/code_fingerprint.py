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
from pathlib import Path

from escort_robot.world.fingerprint import add_tree, package_dir

# The packages whose code decides a run; escort_robot.configs holds the YAML defaults.
PACKAGES = ("escort_robot", "escort_robot.behaviours", "escort_robot.hardware")
CONFIG_PACKAGE = "escort_robot.configs"


def code_fingerprint(model: Path | None = None) -> str:
    """sha256 (hex, 16 digits) over the packages' .py files, the configuration's YAML
    and, when given, the model folder's files; stable across machines and checkouts."""
    digest = hashlib.sha256()
    for name in PACKAGES:
        add_tree(digest, name, package_dir(name), "*.py")
    add_tree(digest, CONFIG_PACKAGE, package_dir(CONFIG_PACKAGE), "*.yaml")
    if model is not None:
        add_tree(digest, "model", Path(model), "*")
    return digest.hexdigest()[:16]
