"""Package discovery for the folder mapping in pyproject.toml.

PyPI already owns the import names ``behaviours`` and ``hardware``, so those folders
install inside our namespace (``[tool.setuptools] package-dir``). setuptools' own
discovery cannot follow such a mapping, and a hand-written list once left
``escort_robot.training`` out of the wheel; so every folder below a mapped one that
holds a ``.py`` file is a package here, and tests/test_packaging.py checks the wheel.
Everything else about the project is in pyproject.toml.
"""

import tomllib
from pathlib import Path

from setuptools import setup

ROOT = Path(__file__).resolve().parent


def mapped_packages() -> list[str]:
    mapping = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"][
        "package-dir"
    ]
    found = set()
    for package, folder in mapping.items():
        base = ROOT / folder
        for source in base.rglob("*.py"):
            parts = source.parent.relative_to(base).parts
            if "__pycache__" in parts:
                continue
            for depth in range(len(parts) + 1):  # and every folder above it
                found.add(".".join([package, *parts[:depth]]))
    return sorted(found)


setup(packages=mapped_packages())
