# The two set-up commands of the README: `make run` and `make test`.
# Each creates the virtual environment on first use. `make run` installs only what a run
# needs (the project's dependencies); `make test` adds the extras the tests use (test, ray, gym;
# test brings the live view's foxglove-sdk and a WebSocket client, and pytest-xdist: the suite runs on
# two worker processes, one per core of the CI machine). It runs every tier but the studies
# (tests/README.md) and prints the 25 slowest tests, so that each CI log records what is slow.
# Sizes: README.
VENV ?= .venv
PY := $(VENV)/bin/python
PYTHON ?= python3

$(VENV)/.venv:
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	touch $@

$(VENV)/.installed-run: pyproject.toml $(VENV)/.venv
	$(PY) -m pip install --quiet -e .
	touch $@

$(VENV)/.installed-test: pyproject.toml $(VENV)/.venv
	$(PY) -m pip install --quiet -e ".[test,ray,gym]"
	touch $@

.PHONY: run test bench
run: $(VENV)/.installed-run
	MUJOCO_GL=egl $(VENV)/bin/rain-twin scenario gap_passage

test: $(VENV)/.installed-test
	MUJOCO_GL=egl $(PY) -m pytest -m "not studies" -n 2 --durations=25

bench: $(VENV)/.installed-test
	MUJOCO_GL=egl $(PY) benchmarks/bench_physics.py
	MUJOCO_GL=egl $(PY) benchmarks/bench_loop.py
	MUJOCO_GL=egl $(PY) benchmarks/bench_vision.py
	MUJOCO_GL=egl $(PY) benchmarks/bench_sweep.py
