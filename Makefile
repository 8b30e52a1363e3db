# Set-up and the two everyday commands. Each target creates or updates .venv first.
#   make run    train on the default config (see README)
#   make test   run the test suite
#   make curves training curves: 5 seeds x (with, without r_safe) on configs/merge-2core.yaml
#               with CURVE_UPDATES updates each (evaluated every CURVE_EVAL_INTERVAL), then
#               docs/img/training-curves-seeds.png
#               (make -j2 curves runs two at a time)
VENV ?= .venv
PYTHON ?= python3
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
RUN_NAME ?= cluster-$(shell date +%Y%m%d-%H%M%S)

CURVE_SEEDS ?= 0 1 2 3 4
CURVE_UPDATES ?= 50000
CURVE_EVAL_INTERVAL ?= 5000
CURVE_RUNS := $(foreach s,$(CURVE_SEEDS),curve-safe-$(s) curve-nosafe-$(s))

.PHONY: run test lint bench curves

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

run: $(STAMP)
	$(VENV)/bin/pabal-launch configs/cluster.yaml --set run.name=$(RUN_NAME)

test: $(STAMP)
	$(PY) -m pytest

# ruff, then mypy on pabal, env and shield (which, and how: [tool.mypy] in pyproject.toml)
lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy

bench: $(STAMP)
	$(PY) bench/bench_learner.py

# One cluster per run, each on its own port; a finished run leaves a stamp, so a stopped
# `make curves` redoes only what is missing (an unfinished run resumes from its checkpoint).
curves: $(CURVE_RUNS:%=runs/.done/%)
	$(VENV)/bin/pabal curves $(CURVE_RUNS:%=runs/%) --out docs/img/training-curves-seeds.png \
		--machine "$$(nproc) CPU cores, two runs at a time"

runs/.done/curve-%: $(STAMP)
	@mkdir -p runs/.done
	set -e; name=curve-$*; seed=$${name##*-}; variant=$${name%-*}; variant=$${variant#curve-}; \
	safe=true; [ $$variant = safe ] || safe=false; \
	resume=$$([ -f runs/$$name/config.yaml ] && echo --resume || true); \
	$(VENV)/bin/pabal-launch configs/merge-2core.yaml $$resume --set run.name=$$name \
		--set run.seed=$$seed --set env.kwargs.safety_reward=$$safe \
		--set budget.updates=$(CURVE_UPDATES) --set eval.interval_updates=$(CURVE_EVAL_INTERVAL) \
		--set run.progress=false
	touch $@
