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

demo: $(STAMP)
	$(BIN)/nsf reproduce all --out $(OUT)

# pytest exits 5 when it collects nothing: a non-zero exit, so `make test` (and CI) fail loudly.
test: $(STAMP)
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks

bench: $(STAMP)
	$(BIN)/python benchmarks/core.py --out docs/benchmarks.md

clean:
	rm -rf $(VENV) runs .pytest_cache
