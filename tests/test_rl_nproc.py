"""``uvla stage rl --nproc N``: 2 gloo processes at N/2 envs each make one process's PPO update on the same rollouts;
the ranks' envs play the layouts one process with all the envs would; the CLI runs end to end with one writer;
``--device`` is resolved or refused in one line."""

from __future__ import annotations

import json
import os
import socket
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import nav_observations
from typer.testing import CliRunner

from unified_vla.cli.main import app
from unified_vla.errors import ConfigError

runner = CliRunner()
PRESET = "qwen-vla-tiny"
ENV = "uvla/MobileNav-v0"
ENVS, HALF = 8, 4  # one process's envs, each of the two processes' share
# several minibatches an epoch (16 rows in 6, 6, 4), each split unevenly between the ranks; a learning rate at which
# the weights move by far more than the tolerance
UPDATE = {"env": ENV, "iterations": 5, "epochs": 2, "minibatch_size": 6, "lr": 1e-3, "grad_clip": 0.5}


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _learner(state: dict):
    """The tiny model, its critic and optimiser, from the saved starting weights (the same in every process)."""
    from unified_vla.models.modeling import build_model
    from unified_vla.presets import get_preset
    from unified_vla.rl.value import build_rl_optimizer, value_head_for

    model = build_model(get_preset(PRESET))
    model.load_state_dict(state["model"])
    model.configure_stage(freeze_backbone=True, text_only=False)
    value_head = value_head_for(model, 64)
    value_head.load_state_dict(state["value_head"])
    config = _config()
    optimizer = build_rl_optimizer([p for p in model.parameters() if p.requires_grad], value_head, config.lr,
                                   config.critic_lr_mult)
    return model, value_head, optimizer


def _config():
    from unified_vla.rl.config import shipped_rl_config

    return shipped_rl_config(PRESET, UPDATE)


def _trained(model, value_head) -> dict[str, torch.Tensor]:
    return {**{f"model.{k}": p.detach().clone() for k, p in model.named_parameters() if p.requires_grad},
            **{f"value_head.{k}": p.detach().clone() for k, p in value_head.named_parameters()}}


def _update(state: dict, part: dict, generator_seed: int, ctx=None) -> tuple[dict, dict]:
    from unified_vla.rl.update import ppo_update

    model, value_head, optimizer = _learner(state)
    model.train()
    stats = ppo_update(model, value_head, optimizer, part["rows"], part["advantages"], part["returns"],
                       config=_config(), num_steps=model.preset.flow.num_inference_steps,
                       generator=torch.Generator().manual_seed(generator_seed), ctx=ctx)
    return _trained(model, value_head), stats


def _update_worker(rank: int, world_size: int, port: int, folder: str) -> None:
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), WORLD_SIZE=str(world_size),
                      LOCAL_RANK=str(rank))
    torch.set_num_threads(1)
    from unified_vla.training.distributed import init_distributed, shutdown

    ctx = init_distributed(backend="gloo")
    saved = torch.load(Path(folder) / "update.pt", weights_only=True)
    # each rank seeds its generator apart: the update must draw the minibatches from rank 0's stream everywhere
    params, stats = _update(saved["state"], saved["halves"][rank], generator_seed=7 + rank, ctx=ctx)
    if ctx.is_main:
        torch.save({"params": params, "stats": stats}, Path(folder) / "two.pt")
    shutdown(ctx)


