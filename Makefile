# The two set-up commands of the README: `make demo` and `make test`.
# Both create the environment on a fresh machine, install, and run.
PYTHON ?= python3.11
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test test-slow bench clean-env

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

## Build the dataset on the embedded sample phantom data (dvc repro).
demo: $(STAMP)
	PATH="$(CURDIR)/$(BIN):$$PATH" $(BIN)/dvc repro
	PATH="$(CURDIR)/$(BIN):$$PATH" $(BIN)/dvc dag

## Run the test suite (fast tests, then the slow ones: CI runs both).
test: $(STAMP)
	PATH="$(CURDIR)/$(BIN):$$PATH" $(BIN)/pytest
	PATH="$(CURDIR)/$(BIN):$$PATH" $(BIN)/pytest -m slow

## Throughput benchmarks (never asserted in tests).
bench: $(STAMP)
	$(BIN)/endocausal bench render

clean-env:
	rm -rf $(VENV)
