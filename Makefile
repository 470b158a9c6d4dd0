# The two entry points of the README: `make run` (main job) and `make test` (lint, types, tests).
# Both create the virtual environment on first use, so a fresh clone needs nothing else.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test lint typecheck pytest browser bench clean

NATIVE := $(wildcard mpm_ros/core/native/*.cpp mpm_ros/core/native/*.hpp)

# The build requirements (pyproject.toml) first, then the package without build isolation: the
# compiled kernel links against the very pinocchio/coal libraries the venv runs with.
$(STAMP): setup.py setup.cfg package.xml pyproject.toml $(NATIVE)
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet $$($(BIN)/python -c "import tomllib; print(' '.join(tomllib.load(open('pyproject.toml', 'rb'))['build-system']['requires']))")
	$(BIN)/pip install --quiet --no-build-isolation -e '.[test,viz,bench,operator]'
	touch $(STAMP)

# Starts the node and the operator page, asks for postures, draws them, prints the page's URL
# and serves until Ctrl-C.
run: $(STAMP)
	$(BIN)/mpm-demo --png suggestions.png --operator

# The browser tests use Debian's chromium (playwright drives it; it downloads no browser).
# Installed here when missing and possible (root with apt-get, as CI is); otherwise those tests
# are skipped and say how to enable them.
browser:
	@if command -v chromium >/dev/null 2>&1; then :; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
		echo 'installing chromium for the browser tests (apt-get)'; \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium; \
	else \
		echo 'chromium is missing and cannot be installed here (not root or no apt-get):' \
		     'the browser tests will be skipped; enable them with: sudo apt-get install chromium'; \
	fi

# ruff (style), then the import contracts of .importlinter (the layers; no ROS in the core).
lint: $(STAMP)
	$(BIN)/ruff check mpm_ros test urdf setup.py
	$(BIN)/lint-imports --no-logo --no-cache

typecheck: $(STAMP)
	$(BIN)/mypy mpm_ros

# The tests on every core (pytest-xdist: each worker reserves its own ROS domain, see
# test/conftest.py). loadscope runs each module whole on one worker, so its module fixtures
# (a node, the browser and its page) are built once; worksteal split modules between workers
# and built the browser tests' page three times. The modules come longest first (conftest's
# LONGEST_FIRST, not xdist's order by test count). The slowest tests are listed at the end.
PYTEST_WORKERS ?= auto
pytest: $(STAMP) browser
	$(BIN)/python -m pytest -q -n $(PYTEST_WORKERS) --dist loadscope --no-loadscope-reorder \
		--durations=30

# mypy runs beside the tests (without its cache, on a fresh clone, it takes about 20 s of CPU);
# its one line of verdict may land among pytest's dots.
test: lint
	$(MAKE) --no-print-directory -j2 typecheck pytest

clean:
	rm -rf $(VENV) *.egg-info .pytest_cache .mypy_cache .ruff_cache
