# Two commands: `make demo` (the main job) and `make test` (ruff + the test suite).
# Each creates .venv and installs the package on first use; later runs reuse it.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.cogrun-installed

export MUJOCO_GL ?= egl

.PHONY: demo test lint bench install clean

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -c constraints.txt -e ".[dev]"
	touch $(STAMP)

install: $(STAMP)

# runtime learning on forest-nav/vehicle (configs/demo.yaml): about 10 minutes on 2 cores; the
# run folder (metrics, plots, recordings/) is runs/demo-<date>-<time>
demo: $(STAMP)
	$(BIN)/cogrun train --config configs/demo.yaml --run-dir runs/demo-$$(date +%Y%m%d-%H%M%S)

lint: $(STAMP)
	$(BIN)/ruff check cogrun tests examples benchmarks

# the suite runs on every core (pytest-xdist), a test module's tests on one worker so a
# module's shared fixture (the experiments at their --quick size) runs once
test: lint
	$(BIN)/python -m pytest -q tests cogrun --doctest-modules --durations=20 \
		-n auto --dist loadscope

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_sampler.py
	$(BIN)/python benchmarks/bench_coordinator.py
	$(BIN)/python benchmarks/bench_envs.py
	$(BIN)/python benchmarks/bench_runtime.py
	$(BIN)/python benchmarks/bench_checkpoint.py
	$(BIN)/python benchmarks/bench_ros2.py

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
