"""The RL stage on a tiny SFT checkpoint: stored contexts, first-epoch ratio, stop-gradient critic,
optimiser groups, lineage, eval of the result, resume after SIGKILL, and the CLI."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file
from typer.testing import CliRunner

from unified_vla.cli.main import app
from unified_vla.training.stage_scripts import STAGES_DIR, load_stage_module
from unified_vla.errors import ConfigError
from unified_vla.rl.config import shipped_rl_config
from unified_vla.training.checkpoint import list_checkpoints
from unified_vla.training.config import shipped_config_files, shipped_config_paths
from conftest import nav_observations

runner = CliRunner()
ENV = "uvla/MobileNav-v0"
QUICK = {"env": ENV, "num_envs": 2, "iterations": 3, "rollout_chunks": 3, "epochs": 2, "minibatch_size": 4,
         "eval_episodes": 2, "eval_every": 2, "save_every": 1, "value_warmup_iterations": 1}


@pytest.fixture(scope="module")
def sft_run(tiny_nav_sft) -> Path:
    """A 2-step SFT run of qwen-vla-tiny on 3 MobileNav demos (conftest's, shared by the session: read only)."""
    return tiny_nav_sft


def _rl_config(**changes):
    return shipped_rl_config("qwen-vla-tiny", {**QUICK, **changes})


def _randomise(module: torch.nn.Module, seed: int = 0) -> None:
    """A fresh adaLN-Zero expert outputs exactly 0: perturb every weight so equivalences can fail."""
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for param in module.parameters():
            param.add_(0.05 * torch.randn(param.shape, generator=generator))


def _policy(sft_run):
    from unified_vla.policy import load_policy

    policy, _, _ = load_policy(sft_run)
    policy.model.configure_stage(freeze_backbone=True, text_only=False)
    _randomise(policy.model.expert)
    return policy


def test_every_shipped_rl_config_validates_and_sits_where_it_says():
    from unified_vla.presets import preset_names

    used = set()
    for preset in preset_names():
        config = shipped_rl_config(preset)
        used.update(shipped_config_files("rl", preset))
        assert config.preset == preset and config.stage == "rl"
        assert config.critic_lr_mult == 20.0 and config.clip_eps == 0.2
        assert (config.gamma, config.gae_lambda) == (0.99, 0.95)
    assert used == set(shipped_config_paths("rl")), "a shipped RL config no preset resolves to"


@pytest.mark.parametrize(("changes", "field", "value"), [
    ({"noise_level": 0.0}, "noise_level", 0.0), ({"sde_steps": "some"}, "sde_steps", "some"),
    ({"env": "uvla/Nowhere-v0"}, "env", "uvla/Nowhere-v0"), ({"iterations": 2, "value_warmup_iterations": 2},
                                                              "value_warmup_iterations", 2),
    ({"lr_actor": 1e-5}, "lr_actor", 1e-5), ({"progress_reward": -0.5}, "progress_reward", -0.5),
    ({"env": "uvla/TabletopPickPlace-v0", "progress_reward": 0.5}, "progress_reward", 0.5)])
def test_bad_rl_config_names_the_field_and_value(changes, field, value):
    with pytest.raises(ConfigError) as err:
        _rl_config(**changes)
    assert err.value.field == field and err.value.value == value


def test_a_frozen_context_padded_and_reused_gives_the_recomputed_velocity_and_value(sft_run):
    """Stored once per observation, right-padded to a longer prompt's length: the same v and pooled state."""
    from unified_vla.rl.rollout import concat_frozen, select_rows

    policy = _policy(sft_run)
    model = policy.model
    observations = nav_observations(2)
    observations[1]["instruction"] = "go to the red door, then wait there quietly for a while"  # a longer prompt
    batches = [policy.model_batch([obs])[0] for obs in observations]
    with torch.no_grad():
        frozen = [model.frozen_context(b) for b in batches]
        joined = concat_frozen(frozen, model.frozen_layout())
        assert joined["hidden"].shape[1] == max(f["hidden"].shape[1] for f in frozen) > frozen[0]["hidden"].shape[1]
        x = torch.randn(1, 16, 32)
        tau = torch.tensor([0.7])
        reference = model.velocity(model.prepare_context(batches[0]), x, tau)
        assert float(reference.abs().max()) > 1e-3  # the randomised expert does not output 0
        padded = model.context_from_frozen(select_rows(joined, torch.tensor([0])))
        assert torch.allclose(model.velocity(padded, x, tau), reference, atol=1e-5)
        assert torch.allclose(model.pooled_context(padded), model.pooled_context(model.prepare_context(batches[0])),
                              atol=1e-6)


def test_first_ppo_epoch_on_fresh_data_has_ratio_one_and_no_clipping(sft_run):
    from unified_vla.envs.vector import make_vector_env
    from unified_vla.rl.rollout import collect_rollout
    from unified_vla.rl.update import new_log_prob_and_value
    from unified_vla.rl.value import ValueHead

    policy = _policy(sft_run)
    value_head = ValueHead(policy.model.vlm.config.text_config.hidden_size)
    envs = make_vector_env(ENV, 2, mode="async", chunk_size=4)
    try:
        buffer, last_value, _ = collect_rollout(
            policy, value_head, envs, embodiment="sim_base", dataset="nav", chunks=3, execute_steps=4,
            noise_level=0.5, sde_steps="one", num_steps=10, generator=torch.Generator().manual_seed(0),
            first_episode=0, config_seed=0)
    finally:
        envs.close()
    rows = buffer.flatten(policy.model.frozen_layout())
    assert rows["log_prob"].shape == (6,) and last_value.shape == (2,)
    executed = rows["logprob_mask"]
    assert executed[:, :4, :3].all() and not executed[:, 4:].any() and not executed[:, :, 3:].any()
    policy.model.train()
    new_log_prob, new_value = new_log_prob_and_value(policy.model, value_head, rows, torch.arange(6), 10, 0.5)
    ratio = (new_log_prob - rows["log_prob"]).exp()
    assert torch.allclose(ratio, torch.ones(6), atol=1e-4), ratio
    assert float(((ratio - 1).abs() > 0.2).float().mean()) == 0.0
    assert torch.allclose(new_value, rows["values"], atol=1e-6)
    assert new_log_prob.requires_grad  # the actor gets a gradient through the stored transition


def test_the_value_loss_moves_neither_the_vlm_nor_the_actor(sft_run):
    from unified_vla.rl.value import ValueHead

    policy = _policy(sft_run)
    model = policy.model
    for param in model.parameters():  # even a VLM left trainable by mistake gets nothing through the critic
        param.requires_grad_(True)
    value_head = ValueHead(model.vlm.config.text_config.hidden_size)
    _randomise(value_head)
    batch, _ = policy.model_batch(nav_observations(2))
    model.backbone_frozen = False  # let the backbone build a graph, so a missing stop-gradient would show
    context = model.prepare_context(batch)
    loss = (value_head(model.pooled_context(context), torch.zeros(2)) - 1.0).pow(2).mean()
    loss.backward()
    assert all(p.grad is None or not p.grad.any() for p in model.parameters())
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in value_head.parameters())


