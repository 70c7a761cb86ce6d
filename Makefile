# The two set-up commands of the README: `make demo` and `make test`.
# Both create the environment on a fresh machine, install, and run.
#
# Every environment installs from a lock with hashes (requirements/*.lock, for CPython 3.11
# on x86_64 Linux), so two machines a month apart get the same packages. To change a pin:
# edit pyproject.toml (main environment) or requirements/*.in (the others), run
# `make lock`, and commit the changed locks; the next `make` reinstalls what a lock changed.
# `make lock` keeps every other pin; `make lock LOCK_ARGS=--upgrade` moves them all forward.
PYTHON ?= python3.11
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
RUN    := PATH="$(CURDIR)/$(BIN):$$PATH"

# Every environment installs with uv (a hash-pinned release in a venv of its own,
# requirements/uv.lock) from the package sources pip is configured with
# (requirements/uv_sources.py): the main lock in about a minute here, where pip took 3. uv
# compiles the bytecode as pip does: with PYTHONDONTWRITEBYTECODE set (as on this machine)
# nothing else would, and each stage would compile torch and transformers at every start.
# uv unpacks each wheel once into a cache beside the environments (UV_CACHE, the same disk)
# and hard-links its files into them, so the cache costs no second copy, and environments
# that share wheels (DA3's torch is the main environment's) share the files. pip itself only
# bootstraps uv and installs the project in editable mode, and keeps no cache.
export PIP_NO_CACHE_DIR := 1
UV_TOOLS   := $(VENV)/tools
UV         := $(UV_TOOLS)/bin/uv
UV_CACHE   := $(VENV)/uv-cache
# The sources are read when a recipe runs (uv_sources.py asks pip). With hashes required, the
# best match over all indexes (pip's own rule) cannot pick a file the lock did not pin.
UV_INSTALL  = $(UV) pip install --quiet --require-hashes --index-strategy unsafe-best-match \
	--compile-bytecode --link-mode hardlink --cache-dir $(UV_CACHE) $$($(PYTHON) requirements/uv_sources.py $(UV_TOOLS)/bin/pip)

$(UV): requirements/uv.lock
	$(PYTHON) -m venv $(UV_TOOLS)
	$(UV_TOOLS)/bin/pip install --quiet --require-hashes -r requirements/uv.lock

.PHONY: demo test test-fast slow-envs test-slow bench lock clean-env

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

# The lock holds pip and the build backend too, so the editable install of the project itself
# (no dependencies: the lock has them) downloads nothing unlocked. `pip check` fails when
# pyproject.toml asks for a package that main.lock lacks, that is, when `make lock` was forgotten.
$(STAMP): requirements/main.lock pyproject.toml $(UV) | $(BIN)/python
	$(UV_INSTALL) --python $(BIN)/python -r requirements/main.lock
	$(BIN)/pip install --quiet --no-deps --no-build-isolation -e .
	$(BIN)/pip check
	touch $(STAMP)

## Build the dataset on the embedded sample phantom data (dvc repro).
demo: $(STAMP)
	$(RUN) $(BIN)/dvc repro
	$(RUN) $(BIN)/dvc metrics show

## Run the test suite (fast tests, then the slow ones: CI runs both), on both cores: a test
## file per worker (pytest-xdist), so the DVC end-to-end test runs beside the other slow ones.
## The slow tests' environments build side by side while the fast tests run (mostly
## downloads, unpacking and disk), and the slowest tests are listed at the end of each run.
PYTEST := $(RUN) $(BIN)/pytest -n 2 --dist loadfile --durations=15

test: $(STAMP)
	$(MAKE) -j 4 test-fast slow-envs
	$(MAKE) test-slow

test-fast: $(STAMP)
	$(PYTEST)

## The environments and the browser the slow tests run against, beside the fast suite: DA3,
## Label Studio and chromium side by side, then LeRobot alone. Two half-unpacked torch
## installs at once filled a CI disk: DA3's torch becomes hard links to the main
## environment's before LeRobot's own torch arrives.
slow-envs:
	$(MAKE) -j3 da3-env labelstudio-env chromium
	$(MAKE) lerobot-env

## The slow end-to-end tests: the DVC end-to-end test on one worker, the others on the other
## (tests/conftest.py groups them).
test-slow: $(STAMP) slow-envs
	$(PYTEST) -m slow --dist loadgroup

## Throughput benchmarks (never asserted in tests), each beside the path it replaced, timed in
## the same run. The loader's needs the assembled dataset and the trials' the trained policy
## (`make demo` builds both): without them each says so and is skipped.
bench: $(STAMP)
	$(BIN)/endocausal bench render
	$(BIN)/endocausal bench labels
	@if [ -f data/endocausal/meta/info.json ]; then $(BIN)/endocausal bench loader; \
	else echo "bench loader: skipped, no data/endocausal (make demo, or dvc repro assemble, builds it)"; fi
	@if [ -f models/stage2/config.json ]; then $(BIN)/endocausal bench trials; \
	else echo "bench trials: skipped, no models/stage2 (make demo, or dvc repro train@stage2, trains it)"; fi

