# `make demo`, `make test` and `make docs` each set up .venv when it is missing, install symilc with what
# that target needs (and no more), and run. Nothing else needs to be installed by hand.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: demo test docs bench bench-docs lint clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

# one stamp per set of extras: the demo needs symilc alone, the tests also their tools and the docs builder
$(VENV)/.installed-demo: pyproject.toml setup.py | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e .
	touch $@

$(VENV)/.installed-test: pyproject.toml setup.py | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e ".[test,bench]"
	touch $@

$(VENV)/.installed-docs: pyproject.toml setup.py | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e ".[docs]"
	touch $@

demo: $(VENV)/.installed-demo
	$(BIN)/python -m symilc.demo

# two workers (the 2-core machine), each test module on one of them so its fixtures are built once;
# the suite also builds the docs site (tests/test_docs.py), so CI checks it
test: $(VENV)/.installed-test
	$(BIN)/python -m pytest -q -n 2 --dist loadscope

# the docs site into site/, warnings as errors
docs: $(VENV)/.installed-docs
	$(BIN)/python -m mkdocs build --strict

bench: $(VENV)/.installed-test
	$(BIN)/python benchmarks/simulate.py

# the tables of docs/benchmarks.md: each benchmark writes its own into docs/benchmarks/ (atomically), headed by
# this command and the machine; the sizes are the ones that take a few minutes each on 2 cores
bench-docs: $(VENV)/.installed-test
	$(BIN)/python benchmarks/verify.py --markdown docs/benchmarks/verify.md
	$(BIN)/python benchmarks/synthesize.py --loop-grid 1001 --markdown docs/benchmarks/synthesize.md
	$(BIN)/python benchmarks/learning.py --markdown docs/benchmarks/learning.md
	$(BIN)/python benchmarks/learning.py --model-laws --markdown docs/benchmarks/learning-laws.md
	$(BIN)/python benchmarks/report.py --markdown docs/benchmarks/report.md
	$(BIN)/python benchmarks/study.py --samples 2000 --markdown docs/benchmarks/study.md
	$(BIN)/python benchmarks/simulate.py --markdown docs/benchmarks/simulate.md
	$(BIN)/python benchmarks/simulate.py --compile --markdown docs/benchmarks/simulate-compile.md
	$(BIN)/python benchmarks/trial_time.py --markdown docs/benchmarks/trial-time.md
	$(BIN)/python benchmarks/scaling.py --learn 200,2000,20000,200000 --verify 200,2000 --markdown docs/benchmarks/scaling.md
	$(BIN)/python benchmarks/scaling.py --verdict --models n_greater_m --verify 2000,20000 --learn 20000 --markdown docs/benchmarks/scaling-verdict.md

lint: $(VENV)/.installed-test
	$(BIN)/ruff check symilc tests benchmarks models

clean:
	rm -rf $(VENV) build site *.egg-info
