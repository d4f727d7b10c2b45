# jcbf: every target creates the virtual environment it needs (.venv) on first use.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: install test test-slow lint bench perf-baseline train figures gifs experiments sensing clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev,baselines]'
	touch $(STAMP)

install: $(STAMP)

## Fast test suite (what CI runs): ruff, the layering contract (import-linter), then
## everything not marked slow on every core (pytest-xdist; an idle worker steals tests
## from the other), the workers and the CLI subprocesses sharing compiled programs
## through JAX's persistent compilation cache in .cache/jax-tests. tests/conftest.py compiles
## at LLVM optimisation level 0 with XLA's legacy CPU emitters (XLA_FLAGS: compiles ~2-4x
## faster, slower code); the tests whose claim is about users' code compile as users do.
JAX_TEST_CACHE := $(CURDIR)/.cache/jax-tests
test: $(STAMP)
	$(VENV)/bin/ruff check jcbf tests experiments
	$(VENV)/bin/lint-imports
	mkdir -p $(JAX_TEST_CACHE)
	JAX_COMPILATION_CACHE_DIR=$(JAX_TEST_CACHE) $(PY) -m pytest -q -m "not slow" -n auto --dist worksteal

## Long-running tests (learning, large sweeps). They run programs for long, so they keep
## XLA's default LLVM optimisation level (3) instead of the fast suite's 0.
test-slow: $(STAMP)
	XLA_FLAGS="--xla_backend_optimization_level=3 $(XLA_FLAGS)" $(PY) -m pytest -q -m slow

lint: $(STAMP)
	$(VENV)/bin/ruff check jcbf tests experiments
	$(VENV)/bin/lint-imports

## Side-by-side benchmarks on this machine: reference loop, train, env, qp (all in one process).
bench: $(STAMP)
	mkdir -p results/bench
	$(PY) -m jcbf.bench all --json results/bench/bench.json

## Rewrite tests/data/perf_baseline.json (the CI speed gates) when a change is intended.
perf-baseline: $(STAMP)
	$(PY) -m jcbf.bench gates --update-baseline

## PPO training on poc with the default config (run folder runs/poc; add --resume by hand
## to continue it). RUN_DIR and TRAIN_FLAGS override, e.g. TRAIN_FLAGS="--updates 300".
RUN_DIR ?= runs/poc
TRAIN_FLAGS ?=
train: $(STAMP)
	$(PY) -m jcbf.train --scenario poc --out $(RUN_DIR) $(TRAIN_FLAGS)

## Scenario pictures and the fixed-CBF (1, 1) table and rollouts shown in docs/scenarios.md.
figures: $(STAMP)
	$(PY) experiments/fixed_cbf.py --seeds 5 --solver exact --docs docs
	$(PY) experiments/fixed_cbf.py --seeds 5 --solver osqp --out results/fixed_cbf_osqp

## The animations of docs/viewer.md (docs/viewer/): the online CBF of a trained run (GIF_RUN, by
## default a narrow_passage run of experiments/ablation.py) and the best collision-free
## fixed CBF of a grid search, on narrow_passage and singularity_collinear, all on seed 1000 (the
## sweep's first seed; the searches use seeds 1000..1019, never the test seeds 0..19).
GIF_RUN ?= results/goal/narrow_passage/base/seed0
GIF_OUT := results/gifs
gifs: $(STAMP)
	mkdir -p docs/viewer
	for s in narrow_passage singularity_collinear; do \
	  $(PY) -m jcbf.sweep --scenario $$s --first-seed 1000 --html --out $(GIF_OUT)/fixed_$$s && \
	  $(PY) -m jcbf.evaluate --checkpoint $(GIF_RUN) --scenario $$s --episodes 1 \
	    --first-seed 1000 --figures 0 --html --out $(GIF_OUT)/online_$$s && \
	  $(PY) -m jcbf.plot $(GIF_OUT)/online_$$s/episode_1000.npz \
	    --animate docs/viewer/$${s}_online.gif --title "$$s: online CBF, seed 1000" && \
	  $(PY) -m jcbf.plot $(GIF_OUT)/fixed_$$s/best_rollout.npz \
	    --animate docs/viewer/$${s}_fixed.gif --title "$$s: best fixed CBF, seed 1000" \
	  || exit 1; \
	done

## The paper's experiments (Figs. 2, 4, 5), tested fairly (docs/results.md): every fixed
## CBF is grid-searched on seeds 1000..1019 and every method tested on seeds 0..19; each
## learned row trains 3 seeds (80 updates of 1,024 x 8 steps) with learning curves on the
## search seeds. Then the box-bound check of the singularity, the robustness to sensing
## (which plays the runs trained above), the failure analysis (basin maps, the ordering
## passage, ORCA searched and tested; docs/results.md, Why agents fail) and results/summary.md.
## The feasibility and generalisation tables carry a searched ORCA row (pyrvo is installed
## by make; without it the row is skipped with one line). Trained runs are kept in
## results/<experiment>/.../run/seed<k> and reused by the next `make experiments`.
## About 1 h 40 min on 2 CPU cores, and about 1 h more for the failure analysis (ORCA in
## Python: a 1,024-agent episode takes 3 min); smoke tests: `python experiments/<name>.py --quick`.
experiments: $(STAMP)
	$(PY) experiments/poc.py --out results/poc
	$(PY) experiments/feasibility.py --out results/feasibility
	$(PY) experiments/generalization.py --out results/generalization
	$(PY) experiments/box_singularity.py --out results/box_singularity
	$(PY) experiments/robustness.py --out results/robustness
	$(PY) experiments/basins.py --out results/basins
	$(PY) experiments/ordering.py --out results/ordering
	$(PY) experiments/orca_baseline.py --out results/orca
	$(MAKE) sensing
	$(PY) experiments/summary.py --results results

## A robot that survives real sensing (issue 27; docs/robot.md): the online CBF with a
## learned margin trained under 1 cm of position noise and a 2-step delay on
## generalization, 3 seeds of the default 150 updates (about 8 min each on 2 cores), then
## tested at that sensing and at perfect sensing against the fixed CBF with its best margin;
## then the same with a collision penalty of 50 and a margin bound of 0.15 m (results/sensing_p50).
SENSING := noise=0.01,delay=2
sensing: $(STAMP)
	for seed in 0 1 2; do \
	  test -f results/sensing/margin/seed$$seed/checkpoints/150/_CHECKPOINT_METADATA || \
	  $(PY) -m jcbf.train --scenario generalization --seed $$seed --perception "$(SENSING)" \
	    --policy-outputs gains,margin --eval-episodes 0 --no-progress \
	    --out results/sensing/margin/seed$$seed || exit 1; \
	done
	$(PY) experiments/sensing.py --runs results/sensing/margin --deploy "$(SENSING)" \
	  --out results/sensing
	for seed in 0 1 2; do \
	  test -f results/sensing/margin_p50/seed$$seed/checkpoints/150/_CHECKPOINT_METADATA || \
	  $(PY) -m jcbf.train --scenario generalization --seed $$seed --perception "$(SENSING)" \
	    --policy-outputs gains,margin --margin-max 0.15 --collision-penalty 50 \
	    --eval-episodes 0 --no-progress --out results/sensing/margin_p50/seed$$seed \
	    || exit 1; \
	done
	$(PY) experiments/sensing.py --runs results/sensing/margin_p50 --deploy "$(SENSING)" \
	  --out results/sensing_p50

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .hypothesis .cache
