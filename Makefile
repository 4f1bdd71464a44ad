# The two commands of the README: `make repro` (set up + rebuild everything, paper profile) and
# `make test` (set up + lint + tests). The venv is (re)installed only when pyproject.toml changed.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
# torch first, pinned: 2.13.0 is the CPU build that lies on this machine's disk; any other
# spec would pull a multi-GB CUDA build from the registry.
TORCH  := torch==2.13.0
# an index beside the configured one for torch: PyPI's Linux wheel of 2.13.0 is the CUDA build
# (several GB with its nvidia packages), so a machine without the CPU build on disk (a GitHub
# runner) says `make setup TORCH_INDEX=https://download.pytorch.org/whl/cpu`; pip should then
# take 2.13.0+cpu (PEP 440: a local version sorts above the plain one, and both meet the pin;
# not tried from here, where that index cannot be reached), and torch's dependencies, from
# whichever index pip picks, at their pinned versions
TORCH_INDEX ?=
# every package at the version the manifest and the run-cache were made with (constraints.txt)
PIN    := -c constraints.txt
RUNTIME_STAMP := $(VENV)/.mfm-runtime
DEV_STAMP     := $(VENV)/.mfm-dev

.PHONY: setup repro smoke test test-fast lint bench clean-venv constraints
.DEFAULT_GOAL := test

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(RUNTIME_STAMP): pyproject.toml constraints.txt | $(BIN)/python
	$(BIN)/pip install --quiet $(PIN) $(if $(TORCH_INDEX),--extra-index-url $(TORCH_INDEX)) $(TORCH)
	$(BIN)/pip install --quiet $(PIN) -e . --config-settings editable_mode=compat
	touch $@

$(DEV_STAMP): pyproject.toml constraints.txt $(RUNTIME_STAMP)
	$(BIN)/pip install --quiet $(PIN) -e '.[dev,dask]' --config-settings editable_mode=compat
	touch $@

setup: $(RUNTIME_STAMP)

repro: $(RUNTIME_STAMP)
	$(BIN)/mfm run --profile paper
	$(BIN)/mfm publish

smoke: $(RUNTIME_STAMP)
	$(BIN)/mfm run --profile smoke

lint: $(DEV_STAMP)
	$(BIN)/ruff check pipeline stages tests benchmarks

# the suite over the cores (pytest-xdist); tests of one session workspace share a worker
XDIST := -n auto --dist loadgroup

test: $(DEV_STAMP)
	$(BIN)/ruff check pipeline stages tests benchmarks
	$(BIN)/python -m pytest $(XDIST) $(PYTEST_ARGS)

# the inner loop: everything but the end-to-end smoke pipeline and its tests
test-fast: $(DEV_STAMP)
	$(BIN)/ruff check pipeline stages tests benchmarks
	$(BIN)/python -m pytest $(XDIST) -m "not smoke" $(PYTEST_ARGS)

bench: $(DEV_STAMP)
	$(BIN)/python benchmarks/run_all.py

clean-venv:
	rm -rf $(VENV)

# after installing newer versions on purpose: write the venv's versions as the pins (the header
# comment kept); then refresh tests/smoke_manifest.json from a smoke run
constraints: $(DEV_STAMP)
	{ grep '^#' constraints.txt; $(BIN)/pip freeze --exclude-editable \
	    | sed 's/^\(torch==[^+]*\)+.*/\1/'; } > constraints.txt.tmp
	mv constraints.txt.tmp constraints.txt
