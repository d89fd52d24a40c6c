# ShapeSense top-level Makefile. `make test` and `make demo` work on a fresh clone.
VENV   := .venv
BIN    := $(VENV)/bin
PY     := $(BIN)/python
PORT   ?= /dev/ttyACM0

# Python caches compiled bytecode (and pytest its assertion rewrites) in __pycache__ even where the environment
# says not to: without it every test session and every `shapesense` subprocess recompiles the project (~5 s a session).
unexport PYTHONDONTWRITEBYTECODE

.PHONY: setup test test-fast test-python test-firmware lint format firmware flash demo bench base-model clean help

help:
	@echo "make setup | test | test-fast | test-python | test-firmware | lint | firmware | flash PORT=... | demo | bench | base-model | clean"

setup:
	@bash tools/setup.sh

# Every test target runs pytest with one torch thread per process: the tests' own background work
# (tests/conftest.py), the subprocesses they start and test-fast's second worker hold the other core, and two
# threads that wait on a busy core spin (an MLP fit ran 6 times slower here with two threads beside one busy
# process than with one).
PYTEST := OMP_NUM_THREADS=1 $(PY) -m pytest
# `make test` runs the files on pytest-xdist workers, one file per worker at a time (module fixtures and the
# files' background work stay in one process), longest files first (tests/conftest.py, LONGEST_FIRST). One more
# worker than cores: the tests wait on real-time streams, simavr and renderers a third of the time (DECISIONS.md).
TEST_WORKERS ?= $(shell echo $$(( $$(nproc) + 1 )))
PARALLEL := -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder

## test: everything: Python tests (incl. firmware-in-the-loop in simavr) and the firmware's native tests.
test: setup
	$(MAKE) -C firmware test all harness
	$(PYTEST) $(PARALLEL)

## test-fast: the edit loop (under a minute): Python tests without simavr (`firmware`) or `slow` ones (training, fitting,
## rendering, real-time daemon runs, the browser), on both cores (pytest-xdist), stop at the first failure.
test-fast: setup
	$(PYTEST) -x -q -n 2 --dist worksteal -m "not firmware and not slow"

## test-python / test-firmware: the two halves of `make test`.
test-python: setup
	$(PYTEST) $(PARALLEL) -m "not firmware"

test-firmware: setup
	$(MAKE) -C firmware test all harness
	$(PYTEST) $(PARALLEL) -m firmware

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: setup
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

firmware: setup
	$(MAKE) -C firmware all size

flash: firmware
	$(MAKE) -C firmware flash PORT=$(PORT)

demo: setup
	$(BIN)/shapesense demo $(DEMO_ARGS)

bench: setup
	$(BIN)/shapesense bench --out bench/results

## base-model: regenerates the shipped models/base from twin array a (the paper's setting; about 25 min on 2 cores).
base-model: setup
	$(BIN)/shapesense sim dataset --array a --samples 12850 --seed 1 --out build/data/a.npz
	$(BIN)/shapesense train --data build/data/a.npz --out build/base --preset paper
	$(BIN)/shapesense sim jig-reference --base build/base
	rm -f build/base/checkpoint.pt && rm -rf models/base && cp -r build/base models/base

clean:
	$(MAKE) -C firmware clean
	rm -rf build dist *.egg-info .pytest_cache .ruff_cache .hypothesis bench/results
	find . -name __pycache__ -not -path './.venv/*' -prune -exec rm -rf {} +
