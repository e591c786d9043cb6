# The two commands the README opens with: `make demo` and `make test`.
# Both set up .venv from this project's own files first (idempotent).
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp

.PHONY: setup demo test lint typecheck pytest bench wheel-smoke clean

$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)

demo: setup
	$(VENV)/bin/escort-robot demo --out runs/demo

lint: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

typecheck: setup
	$(PY) tools/typecheck.py

pytest: setup
	$(VENV)/bin/pytest

test: lint typecheck pytest

# Build the wheel, install it in a fresh venv, run every command's --help and a smoke
# test from outside the checkout (what an editable install would hide).
wheel-smoke: setup
	DEV_PYTHON=$(abspath $(PY)) .ci/wheel-smoke

bench: setup
	$(VENV)/bin/escort-robot bench control --json runs/bench/control.json

clean:
	rm -rf $(VENV) .typecheck .mypy_cache .ruff_cache .pytest_cache
