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
	$(MAKE) labelstudio-env
	PATH="$(CURDIR)/$(BIN):$$PATH" $(BIN)/pytest -m slow

## Throughput benchmarks (never asserted in tests).
bench: $(STAMP)
	$(BIN)/endocausal bench render
	$(BIN)/endocausal bench labels

clean-env:
	rm -rf $(VENV)

## Label Studio server and SDK for the slow round-trip test, in an environment of their own
## (about 1 GB; their pins conflict with ours). sentry-sdk 3 crashes label-studio at start-up.
LS_VENV  := .venv-labelstudio
LS_STAMP := $(LS_VENV)/.installed

.PHONY: labelstudio-env
labelstudio-env: $(LS_STAMP)

$(LS_STAMP):
	$(PYTHON) -m venv $(LS_VENV)
	$(LS_VENV)/bin/pip install --quiet --upgrade pip
	$(LS_VENV)/bin/pip install --quiet label-studio==1.23.2 label-studio-sdk==2.1.2 'sentry-sdk<3'
	touch $(LS_STAMP)
