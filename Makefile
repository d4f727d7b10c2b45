# jcbf: every target creates the virtual environment it needs (.venv) on first use.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: install test test-slow lint bench train figures clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

## Fast test suite (what CI runs): everything not marked slow, plus ruff.
test: $(STAMP)
	$(VENV)/bin/ruff check jcbf tests experiments
	$(PY) -m pytest -q -m "not slow"

## Long-running tests (learning, large sweeps).
test-slow: $(STAMP)
	$(PY) -m pytest -q -m slow

lint: $(STAMP)
	$(VENV)/bin/ruff check jcbf tests experiments

## Side-by-side benchmarks on this machine.
bench: $(STAMP)
	mkdir -p results/bench
	$(PY) -m jcbf.bench qp --json results/bench/qp.json

## PPO training on poc with the default config (run folder runs/poc; add --resume by hand
## to continue it). RUN_DIR and TRAIN_FLAGS override, e.g. TRAIN_FLAGS="--updates 300".
RUN_DIR ?= runs/poc
TRAIN_FLAGS ?=
train: $(STAMP)
	$(PY) -m jcbf.train --scenario poc --out $(RUN_DIR) $(TRAIN_FLAGS)

## Scenario pictures and the fixed-CBF (1, 1) table and rollouts shown in the README.
figures: $(STAMP)
	$(PY) experiments/fixed_cbf.py --seeds 5 --solver exact --docs docs
	$(PY) experiments/fixed_cbf.py --seeds 5 --solver osqp --out results/fixed_cbf_osqp

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .hypothesis