def _rollout_halves() -> tuple[dict, list[dict]]:
    """Two decisions in 8 MobileNav layouts with the stochastic sampler, random sparse rewards; each half of the envs
    as one rank would hold it (its buffer flattened, its GAE), and the starting weights."""
    from unified_vla.action_space import ChannelStats
    from unified_vla.models.modeling import build_model
    from unified_vla.policy import Policy
    from unified_vla.presets import get_preset
    from unified_vla.rl.ppo import gae
    from unified_vla.rl.rollout import RolloutBuffer, act, select_rows
    from unified_vla.rl.value import value_head_for

    torch.manual_seed(0)
    model = build_model(get_preset(PRESET))
    model.configure_stage(freeze_backbone=True, text_only=False)
    generator = torch.Generator().manual_seed(1)
    with torch.no_grad():  # a fresh adaLN-Zero expert outputs exactly 0: perturb it, and the critic's last layer
        for param in model.expert.parameters():
            param.add_(0.05 * torch.randn(param.shape, generator=generator))
        value_head = value_head_for(model, 64)
        for param in value_head.parameters():
            param.add_(0.05 * torch.randn(param.shape, generator=generator))
    stats = ChannelStats.from_array(np.random.default_rng(0).uniform(-1, 1, (100, 3)))
    policy = Policy(model, action_stats={"nav": stats})
    steps = []
    for t, seed in enumerate((0, ENVS)):
        _, record = act(policy, value_head, nav_observations(ENVS, seed=seed), 4, 0.5, "one", 10, generator,
                        time=torch.full((ENVS,), t / 2))
        steps.append(record)
    rewards = (torch.rand(2, ENVS, generator=generator) > 0.5).float()  # [T, N]
    dones = torch.tensor([[0, 1, 0, 0, 1, 0, 0, 1], [1, 0, 0, 1, 0, 0, 1, 0]], dtype=torch.float32)
    last_value = torch.randn(ENVS, generator=generator)
    full_advantages, _ = gae(rewards, torch.stack([s["values"] for s in steps]), dones, last_value, 0.99, 0.95)
    halves = []
    for envs in (torch.arange(HALF), torch.arange(HALF, ENVS)):
        buffer = RolloutBuffer(rewards=list(rewards[:, envs]), dones=list(dones[:, envs]))
        for record in steps:
            for key, value in record.items():
                getattr(buffer, key).append(select_rows(value, envs) if key == "frozen" else value[envs])
        advantages, returns = gae(buffer.stacked("rewards"), buffer.stacked("values"), buffer.stacked("dones"),
                                  last_value[envs], 0.99, 0.95)
        assert torch.equal(advantages, full_advantages[:, envs])  # GAE is per env: a rank's share needs no other's
        halves.append({"rows": buffer.flatten(model.frozen_layout()), "advantages": advantages.reshape(-1),
                       "returns": returns.reshape(-1)})
    state = {"model": model.state_dict(), "value_head": value_head.state_dict()}
    return state, halves


def _joined(halves: list[dict], layout) -> dict:
    """One process's buffer of the same rollouts: the ranks' rows in rank order."""
    from unified_vla.rl.rollout import concat_frozen

    rows = {key: (concat_frozen([h["rows"][key] for h in halves], layout) if key == "frozen"
                  else torch.cat([h["rows"][key] for h in halves])) for key in halves[0]["rows"]}
    return {"rows": rows, "advantages": torch.cat([h["advantages"] for h in halves]),
            "returns": torch.cat([h["returns"] for h in halves])}


def test_two_gloo_processes_at_half_the_envs_make_one_process_update(tmp_path):
    """The whole PPO update (2 epochs of 3 minibatches, advantage normalisation, clipped losses, gradient clipping,
    AdamW on the expert and the critic) in 2 processes on 4 envs' rows each equals 1 process's on the 8 envs'
    rows: the minibatches, the normalisation and the loss means are global, the gradients summed."""
    import torch.multiprocessing as mp

    from unified_vla.models.modeling import build_model
    from unified_vla.presets import get_preset

    state, halves = _rollout_halves()
    torch.save({"state": state, "halves": halves}, tmp_path / "update.pt")
    mp.start_processes(_update_worker, args=(2, _free_port(), str(tmp_path)), nprocs=2, start_method="spawn", join=True)
    two = torch.load(tmp_path / "two.pt", weights_only=True)
    layout = build_model(get_preset(PRESET)).frozen_layout()
    one_params, one_stats = _update(state, _joined(halves, layout), generator_seed=7)
    start = {f"model.{k}": v for k, v in state["model"].items()} | {f"value_head.{k}": v
                                                                     for k, v in state["value_head"].items()}
    moved = max(float((one_params[k] - start[k]).abs().max()) for k in one_params)
    assert moved > 1e-3, moved  # the update did something the comparison can see
    assert one_params.keys() == two["params"].keys()
    worst = max(float((one_params[k] - two["params"][k]).abs().max()) for k in one_params)
    assert worst <= 1e-5, worst
    assert one_stats["updates"] == two["stats"]["updates"] == 6
    for key in ("policy_loss", "value_loss", "approx_kl", "clip_fraction", "actor_grad_norm", "explained_variance",
                "first_ratio_mean"):
        assert two["stats"][key] == pytest.approx(one_stats[key], abs=1e-5), key


