# One entry point for people and CI. A change of the compiled cycle (rig/loop/_fastcycle.c)
# reinstalls, which rebuilds it. `make demo` and `make test` each set up
# the virtual environment first (python3 -m venv + pip), so both work on a
# fresh machine.
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: setup demo test test-fast lint bench clean

$(STAMP): pyproject.toml setup.py rig/loop/_fastcycle.c
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check --upgrade pip
	$(PY) -m pip install --quiet --disable-pip-version-check -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)

demo: setup
	$(VENV)/bin/gimbal-rig demo

lint: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy
	$(VENV)/bin/lint-imports

test: lint
	$(PY) -m pytest

# while developing: the unit tests, without the whole-system ones marked slow
# (sessions, processes, real time, acceptance, qemu); `make test` runs all
test-fast: setup
	$(PY) -m pytest -m "not slow" -q

bench: setup
	for b in benchmarks/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .mypy_cache .ruff_cache .hypothesis
