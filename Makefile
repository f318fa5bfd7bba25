# The two commands of the README. Both create .venv if missing and install the
# locked dependencies (requirements.lock) before they run.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
PYTEST_ARGS ?=

# Build tools at the lock's versions, before anything else: a fresh venv's own setuptools is too old
# for pyproject's `license = "Apache-2.0"` (needs >= 77), and the editable install builds without isolation.
BUILD_TOOLS = $(shell grep -E '^(pip|setuptools|wheel)==' requirements.lock)

# torch: the CPU build by default on Linux, where PyPI's default is a multi-GB CUDA build the lock does
# not pin: torch alone from PyTorch's CPU wheel index (its dependencies are in the lock). A GPU user
# opts in with another index, whose build comes with its CUDA libraries (on an existing venv: make clean first):
#   make install TORCH_INDEX=https://download.pytorch.org/whl/cu128
#   make install TORCH_INDEX=            (PyPI's default build: CUDA on Linux, CPU elsewhere)
TORCH_CPU_INDEX := https://download.pytorch.org/whl/cpu
TORCH_INDEX ?= $(if $(filter Linux,$(shell uname -s)),$(TORCH_CPU_INDEX))
TORCH = $(shell grep -E '^torch==' requirements.lock)
TORCH_FROM = $(if $(TORCH_INDEX),--index-url $(TORCH_INDEX)) $(if $(filter $(TORCH_CPU_INDEX),$(TORCH_INDEX)),--no-deps)

.PHONY: demo test lint install clean system-deps detector

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet $(BUILD_TOOLS)

# Re-install only when the lock or the project metadata changed.
$(STAMP): requirements.lock pyproject.toml | $(BIN)/python
	$(BIN)/pip install --quiet $(TORCH_FROM) $(TORCH)
	$(BIN)/pip install --quiet -r requirements.lock
	$(BIN)/pip install --quiet --no-deps --no-build-isolation -e .
	touch $(STAMP)

# Compile the planner's, the object estimator's and the lifter stream's numba kernels and build the object
# codebooks once, into their caches (docs/deployment.md: "The first start compiles"), as the image does at
# build time: from empty caches the services do it at start, and the first `hdt demo` spent most of its run
# waiting for it. numba keys its cache by source file, so this reruns when a file with kernels changes.
WARM    := $(VENV)/.warmed-up
KERNEL_SOURCES := $(wildcard hdt_service/sim/*.py hdt_service/sim/human/*.py hdt_service/planning/*.py \
                             hdt_service/perception/objects/*.py hdt_service/perception/lifter/*.py \
                             hdt_service/services/*.py)
$(WARM): $(STAMP) $(KERNEL_SOURCES)
	$(BIN)/hdt warm-up
	touch $(WARM)

install: $(STAMP) $(WARM)

# The live detector's own environment (hdt-detect, MediaPipe Pose): mediapipe 0.10.21 pins numpy<2, so it
# cannot live in .venv. About 3 min and 1 GB the first time; re-installs when its lock or pyproject changes.
# The project goes in with --no-deps: the detector imports only numpy, OpenCV, mediapipe and the bus.
DET_VENV  := .venv-detector
DET_STAMP := $(DET_VENV)/.installed
$(DET_STAMP): requirements-detector.lock pyproject.toml
	$(PY) -m venv $(DET_VENV)
	$(DET_VENV)/bin/python -m pip install --quiet $(BUILD_TOOLS)
	$(DET_VENV)/bin/pip install --quiet -r requirements-detector.lock
	$(DET_VENV)/bin/pip install --quiet --no-deps --no-build-isolation -e .
	touch $(DET_STAMP)

detector: $(DET_STAMP)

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
	rm -rf $(VENV) $(DET_VENV) .pytest_cache .ruff_cache build *.egg-info
