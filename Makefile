# Two commands work on a fresh machine: `make demo` and `make test` (see README.md).
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
OUT     ?= runs/reproduction

.PHONY: venv demo test lint bench clean

venv: $(STAMP)

# torch==2.13.0 first: it is the CPU wheel already on these machines. An open-ended torch requirement
# would fetch a multi-GB CUDA build; pyproject's range admits 2.13.0 so nothing more is installed.
$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet torch==2.13.0
	$(BIN)/python -m pip install --quiet -e '.[train,dev]'
	touch $(STAMP)

# The main job on defaults: the paper's experiments, a short residual-PPO run (about 4 CPU minutes, the
# settings of baselines/INTRO.md but 1 M steps instead of 12 M) and the score table of that policy against
# the analytical baseline on the realistic suite.
DEMO_TRAIN ?= runs/demo_train
# The paper's experiments, then 4 M steps of residual PPO (about 2.5 minutes on 2 cores, about 30 k env-steps/s)
# over baseline_plus, gated to act near obstacles only (docs/training.md), and its score against the paper's
# controller on the realistic suite. The best learned policy so far comes from `nsf distill` (about 15 minutes).
demo: $(STAMP)
	$(BIN)/nsf reproduce all --out $(OUT)
	$(BIN)/python train.py --scenario realistic --timesteps 4000000 --n-envs 512 --n-steps 32 --batch-size 4096 \
		--n-epochs 4 --net-arch 64 64 --residual-scale 0.5 --residual-gate 1.0 --inter-robot-avoidance true \
		--w-residual 1 --w-posture 5 --w-proximity 5 --w-collision 20 --eval-every 1000000 --eval-episodes 64 \
		--checkpoint-every 1000000 --seed 0 --out $(DEMO_TRAIN)
	$(BIN)/nsf score --policy $(DEMO_TRAIN)/best_model.zip --suite realistic --out $(DEMO_TRAIN)/score_realistic.json

# pytest exits 5 when it collects nothing: a non-zero exit, so `make test` (and CI) fail loudly.
test: $(STAMP)
	$(BIN)/ruff check src tests benchmarks examples baselines research train.py
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks examples baselines research train.py

bench: $(STAMP)
	$(BIN)/python benchmarks/core.py --out docs/benchmarks.md

clean:
	rm -rf $(VENV) runs .pytest_cache
