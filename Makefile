# mbwpipe: `make` sets up and runs the paper pipeline on the default rig;
# `make test` sets up and runs the whole test suite; `make fsm [FSM_DATA=DIR]` runs the fine steering mirror
# benchmark end to end (the data: ../shared/data/fsm-benchmark beside the repository unless FSM_DATA says).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp
# compiled model kernels are cached here (git-ignored)
export MBWPIPE_CACHE_DIR ?= $(CURDIR)/.cache/mbwpipe
SOURCES := $(shell find mbwpipe -name '*.py' -o -name '*.toml')

.DEFAULT_GOAL := all
.PHONY: all install test test-fast bench measured fsm check docs clean clean-recordings

all: paper blind

# the cluster extra (dask's distributed) too, so that the tests of blind/sweep --scheduler run
# uv installs the same packages as pip, in parallel (fresh machine: 26 s against pip's 81 s); pip if uv cannot
$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet uv && $(BIN)/python -m uv pip install --quiet --python $(BIN)/python -e '.[test,cluster,docs]' \
	  || $(BIN)/python -m pip install --quiet -e '.[test,cluster,docs]'
	@touch $@

install: $(STAMP)

# on every core (pytest-xdist), one process per core, each with one thread (its own and numpy's BLAS: threads
# beside the other processes only contend); tests marked with one xdist_group run on one worker, sharing a cached run
ONE_THREAD := MBWPIPE_THREADS=1 OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1
test: $(STAMP)
	$(ONE_THREAD) $(BIN)/python -m pytest -q -n auto --dist loadgroup --durations=10

# the same without the end-to-end runs marked slow (a quick check while editing)
test-fast: $(STAMP)
	$(ONE_THREAD) $(BIN)/python -m pytest -q -n auto --dist loadgroup -m "not slow"

bench: $(STAMP)
	$(BIN)/python benchmarks/bench.py

# identification on public measured data, with one held-out record (README, identify)
measured: $(STAMP)
	$(BIN)/python benchmarks/measured.py

# the fine steering mirror benchmark (nonlinearbenchmark.org) end to end, identify with its defaults: ingest,
# identify, predict, the test figure per amplitude beside the published baselines (recordings/fsm/fsm.md, fsm.json);
# the benchmark's 12 .npy files in FSM_DATA (relative to the repository root), by default beside the repository
FSM_DATA ?= ../shared/data/fsm-benchmark
fsm: $(STAMP)
	FSM_DATA='$(abspath $(FSM_DATA))' $(BIN)/python benchmarks/fsm.py

# the HTML documentation in docs/_build/html, warnings as errors and every cross-reference checked (-n); the
# shell examples in the pages run as it builds, every page read afresh (-E: on the current code), on every core;
# then the Python examples as doctests, on what the HTML build read (the same doctrees: nothing runs twice)
DOCS_FLAGS := -W --keep-going -n -q -d docs/_build/doctrees
docs: $(STAMP)
	$(BIN)/sphinx-build $(DOCS_FLAGS) -E -j auto -b html docs docs/_build/html
	$(BIN)/sphinx-build $(DOCS_FLAGS) -b doctest docs docs/_build/doctest

check: $(STAMP)
	$(BIN)/python -m pip install --quiet ruff mypy
	$(BIN)/ruff check mbwpipe tests benchmarks
	$(BIN)/mypy mbwpipe --ignore-missing-imports

clean-recordings:
	rm -rf recordings/paper recordings/blind recordings/fsm

clean: clean-recordings
	rm -rf $(VENV) .cache *.egg-info docs/_build docs/_scratch

include pipelines/paper.mk