def test_the_critic_learning_rate_is_the_multiplier_times_the_actors(sft_run):
    from unified_vla.rl.value import ValueHead, build_rl_optimizer

    policy = _policy(sft_run)
    model = policy.model
    value_head = ValueHead(model.vlm.config.text_config.hidden_size)
    actor = [p for p in model.parameters() if p.requires_grad]
    optimizer = build_rl_optimizer(actor, value_head, lr=3e-5, critic_lr_mult=20.0)
    groups = {g["name"]: g for g in optimizer.param_groups}
    assert groups["critic"]["lr"] == pytest.approx(20.0 * groups["actor"]["lr"]) and groups["actor"]["lr"] == 3e-5
    in_groups = {id(p) for g in optimizer.param_groups for p in g["params"]}
    assert not any(id(p) in in_groups for p in model.vlm.parameters())  # the VLM is frozen
    assert {id(p) for p in model.expert.parameters()} <= in_groups
    assert {id(p) for p in value_head.parameters()} == {id(p) for p in groups["critic"]["params"]}


def test_rl_stage_trains_the_expert_only_records_lineage_and_evaluates(sft_run, tmp_path):
    from unified_vla.policy import load_policy
    from unified_vla.training.checkpoint import load_checkpoint

    # the progress term, so the 3-chunk rollouts carry a reward whatever the rooms: on the sparse reward alone no
    # episode ends within them, every advantage is 0 and the expert rightly does not move
    def rewarded(**changes):
        return _rl_config(**{"progress_reward": 0.5, **changes})

    result = load_stage_module("rl").main(rewarded(), tmp_path / "rl", init=str(sft_run), progress=False)
    checkpoint = list_checkpoints(tmp_path / "rl")[-1]
    meta, _ = load_checkpoint(checkpoint)
    assert meta.lineage.stage == "rl" and meta.lineage.parent["stage"] == "sft" and meta.step == 3
    parent = load_file(str(list_checkpoints(sft_run)[-1] / "model.safetensors"))
    child = load_file(str(checkpoint / "model.safetensors"))
    vlm_same = all(torch.equal(parent[k], child[k]) for k in parent if k.startswith("vlm."))
    expert_moved = any(not torch.equal(parent[k], child[k]) for k in parent if k.startswith("expert."))
    assert vlm_same and expert_moved
    assert (checkpoint / "value_head.safetensors").exists()
    assert [e["iteration"] for e in result.evaluations] == [0, 2, 3]
    assert all(e["episodes"] == 2 and 0 <= e["ci95"][0] <= e["success_rate"] <= e["ci95"][1] for e in result.evaluations)
    assert json.loads((tmp_path / "rl" / "evaluations.json").read_text()) == result.evaluations
    first = result.history[0]
    assert first["first_ratio_mean"] == pytest.approx(1.0, abs=1e-4) and first["first_clip_fraction"] == 0.0
    policy, _, _ = load_policy(tmp_path / "rl")  # uvla eval loads it like any stage's checkpoint
    assert policy.model.preset.name == "qwen-vla-tiny"
    with pytest.raises(ConfigError, match="already holds a run"):
        load_stage_module("rl").main(rewarded(), tmp_path / "rl", init=str(sft_run), progress=False)
    # --resume with more iterations extends a run into the one that had asked for them (constant lr) ...
    rl = load_stage_module("rl").main
    rl(rewarded(iterations=2), tmp_path / "short", init=str(sft_run), progress=False)
    extended = rl(rewarded(), tmp_path / "short", init=str(sft_run), resume=True, progress=False)
    longer = load_file(str(list_checkpoints(tmp_path / "short")[-1] / "model.safetensors"))
    assert list_checkpoints(tmp_path / "short")[-1].name == checkpoint.name
    assert all(torch.equal(longer[k], child[k]) for k in child)
    assert [e["iteration"] for e in extended.evaluations] == [0, 2, 3]
    # ... and refuses to shorten one, naming the field, its saved config untouched
    saved_config = (tmp_path / "short" / "config.yaml").read_text()
    with pytest.raises(ConfigError) as err:
        rl(rewarded(iterations=2), tmp_path / "short", init=str(sft_run), resume=True, progress=False)
    assert (err.value.field, err.value.value) == ("iterations", 2) and "already done 3" in str(err.value)
    assert (tmp_path / "short" / "config.yaml").read_text() == saved_config