clean-env:
	rm -rf $(VENV)

## Label Studio server and SDK for the slow round-trip test, in an environment of their own
## (about 1 GB; their pins conflict with ours): requirements/labelstudio.in.
LS_VENV  := .venv-labelstudio
LS_STAMP := $(LS_VENV)/.installed

.PHONY: labelstudio-env
labelstudio-env: $(LS_STAMP)

$(LS_STAMP): requirements/labelstudio.lock $(UV)
	$(PYTHON) -m venv $(LS_VENV)
	$(UV_INSTALL) --python $(LS_VENV)/bin/python -r requirements/labelstudio.lock
	$(LS_VENV)/bin/pip check
	touch $(LS_STAMP)

## Debian's chromium for the slow review test (tests/test_review_serve.py), which Playwright
## drives through executable_path: Playwright never downloads a browser of its own here
## (PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD). Does nothing where /usr/bin/chromium exists.
CHROMIUM := /usr/bin/chromium
SUDO     := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
export PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD := 1

.PHONY: chromium
chromium:
	@test -x $(CHROMIUM) || { $(SUDO) apt-get update && $(SUDO) apt-get install -y chromium chromium-driver; }

## Depth Anything 3 for the da3 point-map backend, in an environment of its own. Its declared
## pins conflict with ours, so depth-anything-3 and evo install without dependencies
## (da3-nodeps.lock) next to what they need (da3.lock); see da3.in. Its torch is the main
## environment's (the same wheels, 5.5 GB with the CUDA libraries), hard-linked from the same
## uv cache, so the identical files are one copy on disk and the environment adds about 0.6 GB.
DA3_VENV  := .venv-da3
DA3_STAMP := $(DA3_VENV)/.installed

.PHONY: da3-env
da3-env: $(DA3_STAMP)

$(DA3_STAMP): requirements/da3.lock requirements/da3-nodeps.lock | $(STAMP)
	$(PYTHON) -m venv $(DA3_VENV)
	$(UV_INSTALL) --python $(DA3_VENV)/bin/python -r requirements/da3.lock
	$(UV_INSTALL) --python $(DA3_VENV)/bin/python --no-deps -r requirements/da3-nodeps.lock
	touch $(DA3_STAMP)

## LeRobot with its own pins, for the slow test that reads our LeRobot export with
## LeRobotDataset (tests/test_lerobot_reader.py), in an environment of its own (about 8 GB,
## half a minute to build here with uv, 9 with pip): LeRobot pins torch<2.11, which PyPI has only as the CUDA build
## (4.3 GB of the 8 are CUDA libraries); requirements/lerobot.in.
## With less than LR_FREE_MB free the environment is not built, and says so: the LeRobot test
## then skips, instead of a full disk failing the run.
LR_VENV    := .venv-lerobot
LR_STAMP   := $(LR_VENV)/.installed
LR_FREE_MB := 12000

.PHONY: lerobot-env
lerobot-env:
	@free=$$(df -Pm . | awk 'NR == 2 {print $$4}'); \
	if [ -f $(LR_STAMP) ] || [ "$$free" -ge $(LR_FREE_MB) ]; then $(MAKE) --no-print-directory $(LR_STAMP); \
	else echo "lerobot-env: NOT BUILT: $$free MB free, it needs about $(LR_FREE_MB) MB; tests/test_lerobot_reader.py skips"; fi

$(LR_STAMP): requirements/lerobot.lock $(UV)
	$(PYTHON) -m venv $(LR_VENV)
	$(UV_INSTALL) --python $(LR_VENV)/bin/python -r requirements/lerobot.lock
	$(LR_VENV)/bin/pip check
	touch $(LR_STAMP)

## Re-resolve the locks from pyproject.toml and requirements/*.in (needs PyPI) with the
## same uv that installs them.
LOCK     := $(UV) pip compile --quiet --generate-hashes --python-version 3.11 \
	--python-platform x86_64-manylinux_2_28 --custom-compile-command 'make lock' $(LOCK_ARGS)

lock: $(UV)
	$(LOCK) requirements/uv.in -o requirements/uv.lock
	$(LOCK) pyproject.toml requirements/main.in --extra dev -o requirements/main.lock
	$(LOCK) requirements/labelstudio.in -o requirements/labelstudio.lock
	$(LOCK) requirements/da3.in -o requirements/da3.lock
	$(LOCK) requirements/da3-nodeps.in --no-deps -o requirements/da3-nodeps.lock
	$(LOCK) requirements/lerobot.in -o requirements/lerobot.lock
