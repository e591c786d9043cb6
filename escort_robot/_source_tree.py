"""Run from a source checkout's root: find the folders that install inside our namespace.

``behaviours``, ``hardware`` and ``config`` install as ``escort_robot.behaviours``,
``escort_robot.hardware`` and ``escort_robot.configs`` (pyproject.toml's package-dir:
PyPI owns the plain names). ``python -m escort_robot`` or ``python -m pytest`` in the
repository root puts the root first on ``sys.path``, so this folder is imported from
there, ahead of any installed copy, and those three are not inside it. This finder,
last on ``sys.meta_path``, answers for them from the checkout; an installed wheel has
no pyproject.toml beside it and never installs the finder.
"""

from __future__ import annotations

import importlib.util
import sys
from collections.abc import Sequence
from importlib.machinery import ModuleSpec
from pathlib import Path
from types import ModuleType

# Must equal [tool.setuptools] package-dir (tests/test_packaging.py checks it).
MAPPED_FOLDERS = {
    "escort_robot.behaviours": "behaviours",
    "escort_robot.hardware": "hardware",
    "escort_robot.configs": "config",
}


class SourceTreeFinder:
    """A meta path finder for :data:`MAPPED_FOLDERS` below one checkout's root."""

    def __init__(self, root: Path) -> None:
        self.root = root

    def find_spec(
        self, fullname: str, path: Sequence[str] | None = None, target: ModuleType | None = None
    ) -> ModuleSpec | None:
        folder = MAPPED_FOLDERS.get(fullname)
        if folder is None:
            return None
        package = self.root / folder
        return importlib.util.spec_from_file_location(
            fullname, package / "__init__.py", submodule_search_locations=[str(package)]
        )


def install_if_checkout(package_dir: Path) -> None:
    root = package_dir.parent
    if not (root / "pyproject.toml").is_file():
        return  # an installed copy: the wheel has everything inside escort_robot/
    if not all((root / f / "__init__.py").is_file() for f in MAPPED_FOLDERS.values()):
        return
    if not any(isinstance(f, SourceTreeFinder) for f in sys.meta_path):
        sys.meta_path.append(SourceTreeFinder(root))