def test_rl_resume_after_sigkill_is_bit_identical(sft_run, tmp_path):
    overrides = {**QUICK, "eval_every": 10, "eval_episodes": 1, "eval_num_envs": 1}
    sets = [f"--set={k}={v}" for k, v in overrides.items() if k not in ("env", "num_envs")]
    command = [sys.executable, str(STAGES_DIR / "rl.py"), "--env", ENV, "--num-envs", "2", "--init", str(sft_run), *sets]
    # the uninterrupted run goes beside the killed-then-resumed one (the suite runs one test at a time on 2 cores)
    straight = subprocess.Popen([*command, "--out", str(tmp_path / "b")], stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, text=True)
    env = {**os.environ, "UVLA_FAULT_KILL_AFTER_STEP": "2"}
    killed = subprocess.run([*command, "--out", str(tmp_path / "a")], env=env, capture_output=True, text=True)
    assert killed.returncode == -9, killed.stderr[-2000:]
    assert [p.name for p in list_checkpoints(tmp_path / "a")] == ["step_00000001", "step_00000002"]
    resumed = subprocess.run([*command, "--out", str(tmp_path / "a"), "--resume"], capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    _, straight_err = straight.communicate(timeout=600)
    assert straight.returncode == 0, straight_err[-2000:]
    for name in ("model.safetensors", "value_head.safetensors"):
        a = load_file(str(list_checkpoints(tmp_path / "a")[-1] / name))
        b = load_file(str(list_checkpoints(tmp_path / "b")[-1] / name))
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a), name


