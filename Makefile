# The two commands of the quick start: `make run` and `make test`. Each makes its own
# virtual environment and installs the project into it; both are quick when nothing changed.
# `make run` opens the patient app on the simulated finger, with a demo record in ./.demo
# (the folder made and filled with demo data on the first start).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
APP    := $(VENV)/.installed
DEV    := $(VENV)/.installed-dev
# One resolution of every dependency, with hashes, for every platform and Python 3.11+ (uv's
# universal resolution): the app's alone for `make run`, the app's with the test and bench
# tools for `make test`, the same versions in both. pyproject.toml keeps the ranges; `make lock`
# resolves again (LOCK_ARGS=--upgrade for the newest the ranges allow) and runs the suite on it.
APP_LOCK := requirements/app.txt
DEV_LOCK := requirements/dev.txt
UV_LOCK  := requirements/uv.txt
LOCK_ARGS ?=
INSTALL := $(BIN)/python -m pip install --quiet
UV_INSTALL := $(BIN)/uv pip install --quiet --python $(BIN)/python --compile-bytecode
COMPILE := $(BIN)/uv pip compile --quiet --universal --fork-strategy fewest --generate-hashes --python-version 3.11 \
	--custom-compile-command "make lock"
# The project's own modules compiled to bytecode, as the install compiles the packages: where the
# environment forbids writing it (PYTHONDONTWRITEBYTECODE=1, as on this project's CI machines),
# every program would compile them again at its start (about 0.3 s each, and the suite starts
# hundreds). Incremental: only what changed since.
COMPILE_OWN := $(BIN)/python -m compileall -q -j 0 app db exo_driver protocols
DEMO_DIR := .demo
RUN_ARGS ?= --db sqlite:///$(DEMO_DIR)/exo-session.db --demo --rig sim

.PHONY: run test bench lock clean

# The app needs only the project's own dependencies; the test tools come with `make test`.
run: $(APP)
	@$(COMPILE_OWN)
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
	$(COMPILE_OWN) tests bench
	$(BIN)/python -m pytest -n auto --dist loadfile -m "not wall_clock" $(PYTEST_ARGS) || [ $$? -eq 5 ]
	$(BIN)/python -m pytest -n auto --dist loadfile -m wall_clock $(PYTEST_ARGS) || [ $$? -eq 5 ]

bench: $(DEV)
	$(BIN)/python -m bench

# Resolve the locks again, install them and run the whole suite on them: commit requirements/
# only when it is green.
lock: $(BIN)/uv
	$(COMPILE) requirements/uv.in -o $(UV_LOCK)
	$(COMPILE) --extra dev --extra bench $(LOCK_ARGS) pyproject.toml requirements/tools.in -o $(DEV_LOCK)
	$(COMPILE) -c $(DEV_LOCK) pyproject.toml requirements/tools.in -o $(APP_LOCK)
	$(MAKE) test

$(BIN)/python:
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "exo-session needs Python 3.11 or newer")'
	$(PYTHON) -m venv $(VENV)

# uv, the installer of the locks: one hashed wheel by pip (uv.in says why uv).
$(BIN)/uv: $(BIN)/python $(UV_LOCK)
	$(INSTALL) --require-hashes -r $(UV_LOCK)
	@touch $@

# The locked packages (every one pinned and hashed, or the install refuses), compiled to bytecode
# as pip would (the environment may forbid writing it later), then the project itself over them
# without resolving anything again; `pip check` fails if the lock misses what pyproject.toml
# asks for (run `make lock`).
define install_locked
	$(UV_INSTALL) --require-hashes -r $(1)
	$(UV_INSTALL) --no-deps --no-build-isolation -e .
	$(BIN)/python -m pip check
endef

$(APP): $(BIN)/uv pyproject.toml $(APP_LOCK)
	$(call install_locked,$(APP_LOCK))
	@touch $@

$(DEV): $(BIN)/uv pyproject.toml $(DEV_LOCK)
	$(call install_locked,$(DEV_LOCK))
	@touch $@ $(APP)

clean:
	rm -rf $(VENV) plots .pytest_cache $(DEMO_DIR)
