# `make demo` and `make test` each set up .venv when it is missing, install symilc with what
# they need, and run. Nothing else needs to be installed by hand.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test bench lint clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[test,bench]"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/python -m symilc.demo

# two workers (the 2-core machine), each test module on one of them so its fixtures are built once:
# 342 s from an empty compile cache, against 570-590 s in one process
test: $(STAMP)
	$(BIN)/python -m pytest -q -n 2 --dist loadscope

bench: $(STAMP)
	$(BIN)/python benchmarks/simulate.py

lint: $(STAMP)
	$(BIN)/ruff check symilc tests benchmarks

clean:
	rm -rf $(VENV) build *.egg-info
