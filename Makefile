# ShapeSense top-level Makefile. `make test` and `make demo` work on a fresh clone.
VENV   := .venv
BIN    := $(VENV)/bin
PY     := $(BIN)/python
PORT   ?= /dev/ttyACM0

.PHONY: setup test test-python test-firmware lint format firmware flash demo bench clean help

help:
	@echo "make setup | test | lint | firmware | flash PORT=... | demo | bench | clean"

setup:
	@bash tools/setup.sh

## test: everything: Python tests (incl. firmware-in-the-loop in simavr) and the firmware's native tests.
test: setup
	$(MAKE) -C firmware test
	$(PY) -m pytest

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

clean:
	$(MAKE) -C firmware clean
	rm -rf build dist *.egg-info .pytest_cache .ruff_cache .hypothesis bench/results
	find . -name __pycache__ -not -path './.venv/*' -prune -exec rm -rf {} +