def test_rl_cli_documents_every_option_and_refuses_a_missing_init(tmp_path):
    help_text = runner.invoke(app, ["stage", "rl", "--help"], env={"COLUMNS": "200"}).output
    for option in ("--out", "--init", "--env", "--preset", "--config", "--num-envs", "--resume", "--set"):
        assert option in help_text, option
    result = runner.invoke(app, ["stage", "rl", "--out", str(tmp_path / "rl"), "--env", ENV])
    assert result.exit_code == 2 and "--init" in result.stderr
    result = runner.invoke(app, ["stage", "rl", "--out", str(tmp_path / "rl"), "--env", "uvla/Nope-v0", "--init", "x"])
    assert result.exit_code == 2 and "uvla/Nope-v0" in result.stderr


@pytest.mark.parametrize("preset_name", ["qwen-vla-tiny", "pi0-tiny"])
def test_both_presets_rebuild_the_context_from_the_stored_frozen_one_exactly(preset_name):
    """pi0 stores its whole cached prefix (keys / values included); Qwen-VLA its VLM states, the DiT's part rebuilt."""
    from unified_vla.models.fake import fake_samples
    from unified_vla.models.modeling import build_model
    from unified_vla.presets import get_preset
    from unified_vla.rl.rollout import concat_frozen, select_rows

    torch.manual_seed(0)
    model = build_model(get_preset(preset_name))
    model.configure_stage(freeze_backbone=True, text_only=False)
    _randomise(model, seed=1)
    samples = fake_samples(model.preset, batch_size=3, seed=2)
    processor = model.processor()
    alone = [processor([s]) for s in samples]  # prompts of different lengths: padding on concatenation
    h, k = model.preset.action.horizon, model.preset.action.action_dim
    x, tau = torch.randn(1, h, k), torch.tensor([0.6])
    with torch.no_grad():
        joined = concat_frozen([model.frozen_context(b) for b in alone], model.frozen_layout())
        for i, batch in enumerate(alone):
            reference = model.velocity(model.prepare_context(batch), x * batch["action_mask"], tau)
            assert float(reference.abs().max()) > 1e-3
            rebuilt = model.context_from_frozen(select_rows(joined, torch.tensor([i])))
            assert torch.allclose(model.velocity(rebuilt, x * batch["action_mask"], tau), reference, atol=1e-5), i


def test_ppo_through_the_real_sampler_and_update_learns_a_bandit(sft_run):
    """The learning check: reward = the executed turn exceeds the untrained policy's median.

    Catches sign errors anywhere in log-prob, ratio, advantage or optimiser groups: reward must
    climb from ~0.5 to >= 0.85 within 15 iterations of 32 samples (measured: 0.31 -> 1.0 in 7 on
    an SFT checkpoint with lr 1e-4), where a broken gradient leaves it near 0.5 or drives it to 0.
    """
    from types import SimpleNamespace

    from unified_vla.rl.flow_sde import sde_sample
    from unified_vla.rl.ppo import gae
    from unified_vla.rl.rollout import RolloutBuffer, executed_mask
    from unified_vla.rl.update import ppo_update
    from unified_vla.rl.value import ValueHead, build_rl_optimizer

    torch.manual_seed(0)
    policy = _policy(sft_run)
    model = policy.model
    value_head = ValueHead(model.vlm.config.text_config.hidden_size)
    optimizer = build_rl_optimizer([p for p in model.parameters() if p.requires_grad], value_head, 1e-4, 20.0)
    batch, _ = policy.model_batch(nav_observations(1) * 32)
    generator = torch.Generator().manual_seed(0)
    config = SimpleNamespace(epochs=4, minibatch_size=32, noise_level=0.5, normalize_advantages=True, clip_eps=0.2,
                             value_clip_eps=None, value_coef=0.5, grad_clip=1.0, target_kl=None)
    threshold, rewards = None, []
    for _ in range(15):
        model.eval()
        with torch.no_grad():
            frozen = model.frozen_context(batch)
            context = model.context_from_frozen(frozen)
            value = value_head(model.pooled_context(context), torch.zeros(32))  # every chunk a first one
            mask, run = batch["action_mask"], executed_mask(batch["action_mask"], 4)
            drawn = sde_sample(lambda x, tau: model.velocity(context, x, tau), torch.randn(32, 16, 32, generator=generator),
                               10, 0.5, run, mask, generator=generator)
        turn = drawn.chunk[:, :4, 2].mean(1)  # [32] the executed steps' mean (normalised) dtheta
        threshold = float(turn.median()) if threshold is None else threshold
        reward = (turn > threshold).float()
        rewards.append(float(reward.mean()))
        buffer = RolloutBuffer(frozen=[frozen], action_mask=[mask], logprob_mask=[run], x_t=[drawn.x_t],
                               x_next=[drawn.x_next], t=[drawn.t], log_prob=[drawn.log_prob], values=[value],
                               time=[torch.zeros(32)],
                               rewards=[reward], dones=[torch.ones(32)])
        advantages, returns = gae(reward[None], value[None], torch.ones(1, 32), torch.zeros(32), 0.99, 0.95)
        model.train()
        ppo_update(model, value_head, optimizer, buffer.flatten(model.frozen_layout()), advantages.reshape(-1),
                   returns.reshape(-1), config=config, num_steps=10, generator=generator)
    assert rewards[0] <= 0.6 and min(rewards[-3:]) >= 0.85, rewards


