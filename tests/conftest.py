"""Shared test settings: hypothesis without wall-clock deadlines (timings are noisy here)."""

from __future__ import annotations

import os

import pytest
from hypothesis import HealthCheck, settings

# pytest-xdist's workers inherit COLUMNS=80, which would cut the CLI's tables (unified_vla/cli/_common.py) where a plain
# pytest run prints them whole: every run of the suite sees the CLI's piped-output width.
if os.environ.get("PYTEST_XDIST_WORKER"):
    os.environ.pop("COLUMNS", None)

# The mutation harness (``make mutants``) plants bugs and runs tests itself; the suite never collects it.
collect_ignore = ["mutation"]

settings.register_profile(
    "default", deadline=None, max_examples=60, suppress_health_check=[HealthCheck.too_slow]
)
settings.register_profile("thorough", deadline=None, max_examples=500)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))


@pytest.fixture(autouse=True, scope="session")
def one_intra_op_thread():
    """Tiny models gain nothing from a second intra-op thread, and on a shared CPU its hand-offs
    cost several times over (a qwen-vla-tiny step: 0.18 s CPU on 1 thread, 1-6 s on 2). Golden
    values are recorded with 1 thread too."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="session")
def tiny_nav_sft(tmp_path_factory):
    """``train_tiny_nav_sft``'s run, trained once per test session (per xdist worker) for every file that only reads
    it (RL ``--init``, serving, evaluation): ~20-45 s each on 2 shared cores."""
    return train_tiny_nav_sft(tmp_path_factory.mktemp("tiny-nav-sft"))


def train_tiny_nav_sft(root):
    """A 2-step SFT run of qwen-vla-tiny on 3 MobileNav demos under ``root`` (dataset "nav",
    embodiment sim_base): the cheapest real checkpoint, for tests that need one to load."""
    from unified_vla.data.collect import collect
    from unified_vla.training.stage_scripts import load_stage_module
    from unified_vla.training.config import shipped_stage_config

    collect("uvla/MobileNav-v0", 3, root / "data" / "nav")
    (root / "nav.yaml").write_text("name: nav\ndescription: test\ndatasets:\n"
                                   f"  - {{path: {root}/data/nav, weight: 1.0, loss: action, stages: [sft]}}\n")
    config = shipped_stage_config("sft", "qwen-vla-tiny", {
        "batch_size": 4, "warmup_steps": 1, "steps": 2, "save_every": 2, "mixture": str(root / "nav.yaml"),
        "branch": "teleop"})
    load_stage_module("sft").main(config, root / "sft")
    return root / "sft"


def nav_observations(count: int, seed: int = 0) -> list[dict]:
    """``count`` MobileNav start observations (layout seeds ``seed..``), as the policy sees them (dataset "nav")."""
    import numpy as np

    from unified_vla.envs.vector import make_vector_env, policy_observation, reset_envs

    envs = make_vector_env("uvla/MobileNav-v0", count, mode="sync")
    try:
        obs, _ = reset_envs(envs, np.ones(count, dtype=bool), [seed + i for i in range(count)])
    finally:
        envs.close()
    return [policy_observation(obs, i, "sim_base", "nav") for i in range(count)]


# ---- a one-dataset workspace and `uvla stage` through the CLI (tests of checkpoints and faults) -------------------
QUICK_STAGE_SETS = {"batch_size": 4, "warmup_steps": 0, "log_every": 1, "save_every": 1, "num_workers": 0, "threads": 1}


def write_stage_workspace(root):
    """``root/base`` (a fake sim_base dataset of 2 episodes) and ``root/mix.yaml`` over it, for every stage."""
    import textwrap

    from unified_vla.data.fake import write_fake_dataset

    write_fake_dataset(root / "base", "sim_base", [6, 7], image_size=8)
    (root / "mix.yaml").write_text(textwrap.dedent(f"""\
        name: mix
        datasets:
          - {{path: {root}/base, weight: 1, stages: [t2a, cpt, sft]}}
        """))
    return root


def invoke_stage(runner, stage: str, out, workspace, *extra: str, steps: int = 1, **sets):
    """``uvla stage STAGE --out OUT --mixture WORKSPACE/mix.yaml`` with the quick settings, through typer's runner."""
    from unified_vla.cli.main import app

    args = [f"--set={k}={v}" for k, v in {**QUICK_STAGE_SETS, "steps": steps, **sets}.items()]
    return runner.invoke(app, ["stage", stage, "--out", str(out), "--mixture", str(workspace / "mix.yaml"), *args, *extra])

