"""Where the package's trained default EscortE model lives (no torch needed to ask)."""

from __future__ import annotations

from pathlib import Path

SHIPPED_MODEL_DIR = Path(__file__).resolve().parent / "models" / "default"


def shipped_model() -> Path | None:
    """The shipped model folder, or None when this installation has none."""
    return SHIPPED_MODEL_DIR if (SHIPPED_MODEL_DIR / "model.json").is_file() else None


def resolve_model(arg: Path | str | None) -> Path | None:
    """A ``--model`` argument: a folder, "default" for the shipped model, or None (the
    shipped model when there is one)."""
    if arg is None or str(arg) == "default":
        return shipped_model()
    return Path(arg)