def test_grouped_rollouts_share_layout_seeds_and_train_on_first_episodes_only(sft_run, tmp_path):
    with pytest.raises(ConfigError) as err:
        _rl_config(group_size=3)  # 2 envs
    assert err.value.field == "group_size"
    result = load_stage_module("rl").main(_rl_config(group_size=2, iterations=1, value_warmup_iterations=0,
                                                     rollout_chunks=None, eval_every=5),
                                          tmp_path / "rl", init=str(sft_run), progress=False)
    row = result.history[0]
    assert row["first_ratio_mean"] == pytest.approx(1.0, abs=1e-4) and row["updates"] >= 1

    from unified_vla.envs.vector import make_vector_env
    from unified_vla.rl.rollout import collect_rollout, rollout_seed
    from unified_vla.rl.value import ValueHead

    policy = _policy(sft_run)
    envs = make_vector_env(ENV, 2, mode="async", chunk_size=4)
    try:
        buffer, _, next_episode = collect_rollout(
            policy, ValueHead(policy.model.vlm.config.text_config.hidden_size), envs, embodiment="sim_base",
            dataset="nav", chunks=10, execute_steps=4, noise_level=0.5, sde_steps="first", num_steps=10,
            generator=torch.Generator().manual_seed(0), first_episode=0, config_seed=0, group_size=2)
    finally:
        envs.close()
    firsts = [e for e in buffer.episodes if e["first"]]
    assert [e["seed"] for e in firsts] == [rollout_seed(0, 0)] * 2  # one layout, tried twice
    in_first = torch.stack(buffer.in_first)  # [T, N]
    assert in_first.shape == (10, 2) and bool(in_first[0].all())
    assert sorted(buffer.first_returns.tolist()) == sorted(float(e["success"]) for e in firsts)  # sparse reward


def test_progress_reward_reaches_the_rollouts_and_keeps_success_the_score(sft_run, tmp_path):
    """With ``progress_reward`` c an episode's return is success + c x (start distance - end distance), through
    the stage's config; the same iteration with the sparse reward has the same rollouts and successes."""
    import gymnasium as gym

    from unified_vla.envs.vector import make_vector_env
    from unified_vla.rl.rollout import collect_rollout
    from unified_vla.rl.value import ValueHead

    coef = 0.5
    policy = _policy(sft_run)
    envs = make_vector_env(ENV, 2, mode="async", chunk_size=4, progress_reward=coef)
    try:
        buffer, _, _ = collect_rollout(
            policy, ValueHead(policy.model.vlm.config.text_config.hidden_size), envs, embodiment="sim_base",
            dataset="nav", chunks=10, execute_steps=4, noise_level=0.5, sde_steps="first", num_steps=10,
            generator=torch.Generator().manual_seed(0), first_episode=0, config_seed=0)
    finally:
        envs.close()
    single = gym.make(ENV)
    for episode in buffer.episodes:
        start = single.reset(seed=episode["seed"])[1]["distance"]
        assert episode["return"] == pytest.approx(float(episode["success"]) + coef * (start - episode["distance"]),
                                                  abs=1e-5)
    single.close()
    runs = {c: load_stage_module("rl").main(_rl_config(iterations=1, value_warmup_iterations=0, eval_every=5, rollout_chunks=None,
                                                       progress_reward=c), tmp_path / f"rl-{c}", init=str(sft_run),
                                            progress=False).history[0] for c in (0.0, coef)}
    assert runs[coef]["rollout_success"] == runs[0.0]["rollout_success"]
    assert runs[coef]["rollout_distance"] == pytest.approx(runs[0.0]["rollout_distance"])  # the same drives
    assert runs[coef]["rollout_return"] != pytest.approx(runs[0.0]["rollout_return"])  # scored with the term


