"""escort-robot: onboard software that leads a person through a crowded venue.

Dependency arrows point one way: ``types`` and ``clock`` at the bottom; ``behaviours``
pure; ``perception``, ``tracking``, ``motion`` and ``hardware`` independent of each
other; ``runtime`` wires them; only the command line and tests import ``runtime``.
The import contracts in pyproject.toml keep it so (``make lint``; docs/architecture.md).
"""

from pathlib import Path as _Path

from escort_robot._source_tree import install_if_checkout as _install_if_checkout

# The one version string: pyproject.toml reads it (dynamic version), so do the wheel's
# metadata and `escort-robot --version`.
__version__ = "0.1.0"

_install_if_checkout(_Path(__file__).resolve().parent)
