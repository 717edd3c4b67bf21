# softleg — every target sets up .venv first (idempotent: re-runs only when pyproject.toml or the
# constraints change). torch is pinned to the CPU build through constraints-cpu.txt so that this
# project's CPU machines never download a multi-GB CUDA build; pyproject.toml stays permissive.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
PIP_INSTALL := $(PY) -m pip install --quiet --disable-pip-version-check

.PHONY: install demo test test-full bench results reproduce lint format clean

$(STAMP): pyproject.toml constraints-cpu.txt
	$(PYTHON) -m venv $(VENV)
	$(PIP_INSTALL) -c constraints-cpu.txt -e '.[dev,fast]'
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/softleg demo

lint: $(STAMP)
	$(VENV)/bin/ruff check .

test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(PY) -m pytest -q -m "not slow"

test-full: $(STAMP)
	$(VENV)/bin/ruff check .
	$(PY) -m pytest -q

# Retrain the shipped estimator (testbed/data/estimator_original.pt) from scratch (issue 11's closed-loop
# recipe: babbling, fast babbling, excited PID loops, kinematic episodes, one DAgger round), and the same recipe
# again with a 3-step TDFNN window, shipped beside the 2 s net (the hand-over, benchmarks/RESULTS.md `handover`).
reproduce: $(STAMP)
	$(VENV)/bin/softleg train --model original --config default --fast-seconds 400 --extra-masks 300 \
		--excited-seconds 1200 --kinematic-seconds 1200 --dagger-rounds 1 --dagger-seconds 600 \
		--short-window 3 --out runs/train/shipped_original
	@echo "compare with the shipped one: python benchmarks/bench_estimator.py --artifact runs/train/shipped_original/estimator.pt --no-write"

bench: $(STAMP)
	$(PY) benchmarks/bench_plant.py
	$(PY) benchmarks/bench_datasets.py
	$(PY) benchmarks/bench_estimator.py
	$(PY) benchmarks/bench_env.py

# Regenerate every committed report and every generated section of benchmarks/RESULTS.md from the shipped
# artifacts, on the test sets of testbed/splits.py (about 1.5 h on 2 shared cores, niced): the open-loop reports
# and Table 4 (`softleg reproduce --model all`, cached per task), the ablations (data-scaling points only if
# trained in runs/ablations), the tracking grid on 20 test episodes and the wide grid (PID and PPO) on 80, to
# decide the goals 20 episodes leave undecided (about 35 min more; their saved episodes are cleared first: they
# belong to the artifacts they were run with), then the RESULTS.md sections that read them.
results: $(STAMP)
	nice -n 10 $(VENV)/bin/softleg reproduce --model all
	nice -n 10 $(VENV)/bin/softleg ablate --model original --set test --no-train
	rm -rf results/tracking/cells
	nice -n 10 $(VENV)/bin/softleg track --grid --model original --seeds 20 --controllers pid,ppo,residual_ppo,sac
	rm -rf results/tracking_wide/cells
	nice -n 10 $(VENV)/bin/softleg track --grid --model original --seeds 80 --controllers pid,ppo --out results/tracking_wide
	nice -n 10 $(PY) benchmarks/bench_accuracy.py
	nice -n 10 $(PY) benchmarks/bench_estimator.py
	$(PY) benchmarks/bench_ablations.py
	$(PY) benchmarks/bench_baselines.py

format: $(STAMP)
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache
