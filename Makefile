# The two set-up commands of the README: `make run` and `make test`.
# Each creates the virtual environment on first use and installs the project into it.
VENV ?= .venv
PY := $(VENV)/bin/python
PYTHON ?= python3

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[test,ray,gym]"
	touch $@

.PHONY: run test bench
run: $(VENV)/.installed
	MUJOCO_GL=egl $(VENV)/bin/rain-twin scenario gap_passage

test: $(VENV)/.installed
	MUJOCO_GL=egl $(PY) -m pytest -m "not slow"

bench: $(VENV)/.installed
	MUJOCO_GL=egl $(PY) benchmarks/bench_physics.py
	MUJOCO_GL=egl $(PY) benchmarks/bench_loop.py
	MUJOCO_GL=egl $(PY) benchmarks/bench_vision.py
	MUJOCO_GL=egl $(PY) benchmarks/bench_sweep.py
