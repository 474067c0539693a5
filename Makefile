# The two set-up commands of the README: `make run` and `make test`.
# Each creates the virtual environment on first use. `make run` installs only what a run
# needs (the project's dependencies); `make test` adds the extras the tests use (test, ray, gym;
# test brings the live view's foxglove-sdk and a WebSocket client, and pytest-xdist: the suite runs on
# two worker processes, one per core of the CI machine). It runs every tier but the studies
# (tests/README.md) and prints the 25 slowest tests, so that each CI log records what is slow.
# Before the tests it builds the compiled copy of `make fast` (below: the fast extra, mypy), which
# tests/system/test_fast_build.py compares with the interpreted code; the tests run the latter.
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

$(VENV)/.installed-fast: pyproject.toml $(LOCK) $(VENV)/.venv
	$(PY) -m pip install --quiet -c $(LOCK) -e ".[fast]"
	touch $@

# `make fast`: the optional compiled build. mypyc compiles the hot modules of the scheduler, the
# firmware and the hardware models (FAST_MODULES, the hottest in a profile of a truth run; the rest
# stay interpreted, docs/design/layout.md says why) into build/fast, beside a copy of the package,
# so that only `PYTHONPATH=build/fast` runs it: .venv and `make run` keep the interpreted code.
# The compile reruns only when a compiled module changed; the copy of the rest follows src/.
FAST := build/fast
FAST_MODULES := sim/scheduler sim/contiki sim/timer psoc/psoc_apf psoc/psoc_motor \
	tmote/main_process hardware/ir hardware/radio hardware/i2c hardware/tmote hardware/motor
FAST_SOURCES := $(FAST_MODULES:%=src/rain_twin/%.py)
PACKAGE_FILES := $(shell find src/rain_twin models -name '*.py' -o -name '*.toml' -o -name '*.xml')

define fast-copy
	mkdir -p $(FAST)/rain_twin/models
	cp -R src/rain_twin/. $(FAST)/rain_twin/
	cp -R models/. $(FAST)/rain_twin/models/
	find $(FAST)/rain_twin -name __pycache__ -prune -exec rm -rf {} +
endef

$(FAST)/.compiled: $(FAST_SOURCES) $(VENV)/.installed-fast
	$(fast-copy)
	cd $(FAST) && $(abspath $(PY)) -m mypyc --follow-imports=silent --disable-error-code import-untyped \
	  $(FAST_MODULES:%=rain_twin/%.py) > mypyc.log 2>&1 || { tail -30 mypyc.log; exit 1; }
	touch $@

$(FAST)/.copied: $(PACKAGE_FILES) $(FAST)/.compiled
	$(fast-copy)
	touch $@

.PHONY: run test bench lock fast
fast: $(VENV)/.installed-run $(FAST)/.copied
run: $(VENV)/.installed-run
	MUJOCO_GL=egl $(VENV)/bin/rain-twin scenario gap_passage

test: $(VENV)/.installed-test $(FAST)/.copied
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
	.lock-venv/bin/python -m pip install --quiet ".[test,ray,gym,live,peers,fast]"
	( echo "# Tested versions of every dependency (CPython 3.11, Linux x86-64): make run and make test install"; \
	  echo "# with -c constraints.txt. Refresh: make lock (resolves pyproject.toml's ranges afresh)."; \
	  .lock-venv/bin/python -m pip freeze --exclude rain-twin ) > $(LOCK)
	rm -rf .lock-venv
