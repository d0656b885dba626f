"""``actor: noise`` (unified_vla/rl/noise_actor.py): PPO over the frozen flow policy's initial noise.

Iteration 0 must be the SFT policy itself, the log-probability an exact Gaussian over the body's noise cells, the
expert and the VLM must never move, an ``uvla eval`` of the checkpoint must sample from the actor, and the update
must learn (a bandit through the real sampler)."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
from safetensors.torch import load_file

from unified_vla.training.stage_scripts import load_stage_module
from unified_vla.errors import ConfigError
from unified_vla.rl.config import shipped_rl_config
from unified_vla.rl.noise_actor import NoiseActor, noise_actor_for
from unified_vla.training.checkpoint import list_checkpoints
from conftest import nav_observations

ENV = "uvla/MobileNav-v0"
QUICK = {"env": ENV, "num_envs": 2, "iterations": 1, "rollout_chunks": 2, "epochs": 2, "minibatch_size": 4,
         "eval_episodes": 1, "eval_every": 1, "save_every": 1, "value_warmup_iterations": 0, "actor": "noise",
         "lr": 3e-4}
PPO = SimpleNamespace(epochs=4, minibatch_size=32, noise_level=0.5, normalize_advantages=True, clip_eps=0.2,
                      value_clip_eps=0.2, value_coef=0.5, grad_clip=1.0, target_kl=None)


@pytest.fixture(scope="module")
def sft_run(tiny_nav_sft) -> Path:
    """A 2-step SFT run of qwen-vla-tiny on 3 MobileNav demos (conftest's, shared by the session: read only)."""
    return tiny_nav_sft


def _policy(sft_run, seed: int = 0):
    """The tiny SFT policy with its expert perturbed (a fresh adaLN-Zero expert outputs 0 whatever the noise)."""
    from unified_vla.policy import load_policy

    policy, _, _ = load_policy(sft_run)
    policy.model.configure_stage(freeze_backbone=True, text_only=False)
    policy.model.requires_grad_(False)
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for param in policy.model.expert.parameters():
            param.add_(0.05 * torch.randn(param.shape, generator=generator))
    return policy


def test_a_fresh_actor_is_the_sft_policys_noise_and_predicts_what_it_predicts(sft_run):
    policy = _policy(sft_run)
    actor = noise_actor_for(policy.model, hidden_width=32, init_std=1.0)
    mean, std = actor(torch.randn(5, policy.model.vlm.config.text_config.hidden_size))
    assert mean.shape == (5, policy.model.preset.action.horizon, policy.model.preset.action.action_dim)
    assert torch.equal(mean, torch.zeros_like(mean)) and torch.equal(std, torch.ones_like(std))
    observations = nav_observations(2)
    torch.manual_seed(7)
    plain = policy.predict_batch(observations)
    policy.noise_actor = actor
    torch.manual_seed(7)
    steered = policy.predict_batch(observations)
    assert all((a == b).all() for a, b in zip(plain, steered, strict=True))  # iteration 0 = the SFT policy, bit for bit
    with torch.no_grad():
        actor.net[-1].bias.fill_(2.0)  # a moved actor must change what is predicted
    torch.manual_seed(7)
    moved = policy.predict_batch(observations)
    assert any(abs(a - b).max() > 1e-3 for a, b in zip(plain, moved, strict=True))


def test_the_rollout_log_prob_is_the_gaussian_of_the_drawn_noise_over_the_bodys_cells(sft_run):
    from unified_vla.rl.rollout import act
    from unified_vla.rl.value import ValueHead

    policy = _policy(sft_run)
    model = policy.model
    width = model.vlm.config.text_config.hidden_size
    actor = noise_actor_for(model, 32, 0.7)
    with torch.no_grad():
        for param in actor.parameters():
            param.add_(0.1 * torch.randn(param.shape))
    native, record = act(policy, ValueHead(width), nav_observations(3), 4, 0.5, "first", 10,
                         torch.Generator().manual_seed(0), noise_actor=actor)
    assert len(native) == 3 and native[0].shape[1] == 3  # sim_base: dx, dy, dtheta
    cells = record["logprob_mask"]
    body = torch.zeros_like(cells)
    body[:, :, :3] = True
    assert torch.equal(cells, record["action_mask"].bool() & body)  # the body's 3 channels on its chunk's steps
    assert cells.sum() == 3 * 8 * 3  # 3 observations x an 8-step chunk x 3 channels
    mean, std = actor(record["pooled"])
    expected = (torch.distributions.Normal(mean, std.expand_as(mean)).log_prob(record["noise"]) * cells).flatten(1).sum(1)
    torch.testing.assert_close(record["log_prob"], expected, atol=1e-5, rtol=1e-6)
    assert "frozen" not in record and "x_t" not in record  # the update never runs the expert


def test_ppo_on_the_noise_moves_the_actor_only_ratio_one_first_and_learns_a_bandit(sft_run):
    """Reward: the executed turn exceeds the start's median. The actor must climb from ~0.5 to >= 0.85 (measured:
    0.5 -> 1.0 in ~6 iterations of 32 chunks at lr 3e-3) while every expert and VLM weight stays as it was."""
    from unified_vla.rl.ppo import gae
    from unified_vla.rl.rollout import RolloutBuffer, act
    from unified_vla.rl.update import ppo_update
    from unified_vla.rl.value import ValueHead, build_rl_optimizer

    torch.manual_seed(0)
    policy = _policy(sft_run)
    model = policy.model
    before = {k: v.clone() for k, v in model.state_dict().items()}
    width = model.vlm.config.text_config.hidden_size
    actor, value_head = noise_actor_for(model, 64, 1.0), ValueHead(width)
    actor_before = {k: v.clone() for k, v in actor.state_dict().items()}
    optimizer = build_rl_optimizer(list(actor.parameters()), value_head, 3e-3, 20.0)
    observations = nav_observations(1) * 32
    generator = torch.Generator().manual_seed(0)
    threshold, rewards, first = None, [], None
    for _ in range(12):
        native, record = act(policy, value_head, observations, 4, 0.5, "first", 10, generator, noise_actor=actor)
        turn = torch.tensor([float(chunk[:4, 2].mean()) for chunk in native])  # [32] the executed steps' mean dtheta
        threshold = float(turn.median()) if threshold is None else threshold
        reward = (turn > threshold).float()
        rewards.append(float(reward.mean()))
        buffer = RolloutBuffer(**{k: [v] for k, v in record.items()}, rewards=[reward], dones=[torch.ones(32)])
        advantages, returns = gae(reward[None], record["values"][None], torch.ones(1, 32), torch.zeros(32), 0.99, 0.95)
        stats = ppo_update(model, value_head, optimizer, buffer.flatten({}), advantages.reshape(-1), returns.reshape(-1),
                           config=PPO, num_steps=10, generator=generator, noise_actor=actor)
        first = first or stats
    assert first["first_ratio_mean"] == pytest.approx(1.0, abs=1e-5) and first["first_clip_fraction"] == 0.0
    assert rewards[0] <= 0.6 and min(rewards[-3:]) >= 0.85, rewards
    assert all(torch.equal(before[k], v) for k, v in model.state_dict().items())
    assert any(not torch.equal(actor_before[k], v) for k, v in actor.state_dict().items())


def test_the_stage_keeps_the_model_saves_the_actor_and_uvla_eval_samples_from_it(sft_run, tmp_path):
    from unified_vla.policy import load_policy

    config = shipped_rl_config("qwen-vla-tiny", QUICK)
    result = load_stage_module("rl").main(config, tmp_path / "rl", init=str(sft_run), progress=False)
    checkpoint = list_checkpoints(tmp_path / "rl")[-1]
    assert (checkpoint / "noise_actor.safetensors").exists() and (checkpoint / "value_head.safetensors").exists()
    parent = load_file(str(list_checkpoints(sft_run)[-1] / "model.safetensors"))
    child = load_file(str(checkpoint / "model.safetensors"))
    assert all(torch.equal(parent[k], child[k]) for k in parent)  # VLM and expert both frozen
    assert result.history[0]["first_ratio_mean"] == pytest.approx(1.0, abs=1e-5)
    assert [e["iteration"] for e in result.evaluations] == [0, 1]  # the evaluator ran with the actor attached
    policy, _, _ = load_policy(tmp_path / "rl")
    assert isinstance(policy.noise_actor, NoiseActor)
    saved = load_file(str(checkpoint / "noise_actor.safetensors"))
    assert all(torch.equal(saved[k], v) for k, v in policy.noise_actor.state_dict().items())
    (checkpoint / "noise_actor.safetensors").unlink()
    with pytest.raises(ConfigError, match="noise_actor.safetensors"):
        load_policy(checkpoint)


def test_shared_noise_with_the_noise_actor_is_refused_by_name():
    with pytest.raises(ConfigError) as err:
        shipped_rl_config("qwen-vla-tiny", {**QUICK, "group_size": 2, "shared_noise": True})
    assert err.value.field == "shared_noise"
