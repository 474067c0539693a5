# The two set-up commands of the README: `make run` and `make test`.
# Each creates the virtual environment on first use. `make run` installs only what a run
# needs (the project's dependencies); `make test` adds the extras the tests use (test, ray, gym;
# test brings the live view's foxglove-sdk and a WebSocket client, and pytest-xdist: the suite runs on
# two worker processes, one per core of the CI machine). It runs every tier but the studies
# (tests/README.md) and prints the 25 slowest tests, so that each CI log records what is slow.
# Sizes: README.
# Both install from constraints.txt, the versions every dependency was tested at (CPython 3.11,
# Linux x86-64), so the same seed gives the same bytes on another machine's install too.
# `make lock` refreshes it: pyproject.toml's ranges resolved afresh in a throwaway venv.
VENV ?= .venv
LOCK := constraints.txt
PY := $(VENV)/bin/python
PYTHON ?= python3

$(VENV)/.venv:
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	touch $@

$(VENV)/.installed-run: pyproject.toml $(LOCK) $(VENV)/.venv
	$(PY) -m pip install --quiet -c $(LOCK) -e .
	touch $@

$(VENV)/.installed-test: pyproject.toml $(LOCK) $(VENV)/.venv
	$(PY) -m pip install --quiet -c $(LOCK) -e ".[test,ray,gym]"
	touch $@

.PHONY: run test bench lock
run: $(VENV)/.installed-run
	MUJOCO_GL=egl $(VENV)/bin/rain-twin scenario gap_passage

test: $(VENV)/.installed-test
	$(VENV)/bin/ruff check src tests benchmarks examples
	MUJOCO_GL=egl $(PY) -m pytest -m "not studies" -n 2 --dist worksteal --durations=25

bench: $(VENV)/.installed-test
	MUJOCO_GL=egl $(PY) benchmarks/bench_physics.py
	MUJOCO_GL=egl $(PY) benchmarks/bench_loop.py
	MUJOCO_GL=egl $(PY) benchmarks/bench_vision.py
	MUJOCO_GL=egl $(PY) benchmarks/bench_sweep.py

# Refresh constraints.txt: every extra the project declares, resolved to today's newest versions
# inside pyproject.toml's ranges, frozen. Run `make test` after it and commit both if it passes.
lock:
	rm -rf .lock-venv
	$(PYTHON) -m venv .lock-venv
	.lock-venv/bin/python -m pip install --quiet --upgrade pip
	.lock-venv/bin/python -m pip install --quiet ".[test,ray,gym,live,peers]"
	( echo "# Tested versions of every dependency (CPython 3.11, Linux x86-64): make run and make test install"; \
	  echo "# with -c constraints.txt. Refresh: make lock (resolves pyproject.toml's ranges afresh)."; \
	  .lock-venv/bin/python -m pip freeze --exclude rain-twin ) > $(LOCK)
	rm -rf .lock-venv
