# Two commands on a fresh machine: `make demo` and `make test`. Each creates .venv if missing and
# installs the suite into it: torch==2.13.0 first (the CPU build on this machine's disk; an
# unpinned torch would pull a multi-GB CUDA build), then the package with its dev extra.

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
PYTEST_ARGS ?=

.PHONY: install interop lock baselines demo test test-slow bench lint docs robots clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

# constraints.txt: the exact versions every install takes (see its header; `make lock` remakes it).
LOCK := constraints.txt

$(STAMP): pyproject.toml $(LOCK) | $(BIN)/python
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -c $(LOCK) -e '.[dev]'
	touch $@

install: $(STAMP)

# The real LeRobot and Minari, which the interop tests check our files against. lerobot 0.4.4 goes
# in without its pins (they would replace the CPU torch); torchvision too (its only wheel for torch
# 2.13 is CUDA-linked; tests/policysearch/data/test_lerobot.py explains the import workaround); and
# stable-baselines3, for the fast twin of gps-arm's PPO and SAC rows.
INTEROP_STAMP := $(VENV)/.interop
$(INTEROP_STAMP): $(STAMP)
	$(BIN)/pip install --quiet -c $(LOCK) -e '.[dev,minari,lerobot-deps,baselines]'
	$(BIN)/pip install --quiet --no-deps lerobot==0.4.4 torchvision==0.29.1
	touch $@

interop: $(INTEROP_STAMP)

# A fresh resolution of the ranges in pyproject.toml (every extra but bench, whose pin 4.0.0 and
# crocoddyl live in .venv-bench), frozen into constraints.txt above its header.
LOCK_VENV := .venv-lock
lock:
	rm -rf $(LOCK_VENV) && $(PYTHON) -m venv $(LOCK_VENV)
	$(LOCK_VENV)/bin/pip install --quiet torch==2.13.0
	$(LOCK_VENV)/bin/pip install --quiet -e '.[dev,minari,lerobot-deps,baselines]'
	$(LOCK_VENV)/bin/pip install --quiet --no-deps lerobot==0.4.4 torchvision==0.29.1
	{ grep '^#' $(LOCK); $(LOCK_VENV)/bin/pip freeze --exclude-editable | grep -v '^torch=='; } > $(LOCK).new
	mv $(LOCK).new $(LOCK) && rm -rf $(LOCK_VENV)

# stable-baselines3 for gps-arm's PPO and SAC rows (the full `psuite reproduce gps-arm` needs it).
baselines: $(STAMP)
	$(BIN)/pip install --quiet -c $(LOCK) -e '.[baselines]'

demo: $(STAMP)
	$(BIN)/psuite demo

# The tests on TEST_WORKERS processes (pytest-xdist; auto: one per core, at most 4, each loading
# torch, MuJoCo and Ray), each test file in one of them so that its module fixtures are built once.
TEST_WORKERS ?= auto
test: $(STAMP) $(INTEROP_STAMP) docs
	$(BIN)/lint-imports
	$(BIN)/python -m pytest -m "not slow" -n $(TEST_WORKERS) --maxprocesses 4 --dist loadfile $(PYTEST_ARGS)

# The docs site, built strictly (a broken reference or docstring is an error); the results page is
# generated from docs/results/*/results.json, which shipped commands write.
docs: $(STAMP)
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict --quiet --site-dir site

test-slow: $(STAMP)
	$(BIN)/python -m pytest -m slow $(PYTEST_ARGS)

# The benchmarks' baselines live in their own environment: crocoddyl 3.2.1 needs pin 4.0.0,
# and the main .venv keeps the newer pin the suite is tested with.
BENCH_VENV  := .venv-bench
BENCH_STAMP := $(BENCH_VENV)/.installed

$(BENCH_STAMP): pyproject.toml
	$(PYTHON) -m venv $(BENCH_VENV)
	$(BENCH_VENV)/bin/pip install --quiet torch==2.13.0
	$(BENCH_VENV)/bin/pip install --quiet -e '.[dev,bench]'
	touch $@

bench: $(BENCH_STAMP)
	$(BENCH_VENV)/bin/python -m pytest -q tests/benchmarks/test_baselines.py
	$(BENCH_VENV)/bin/python benchmarks/run.py

lint: $(STAMP)
	$(BIN)/ruff check policysearch irl trajopt reproduce tests benchmarks tools data/robots/generate.py
	$(BIN)/mypy policysearch irl trajopt reproduce
	$(BIN)/lint-imports

# Regenerate data/robots/*/model.xml (the Panda from example-robot-data's URDF, a data-only package).
robots: $(STAMP)
	$(BIN)/pip install --quiet --no-deps example-robot-data==6.0.0
	$(BIN)/python data/robots/generate.py

clean:
	rm -rf $(VENV) $(BENCH_VENV) $(LOCK_VENV) out site .pytest_cache .mypy_cache .ruff_cache
