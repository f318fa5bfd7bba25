# The two commands of the README. Both create .venv if missing and install the
# locked dependencies (requirements.lock) before they run.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
PYTEST_ARGS ?=

.PHONY: demo test lint install clean system-deps

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

# Re-install only when the lock or the project metadata changed.
$(STAMP): requirements.lock pyproject.toml | $(BIN)/python
	$(BIN)/pip install --quiet -r requirements.lock
	$(BIN)/pip install --quiet --no-deps --no-build-isolation -e .
	touch $(STAMP)

install: $(STAMP)

# System packages the tests need (headless Chromium for the dashboard tests,
# OSMesa for MuJoCo offscreen rendering). Idempotent, skipped when present.
system-deps:
	@bash .ci/system-deps.sh

demo: install
	$(BIN)/hdt demo

lint: install
	$(BIN)/ruff check .

test: install system-deps lint
	$(BIN)/python -m pytest $(PYTEST_ARGS)

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache build *.egg-info