def test_the_ranks_envs_play_the_layouts_of_one_process_with_all_the_envs():
    """First episodes: rank r's env i is env r N + i of one process (groups too); later ones interleave, disjoint
    from each other and from the next iteration's, without the ranks asking each other."""
    from unified_vla.rl.rollout import first_episodes, later_episode

    for group in (1, 2):
        one = first_episodes(10, 8, group)
        assert first_episodes(10, 4, group, rank=0) + first_episodes(10, 4, group, rank=1) == one
    assert first_episodes(10, 4, 2, rank=1) == [12, 12, 13, 13]  # groups stay inside a rank
    base = 10 + 8  # past the 8 first episodes
    later = {rank: [later_episode(base, k, rank, 2) for k in range(3)] for rank in (0, 1)}
    assert not set(later[0]) & set(later[1]) and min(later[0] + later[1]) == base
    next_iteration = base + 2 * 3  # the stage's: the largest next index over the ranks
    assert max(later[0] + later[1]) < next_iteration
    assert [later_episode(base, k) for k in range(3)] == [18, 19, 20]  # one process: the episodes in order


def test_rl_device_is_resolved_or_refused_naming_the_option(tmp_path):
    from unified_vla.cli.stage import rl_device

    has_gpu = torch.cuda.is_available() and torch.cuda.device_count() > 0
    assert rl_device("auto", 1) == ("cuda" if has_gpu else "cpu") and rl_device("cpu", 4) == "cpu"
    with pytest.raises(ConfigError) as err:
        rl_device("tpu", 1)
    assert (err.value.field, err.value.value) == ("--device", "tpu")
    if not has_gpu:
        with pytest.raises(ConfigError) as err:
            rl_device("cuda", 1)
        assert (err.value.field, err.value.value) == ("--device", "cuda") and "use --device cpu" in str(err.value)
        result = runner.invoke(app, ["stage", "rl", "--out", str(tmp_path / "rl"), "--env", ENV, "--init", "x",
                                     "--device", "cuda"])
        assert result.exit_code == 2 and "--device" in result.stderr and "cuda" in result.stderr, result.output
    help_text = runner.invoke(app, ["stage", "rl", "--help"], env={"COLUMNS": "200"}).output
    assert "--nproc" in help_text and "--device" in help_text


@pytest.mark.slow
def test_uvla_stage_rl_nproc_2_runs_end_to_end_with_one_writer(tiny_nav_sft, tmp_path):
    """Two processes of one MobileNav env each, one whole episode an iteration: one checkpoint, one metrics row an
    iteration (rank 0's) counting both ranks' episodes, the RL lineage."""
    from unified_vla.training.checkpoint import list_checkpoints, load_checkpoint

    sets = {"iterations": 1, "value_warmup_iterations": 0, "epochs": 1, "minibatch_size": 8, "eval_episodes": 1, "eval_num_envs": 1,
            "eval_every": 1, "save_every": 1}
    out = tmp_path / "rl"
    result = runner.invoke(app, ["stage", "rl", "--nproc", "2", "--init", str(tiny_nav_sft), "--env", ENV,
                                 "--num-envs", "1", "--out", str(out), "--device", "cpu",
                                 *[f"--set={k}={v}" for k, v in sets.items()]])
    assert result.exit_code == 0, result.output
    assert [p.name for p in list_checkpoints(out)] == ["step_00000001"]
    meta, _ = load_checkpoint(out)
    assert meta.lineage.stage == "rl" and meta.step == 1
    assert meta.trainer_state["episode"] >= 2  # past both ranks' first episodes
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [0, 1]  # rank 0 alone logs
    assert rows[1]["episodes"] >= 2 and 0.0 <= rows[1]["rollout_success"] <= 1.0  # both ranks' first episodes
    evaluations = json.loads((out / "evaluations.json").read_text())
    assert [e["iteration"] for e in evaluations] == [0, 1] and evaluations[1]["env_chunks"] > 0


@pytest.mark.slow
def test_the_rl_bench_times_one_and_two_processes():
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, str(root / "bench" / "rl.py"), "--num-envs", "2", "--chunks", "2", "--epochs",
                          "1", "--minibatch", "2", "--iterations", "1", "--nproc", "1,2"],
                         capture_output=True, text=True, timeout=600, cwd=root)
    assert out.returncode == 0, out.stderr[-2000:]
    report = json.loads(out.stdout)
    assert [report["nproc"][c]["envs_per_process"] for c in ("1", "2")] == [2, 1]
    assert all(report["nproc"][c]["samples_per_s"] > 0 for c in ("1", "2")) and report["speedup_2_over_1"] > 0
