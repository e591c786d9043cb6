"""Suite-wide: the suite never depends on what this machine has fetched.

The shipped model fuses a real-image detector that `escort-robot models fetch` puts in
the model store; whether a machine has run that must not change what a test sees. Every
test therefore starts with an empty store (ESCORT_ROBOT_MODELS), so the dense head runs
alone, unless it asks for the real store with the ``fetched_models`` fixture (skipped
where nothing was fetched) or installs a fake detector (tests/perception/conftest.py).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from escort_robot.perception.supply import STORE_ENV, is_fetched, store_dir

_REAL_STORE = store_dir()


@pytest.fixture(autouse=True)
def _empty_model_store(tmp_path_factory: pytest.TempPathFactory, monkeypatch) -> None:
    monkeypatch.setenv(STORE_ENV, str(tmp_path_factory.getbasetemp() / "empty-model-store"))


@pytest.fixture
def fetched_models(monkeypatch) -> Path:
    """The machine's real model store, with the real-image detector in it (else skip)."""
    if not is_fetched("ssdlite-person", _REAL_STORE):
        pytest.skip("the real-image detector is not fetched (escort-robot models fetch)")
    monkeypatch.setenv(STORE_ENV, str(_REAL_STORE))
    return _REAL_STORE
