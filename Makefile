# The two entry points of the README: `make run` (main job) and `make test` (lint, types, tests).
# Both create the virtual environment on first use, so a fresh clone needs nothing else.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test lint typecheck pytest bench clean

$(STAMP): setup.py setup.cfg package.xml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test,viz,bench]'
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/mpm-demo --png suggestions.png

lint: $(STAMP)
	$(BIN)/ruff check mpm_ros test urdf setup.py

typecheck: $(STAMP)
	$(BIN)/mypy mpm_ros

pytest: $(STAMP)
	$(BIN)/python -m pytest -q

test: lint typecheck pytest

clean:
	rm -rf $(VENV) *.egg-info .pytest_cache .mypy_cache .ruff_cache
