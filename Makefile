# Two commands on a fresh machine: `make demo` and `make test`. Both install exactly what
# requirements.lock pins (exported from uv.lock, with hashes), with the venv's own pip: a machine
# needs only python3 and make. `make lock` refreshes the lock; `make test-latest` runs the suite on
# the newest releases (not gating), so a breaking release is seen here before a user meets it.
SHELL := /bin/bash
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
LOCK := requirements.lock
SOURCES := sensorimotor/__init__.py sensorimotor/__main__.py sct_model store services adapters cli experiments tests bench docs examples
PYTHONS := 3.11 3.12 3.13
EXPORT := export --frozen --format requirements-txt --all-extras --no-emit-project

.PHONY: demo test lint typecheck unit bench clean wheel-check lock lock-check test-latest test-pythons

# A lock that changed makes the venv anew, so nothing it no longer pins stays installed.
$(STAMP): pyproject.toml $(LOCK)
	rm -rf $(VENV)
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --require-hashes --no-deps -r $(LOCK)
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/sct demo

lint: $(STAMP) lock-check
	$(VENV)/bin/ruff check $(SOURCES)
	$(VENV)/bin/ruff format --check $(SOURCES)
	$(VENV)/bin/lint-imports

typecheck: $(STAMP)
	$(VENV)/bin/mypy

unit: $(STAMP)
	$(PY) -m pytest -q -n auto --durations=15

test: lint typecheck unit

# uv.lock agrees with pyproject.toml, and requirements.lock is its export.
lock-check: $(STAMP)
	$(VENV)/bin/uv lock --check --offline --quiet
	$(VENV)/bin/uv $(EXPORT) --no-header --quiet | diff -q - <(grep -v '^#' $(LOCK) | sed '/^$$/d') >/dev/null \
	  || { echo "$(LOCK) is not the export of uv.lock: run make lock"; exit 1; }

lock: $(STAMP)
	$(VENV)/bin/uv lock --upgrade
	$(VENV)/bin/uv $(EXPORT) --quiet -o $(LOCK)

# The newest releases of everything, no lock: a warning light, not a gate.
test-latest:
	rm -rf .venv-latest
	$(PYTHON) -m venv .venv-latest
	.venv-latest/bin/pip install --quiet --upgrade pip
	.venv-latest/bin/pip install --quiet --upgrade -e '.[dev]'
	.venv-latest/bin/pip list --format freeze > .venv-latest/versions.txt
	.venv-latest/bin/ruff check $(SOURCES)
	.venv-latest/bin/ruff format --check $(SOURCES)
	.venv-latest/bin/mypy
	.venv-latest/bin/python -m pytest -q -n auto

# make test on each supported Python, one venv each: pyenv's newest 3.X where pyenv is there
# (its shims refuse a version that is not selected), else python3.X from PATH.
test-pythons:
	set -e; for v in $(PYTHONS); do \
	  py=python$$v; \
	  if command -v pyenv >/dev/null; then \
	    pv=$$(pyenv versions --bare | grep -E "^$$v\.[0-9]+$$" | sort -t. -k3 -n | tail -n 1); \
	    if [ -n "$$pv" ]; then py=$$(pyenv root)/versions/$$pv/bin/python$$v; fi; \
	  fi; \
	  echo "== Python $$v: $$py"; $(MAKE) --no-print-directory PYTHON=$$py VENV=.venv-$$v test; \
	done

wheel-check: $(STAMP)
	bash .ci/wheel-check

bench: $(STAMP)
	$(PY) bench/bench_model.py

clean:
	rm -rf $(VENV) .venv-* build *.egg-info .pytest_cache .mypy_cache .ruff_cache
