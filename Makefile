# The two commands of the quick start: `make run` and `make test`. Each makes its own
# virtual environment and installs the project into it; both are quick when nothing changed.
# `make run` opens the patient app on the simulated finger, with a demo record in ./.demo
# (the folder made and filled with demo data on the first start).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
APP    := $(VENV)/.installed
DEV    := $(VENV)/.installed-dev
BENCH  := $(VENV)/.installed-bench
DEMO_DIR := .demo
RUN_ARGS ?= --db sqlite:///$(DEMO_DIR)/exo-session.db --demo --rig sim

.PHONY: run test bench clean

# The app needs only the project's own dependencies; the test tools come with `make test`.
run: $(APP)
	$(BIN)/exo-session $(RUN_ARGS)

# Lint, format and types first (seconds); then the CPU-bound tests spread over the cores (a
# module stays on one worker, so its shared fixtures run once); then the wall-clock ones, apart
# from those: they need about half a core each (mostly real time), so one per core still leaves
# each its core, as on a patient's computer. Exit 5 is "nothing selected" (PYTEST_ARGS naming a
# file of only one kind).
test: $(DEV)
	$(BIN)/ruff check --quiet .
	$(BIN)/ruff format --check --quiet .
	$(BIN)/mypy
	$(BIN)/python -m pytest -n auto --dist loadfile -m "not wall_clock" $(PYTEST_ARGS) || [ $$? -eq 5 ]
	$(BIN)/python -m pytest -n auto --dist loadfile -m wall_clock $(PYTEST_ARGS) || [ $$? -eq 5 ]

bench: $(BENCH)
	$(BIN)/python -m bench

$(BIN)/python:
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "exo-session needs Python 3.11 or newer")'
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(APP): $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install --quiet -e .
	@touch $@

$(DEV): $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	@touch $@ $(APP)

$(BENCH): $(DEV)
	$(BIN)/python -m pip install --quiet -e '.[dev,bench]'
	@touch $@

clean:
	rm -rf $(VENV) plots .pytest_cache $(DEMO_DIR)
