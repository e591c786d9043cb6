"""escort-robot: onboard software that leads a person through a crowded venue.

Dependency arrows point one way: ``types`` and ``clock`` at the bottom; ``behaviours``
pure; ``perception``, ``tracking``, ``motion`` and ``hardware`` independent of each
other; ``runtime`` wires them; only the command line and tests import ``runtime``.
The import contracts in pyproject.toml keep it so (``make lint``; docs/architecture.md).
"""

__version__ = "0.1.0"
