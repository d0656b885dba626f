"""Fast learning checks (issue 22): a tiny model overfits a few samples and its *sampled* chunk
reconstructs the targets, and each suite env's scripted expert succeeds where a random policy does not.

Both are in the fast suite on purpose: the older versions (``test_overfit_one_mixed_batch`` in
test_models_training.py, ``test_expert_success_rate_over_100_seeds`` in test_envs_*.py) are ``slow``
and never run in CI. Expectations are independent of the code under test: the bound is what
predicting zeros scores on the same cells, and success is the env's own ``info["success"]``.
"""

from __future__ import annotations

import gymnasium as gym
import pytest
import numpy as np
import torch

import unified_vla.envs  # noqa: F401  (registers the ids)
from unified_vla.envs.experts import make_expert
from unified_vla.envs.registration import SUITE
from unified_vla.models.fake import fake_samples
from unified_vla.models.modeling import build_model
from unified_vla.presets import get_preset

# --------------------------------------------------------------------------------------------
# A tiny model overfits 4 samples; the chunk it samples by the Euler ODE reconstructs them.


def masked_mse(chunk: torch.Tensor, batch: dict) -> float:
    """Mean squared error over the data's valid cells of the whole batch (``data_mask``: what the
    samples carry, not the batch's ``action_mask``, which pi0's "mean" loss makes all ones)."""
    mask = batch["data_mask"].float()
    return float((((chunk.float() - batch["actions"].float()) ** 2) * mask).sum() / mask.sum())


def overfit_ratio(name: str, steps: int, lr: float, fixed_noise: bool) -> tuple[float, float, float]:
    """Train ``name`` on 4 fixed fake samples (no images) with ``compute_loss`` + AdamW, then
    sample from fixed noise. Returns (ratio before training, ratio after, zeros' MSE), where
    ratio = masked MSE(sampled, target) / masked MSE(0, target).

    ``fixed_noise``: every training step uses the sampling noise (one draw per sample, repeated
    over the preset's ``flow.noise_samples``) with fresh tau, so the model must learn the straight
    path from that noise to its target; otherwise noise and tau are fresh each step and the sampling
    noise is never seen in training."""
    torch.set_num_threads(1)
    torch.manual_seed(0)
    model = build_model(get_preset(name))
    samples = fake_samples(model.preset, 4, seed=0, images=False)
    batch = model.processor()(samples)
    batch["data_mask"] = torch.from_numpy(np.stack([s.action_mask for s in samples]))  # [4, H, K]
    noise = torch.randn(batch["actions"].shape, generator=torch.Generator().manual_seed(1))
    zeros = masked_mse(torch.zeros_like(batch["actions"]), batch)

    def ratio() -> float:
        model.eval()
        with torch.no_grad():
            return masked_mse(model.sample_actions(batch, noise=noise), batch) / zeros

    before = ratio()
    train_batch = dict(batch, noise=noise.repeat(model.preset.flow.noise_samples, 1, 1)) if fixed_noise else batch
    optimizer = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=0.0)
    generator = torch.Generator().manual_seed(0)
    model.train()
    for _ in range(steps):
        loss, _ = model.compute_loss(train_batch, generator=generator)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        optimizer.step()
        optimizer.zero_grad()
    return before, ratio(), zeros


def test_qwen_vla_tiny_sampled_chunk_reconstructs_four_overfit_samples():
    """qwen-vla-tiny, 4 samples of 4 bodies, 250 AdamW steps at lr 6e-3 with fresh (noise, tau)
    every step (8 draws per sample); sampled from noise never seen in training.

    Measured (1 thread, seed 0; machine shared with other jobs): zeros' masked MSE 0.205; sampled /
    zeros ratio 1.57 at step 50, 0.87 at 100, 0.38 at 150, 0.19 at 200, 0.107 at 250; the test takes ~29 s
    (~25 s of training). The untrained model's ratio is far above the bound."""
    before, after, zeros = overfit_ratio("qwen-vla-tiny", steps=250, lr=6e-3, fixed_noise=False)
    assert zeros > 0.1  # the targets are not near zero, so the bound means something
    assert before > 0.25, before  # untrained: the bound is not met by the starting point
    assert after < 0.25, f"masked MSE(sampled) / masked MSE(0) = {after:.3f} (measured 0.107)"


def test_pi0_tiny_sampled_chunk_reconstructs_four_overfit_samples():
    """pi0-tiny, 4 samples, 200 AdamW steps at lr 3e-3, with the sampling noise fixed in training
    (fresh tau). With fresh noise too it learns too slowly for the fast suite (measured ratio 2.0
    after 250 one-draw steps, 0.68 after 400 steps with 8 draws: 90 s). Still a check of train and
    sample together: the loss's target, the tau convention and the Euler direction must agree
    for the ODE from this noise to land on the targets.

    Measured (1 thread, seed 0): zeros' masked MSE 0.205; ratio 1.60 at step 50, 0.37 at 100,
    0.14 at 150, 0.045 at 200; the test takes ~9 s."""
    before, after, zeros = overfit_ratio("pi0-tiny", steps=200, lr=3e-3, fixed_noise=True)
    assert zeros > 0.1
    assert before > 0.25, before
    assert after < 0.25, f"masked MSE(sampled) / masked MSE(0) = {after:.3f} (measured 0.045)"


# --------------------------------------------------------------------------------------------
# Expert vs random success over seeds 0..9 in every suite env.

SEEDS = range(10)
# docs/design.md (100 seeds, bench/envs.py --success 100): expert 100% in the four MuJoCo envs,
# 99% HighwayParking, 98% SumoDrive; random 0% everywhere. On seeds 0..9 (measured): expert 10/10
# everywhere except HighwayParking 9/10; random 0/10 everywhere. Episodes depend on the seed only,
# so the thresholds leave room for numeric differences between machines, not for chance.
EXPERT_AT_LEAST = 8
RANDOM_AT_MOST = 2
# Measured wall time for the 10 expert + 10 random episodes (2 cores shared with other jobs):
# Tabletop 2.3 s, Handover 5-6 s, LiftBar 4.5-5 s, MobileNav 1.1-1.4 s, SumoDrive 1.7-2.4 s,
# HighwayParking 29-31 s (12 s for the 10 expert episodes, 17 s for the 10 random ones, which run to
# the 150-step limit). Each policy's 10 episodes stay under 30 s, so every env keeps 10 seeds.


def successes(env: gym.Env, policy) -> list[int]:
    """Seeds of ``SEEDS`` on which ``policy(obs)`` ends its episode with ``info["success"]``."""
    won = []
    for seed in SEEDS:
        obs, _ = env.reset(seed=seed)
        while True:
            obs, _, terminated, truncated, info = env.step(policy(obs))
            if terminated or truncated:
                break
        if info["success"]:
            won.append(seed)
    return won


@pytest.mark.parametrize("env_id", list(SUITE))
def test_expert_succeeds_on_most_of_ten_seeds_and_random_actions_do_not(env_id):
    env = gym.make(env_id)
    try:
        expert = make_expert(env)
        expert_won = successes(env, lambda obs: expert.act(obs)[0])
        env.action_space.seed(0)
        random_won = successes(env, lambda obs: env.action_space.sample())
    finally:
        env.close()
    assert len(expert_won) >= EXPERT_AT_LEAST, f"{env_id}: expert won seeds {expert_won} of 0..9"
    assert len(random_won) <= RANDOM_AT_MOST, f"{env_id}: random actions won seeds {random_won} of 0..9"
    assert len(expert_won) - len(random_won) >= 6
