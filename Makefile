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

# The system libraries the Python packages load at run time (Debian 12 names): MuJoCo's offscreen
# EGL rendering (Mesa's CPU renderer; on a stock machine already) and FFmpeg 5's shared libraries,
# which torchcodec (LeRobot's video decoder) needs for mp4 datasets. Installed with apt when missing
# and root; otherwise one line names the command. `make setup` (so `make test` / `make demo`) runs
# it: .ci/run installs nothing of its own (tests/test_ci_install.py checks that).
GL_PACKAGES := libegl1 libegl-mesa0 libgl1-mesa-dri
FFMPEG_PACKAGES := libavutil57 libavcodec59 libavformat59 libavdevice59 libavfilter8 libswscale6 libswresample4
SYSTEM_PACKAGES := $(GL_PACKAGES) $(FFMPEG_PACKAGES)

setup-system:  ## install the system libraries (EGL rendering, FFmpeg for video datasets) with apt if missing
	@if dpkg -s $(SYSTEM_PACKAGES) >/dev/null 2>&1; then :; \
	elif ! command -v dpkg >/dev/null 2>&1; then \
	  echo "note: not a Debian system; install EGL (Mesa) and FFmpeg 5's shared libraries yourself (video datasets need them)" >&2; \
	elif [ "$$(id -u)" -ne 0 ]; then \
	  echo "warning: missing system libraries (rendering / video datasets need them); run: sudo apt-get install -y --no-install-recommends $(SYSTEM_PACKAGES)" >&2; \
	else \
	  echo "installing the system libraries: $(SYSTEM_PACKAGES)"; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $(SYSTEM_PACKAGES) >/dev/null; \
	fi

setup: setup-system $(STAMP)  ## create .venv, install the pinned dependencies and the system libraries

setup-video: setup-system  ## kept for old instructions: the same as setup-system

demo: setup  ## the whole tiny recipe: collect -> T2A -> CPT -> SFT -> eval (~10 min on 2 cores)
	$(BIN)/uvla demo --out runs/demo

demo-quick: setup  ## the same recipe on the CI budget (a few minutes)
	$(BIN)/uvla demo --quick --fresh --out runs/demo-quick

# make results: each training run on RESULTS_NPROC data-parallel processes (the chains then run one after another
# on 2 cores); RESULTS_ENVS="uvla/MobileNav-v0" trains that env alone (default: both evaluated envs), in make
# results-rl too (RL from that env's SFT only).
RESULTS_NPROC ?= 2
RESULTS_ENVS ?=
results: setup  ## the longer run behind the README's results table (MobileNav ~25 min a seed on 2 cores)
	$(BIN)/uvla demo --results --nproc $(RESULTS_NPROC) $(foreach env,$(RESULTS_ENVS),--env $(env)) --out runs/results

results-rl: setup  ## RL (3 seeds) from make results' SFT checkpoints, beside more SFT for the same time and SB3
	$(BIN)/uvla demo --results-rl --sft-from runs/results $(foreach env,$(RESULTS_ENVS),--env $(env)) --out runs/results-rl

results-rl-transfer: setup  ## RL (3 seeds) for the new robot from make transfer's fewest-demos SFT, beside more SFT for the same time and SB3
	$(BIN)/uvla demo --results-rl --sft-from runs/transfer --out runs/results-rl-transfer

transfer: setup  ## a robot no pretraining saw from 25 / 100 / 400 demos: scratch vs pretrained vs CPT only (3 seeds, ~2 h 40 min on 2 cores)
	$(BIN)/uvla transfer --jobs 2 --out runs/transfer

# The stage ablations of make transfer's cpt-only (docs/results.md): one chain a seed, ~37 min on a core each;
# `make -j2 ablations` runs the two side by side (~1 h 55 min on 2 cores for 3 seeds).
ablations: ablate-cpt-mixture ablate-cpt-vl  ## CPT on a mixture vs MobileNav alone, VL co-training on vs off (make -j2 ablations)
ablate-cpt-mixture ablate-cpt-vl: ablate-%: setup
	$(BIN)/uvla transfer --budget $* --out runs/ablate-$*

# One pytest worker per core (pytest-xdist), each test file on one worker so a module's fixtures are built once:
# ~2x on 2 cores. PYTEST_WORKERS=0 runs in this process (a debugger, -x, -s).
PYTEST_WORKERS ?= auto
PYTEST_PARALLEL := $(if $(filter 0,$(PYTEST_WORKERS)),,-n $(PYTEST_WORKERS) --dist loadfile)

test: setup  ## run the fast test suite on every core (fails when pytest collects no test)
	@$(BIN)/python -m pytest $(PYTEST_PARALLEL) $(PYTEST_ARGS); rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make test: FAILED: pytest collected no tests (exit 5); check PYTEST_ARGS (-m / -k) and tests/" >&2; exit 5; fi; \
	exit $$rc

test-slow: setup  ## run the slow tests too
	@$(MAKE) --no-print-directory test PYTEST_ARGS="-m 'slow or not slow' $(PYTEST_ARGS)"

# The mutation harness (tests/mutation/run_mutants.py): each planted bug in a copy of the tree, the tests that
# should catch it, a caught / survived table; fails if one survives. MUTANTS_ARGS="--only ID,ID" runs a few.
MUTANTS_ARGS ?=

mutants: setup  ## plant known bugs one at a time in a copy of the tree; every one must be caught (~5-7 min)
	$(BIN)/python tests/mutation/run_mutants.py $(MUTANTS_ARGS)

# The speed benchmarks (bench/). The learning diagnostics (diagnostics/) and bench/train.py are run by hand with
# their arguments (each file's docstring gives the command): grounding.py and rl_modes.py need checkpoints, the probes
# train for minutes.
BENCHES := bench/action_space.py bench/data.py bench/envs.py bench/models.py bench/rl.py bench/serve.py bench/precision_ops.py

bench: setup  ## run the speed benchmarks (JSON on stdout)
	@set -e; for b in $(BENCHES); do $(BIN)/python $$b; done

clean-venv:  ## remove .venv
	rm -rf $(VENV)

.PHONY: help setup setup-system setup-video demo demo-quick results results-rl results-rl-transfer transfer ablations ablate-cpt-mixture ablate-cpt-vl test test-slow mutants bench clean-venv
