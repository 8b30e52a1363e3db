# Set-up and the two everyday commands. Each target creates or updates .venv first.
#   make run    train on the default config (see README)
#   make test   run the test suite
VENV ?= .venv
PYTHON ?= python3
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
RUN_NAME ?= cluster-$(shell date +%Y%m%d-%H%M%S)

.PHONY: run test lint bench

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

run: $(STAMP)
	$(VENV)/bin/pabal-launch configs/cluster.yaml --set run.name=$(RUN_NAME)

test: $(STAMP)
	$(PY) -m pytest

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

bench: $(STAMP)
	$(PY) bench/bench_learner.py
