# The README's commands. Everything runs inside .venv at the checkout's root.
#
#   make demo    set up .venv if needed, then run the tiny end-to-end job
#   make test    set up .venv if needed, then run the fast test suite
#
# Why the install is three steps: lerobot 0.4.4 (the newest for Python 3.11) declares
# torch<2.11, so a plain `pip install lerobot` would replace the local torch with a multi-GB
# CUDA download. We install torch==2.14.1 + torchvision==0.29.1 first (wheels on local disk
# here), then the package with its pinned dependencies, then lerobot with --no-deps.
SHELL := /bin/bash
.DEFAULT_GOAL := help

PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
PIP := $(BIN)/python -m pip
STAMP := $(VENV)/.uvla-installed
PYTEST_ARGS ?=

help:  ## list the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  make %-10s %s\n", $$1, $$2}'

# The venv takes ~8 GB (3.2 GB of it CUDA libraries the torch 2.14.1 wheel links against, unused
# on CPU): say so before pip runs out of disk half way ("[Errno 28] No space left on device").
VENV_NEEDS_MB := 8500

$(STAMP): pyproject.toml requirements.lock
	@free_mb=$$(df -Pm . | awk 'NR == 2 {print $$4}'); if [ "$$free_mb" -lt $(VENV_NEEDS_MB) ]; then \
	  echo "warning: the install needs ~$(VENV_NEEDS_MB) MB for .venv and $$(pwd) has $$free_mb MB free" >&2; fi
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(PIP) install --quiet -c requirements.lock torch==2.14.1 torchvision==0.29.1
	$(PIP) install --quiet -c requirements.lock -e '.[test]'
	$(PIP) install --quiet --no-deps -c requirements.lock lerobot==0.4.4
	$(PIP) install --quiet --no-deps -c requirements.lock openpi-client==0.1.2  # declares numpy<2; needs only websockets + msgpack
	$(BIN)/python -c "import torch, torchvision, transformers, mujoco, gymnasium, highway_env, stable_baselines3, rerun, libsumo; from lerobot.datasets.lerobot_dataset import LeRobotDataset; print('uvla env ok: torch', torch.__version__)"
	@touch $@

setup: $(STAMP)  ## create .venv and install the pinned dependencies

# torchcodec (LeRobot's video decoder) loads FFmpeg's shared libraries from the system; Debian 12 names.
FFMPEG_PACKAGES := libavutil57 libavcodec59 libavformat59 libavdevice59 libavfilter8 libswscale6 libswresample4

setup-video:  ## install the FFmpeg libraries video (mp4) LeRobot datasets decode with (apt, needs root)
	@dpkg -s $(FFMPEG_PACKAGES) >/dev/null 2>&1 && echo "FFmpeg libraries present" || \
	  (apt-get update -qq && apt-get install -y -qq --no-install-recommends $(FFMPEG_PACKAGES))

demo: $(STAMP)  ## the whole tiny recipe: collect -> T2A -> CPT -> SFT -> eval (~10 min on 2 cores)
	$(BIN)/uvla demo --out runs/demo

demo-quick: $(STAMP)  ## the same recipe on the CI budget (a few minutes)
	$(BIN)/uvla demo --quick --fresh --out runs/demo-quick

results: $(STAMP)  ## the longer run behind the README's results table
	$(BIN)/uvla demo --results --out runs/results

results-rl: $(STAMP)  ## the RL stage's learning result: early SFT -> RL (3 seeds) -> SB3 beside it
	$(BIN)/uvla demo --results-rl --out runs/results-rl

# One pytest worker per core (pytest-xdist), each test file on one worker so a module's fixtures are built once:
# ~2x on 2 cores. PYTEST_WORKERS=0 runs in this process (a debugger, -x, -s).
PYTEST_WORKERS ?= auto
PYTEST_PARALLEL := $(if $(filter 0,$(PYTEST_WORKERS)),,-n $(PYTEST_WORKERS) --dist loadfile)

test: $(STAMP)  ## run the fast test suite on every core (fails when pytest collects no test)
	@$(BIN)/python -m pytest $(PYTEST_PARALLEL) $(PYTEST_ARGS); rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make test: FAILED: pytest collected no tests (exit 5); check PYTEST_ARGS (-m / -k) and tests/" >&2; exit 5; fi; \
	exit $$rc

test-slow: $(STAMP)  ## run the slow tests too
	@$(MAKE) --no-print-directory test PYTEST_ARGS="-m 'slow or not slow' $(PYTEST_ARGS)"

# The mutation harness (tests/mutation/run_mutants.py): each planted bug in a copy of the tree, the tests that
# should catch it, a caught / survived table; fails if one survives. MUTANTS_ARGS="--only ID,ID" runs a few.
MUTANTS_ARGS ?=

mutants: $(STAMP)  ## plant known bugs one at a time in a copy of the tree; every one must be caught (~7 min)
	$(BIN)/python tests/mutation/run_mutants.py $(MUTANTS_ARGS)

# The speed benchmarks. The three learning diagnostics are run by hand with their arguments (each
# file's docstring gives the command): grounding.py needs a checkpoint, the two probes train for minutes.
BENCHES := bench/action_space.py bench/data.py bench/envs.py bench/models.py bench/rl.py bench/serve.py bench/precision_ops.py

bench: $(STAMP)  ## run the speed benchmarks (JSON on stdout)
	@set -e; for b in $(BENCHES); do $(BIN)/python $$b; done

clean-venv:  ## remove .venv
	rm -rf $(VENV)

.PHONY: help setup setup-video demo demo-quick results results-rl test test-slow mutants bench clean-venv
