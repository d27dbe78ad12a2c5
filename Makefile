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

# The main job on defaults: the paper's experiments (figures and summary.json), then train.py's choice recipe on
# a budget (recipes/demo.toml: a student of the observed planner, 192 teacher episodes, one DAgger round of 96,
# 200,000 PPO steps of MaskablePPO on its decisions; about 3 minutes on 2 cores), and its scores on realistic's
# first 128 scoring episodes: alone against the paper's controller and against baseline_plus, and searching
# its 4 best-ranked picks against baseline_plus. The demo's policy is a budget one: the best shipped policy is
# choice_search_realistic (README.md, "The shipped policies"; baselines/).
DEMO_TRAIN ?= runs/demo_train
demo: $(STAMP)
	$(BIN)/nsf reproduce all --out $(OUT)
	$(BIN)/python train.py --config recipes/demo.toml --out $(DEMO_TRAIN)
	$(BIN)/nsf score --policy $(DEMO_TRAIN)/best_model.zip --suite realistic --episodes 128 \
		--out $(DEMO_TRAIN)/score_realistic.json
	$(BIN)/nsf score --policy $(DEMO_TRAIN)/best_model.zip --against baseline_plus --suite realistic --episodes 128 \
		--out $(DEMO_TRAIN)/score_realistic_vs_baseline_plus.json
	$(BIN)/nsf score --policy $(DEMO_TRAIN)/best_model.zip:search=4 --against baseline_plus --suite realistic \
		--episodes 128 --out $(DEMO_TRAIN)/score_realistic_search4_vs_baseline_plus.json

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