def test_shared_noise_starts_a_groups_rows_from_one_noise_and_draws_their_sde_steps_apart(sft_run):
    with pytest.raises(ConfigError) as err:
        _rl_config(shared_noise=True)  # group_size 1: nothing to share
    assert err.value.field == "shared_noise"

    import numpy as np

    from unified_vla.rl.rollout import act
    from unified_vla.rl.value import ValueHead

    policy = _policy(sft_run)
    rng = np.random.default_rng(0)  # any frame will do: the test is about where the noise comes from
    observation = {"embodiment": "sim_base", "dataset": "nav", "instruction": "go to the red door",
                   "images": {"ego": rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)},
                   "state": np.zeros(3, dtype=np.float32)}
    value_head = ValueHead(policy.model.vlm.config.text_config.hidden_size)

    def first_step(noise_group: int):
        _, record = act(policy, value_head, [observation] * 4, 4, 0.5, "first", 10,
                        torch.Generator().manual_seed(0), noise_group=noise_group)
        return record["x_t"][:, 0], record["x_next"][:, 0]  # [4, H, K]: the initial noise, the SDE draw from it

    start, drawn = first_step(noise_group=2)
    assert torch.equal(start[0], start[1]) and torch.equal(start[2], start[3])  # rows 0-1 and 2-3: one noise each
    assert not torch.equal(start[0], start[2])
    assert not torch.allclose(drawn[0], drawn[1])  # the credited SDE draws stay independent
    alone, _ = first_step(noise_group=1)
    assert not torch.equal(alone[0], alone[1])


def test_results_rl_refuses_a_kept_run_of_other_settings_but_extends_one_of_fewer_iterations(tmp_path):
    import yaml

    from unified_vla.recipes.results_rl import check_kept_run as _check_kept_run

    expected = _rl_config(progress_reward=0.5).model_dump()
    run = tmp_path / "rl-seed0"
    run.mkdir()
    _check_kept_run(run, expected)  # no run yet
    older = {k: v for k, v in {**expected, "iterations": 2}.items()
             if k != "progress_reward"}  # saved before the field existed: its default (0), not 0.5
    (run / "config.yaml").write_text(yaml.safe_dump(older))
    with pytest.raises(ConfigError) as err:
        _check_kept_run(run, expected)
    assert err.value.field == "--out" and "progress_reward: 0.0 there, 0.5 now" in str(err.value)
    assert "iterations:" not in str(err.value).replace("value_warmup_iterations", "")
    (run / "config.yaml").write_text(yaml.safe_dump({**expected, "iterations": 2}))
    _check_kept_run(run, expected)  # only iterations differ: the run is extended on resume


def test_the_rl_bench_prints_its_time_split_as_json():
    """bench/rl.py (the issue's time split of a PPO iteration) runs against the current rollout API."""
    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, str(root / "bench" / "rl.py"), "--num-envs", "1", "--chunks", "2", "--epochs", "1",
                          "--minibatch", "2", "--nproc", "0"], capture_output=True, text=True, timeout=300, cwd=root)
    assert out.returncode == 0, out.stderr[-2000:]
    report = json.loads(out.stdout)
    assert report["decisions"] == 2 and report["rollout_policy_s"] > 0 and report["update_s"] > 0
    assert report["rollout_s"] == pytest.approx(report["rollout_policy_s"] + report["rollout_env_s"], abs=2e-3)
    assert report["context_per_decision_batch_ms"]["reuse_stored"] > 0
