"""PPO's pure parts: GAE against a naive loop, the clipped losses on hand-worked numbers."""

from __future__ import annotations

import torch

from unified_vla.rl.ppo import explained_variance, gae, normalize_advantages, policy_loss, value_loss


def _naive_gae(rewards, values, dones, last_value, gamma, lam):
    steps, envs = rewards.shape
    advantages = [[0.0] * envs for _ in range(steps)]
    for n in range(envs):
        running = 0.0
        for t in reversed(range(steps)):
            next_value = float(last_value[n]) if t == steps - 1 else float(values[t + 1, n])
            keep = 1.0 - float(dones[t, n])
            delta = float(rewards[t, n]) + gamma * next_value * keep - float(values[t, n])
            running = delta + gamma * lam * keep * running
            advantages[t][n] = running
    advantages = torch.tensor(advantages)
    return advantages, advantages + values


def test_gae_equals_a_naive_reversed_loop_with_random_dones_and_a_bootstrap():
    generator = torch.Generator().manual_seed(0)
    steps, envs = 13, 5
    rewards = (torch.rand(steps, envs, generator=generator) > 0.8).float()
    values = torch.randn(steps, envs, generator=generator)
    dones = (torch.rand(steps, envs, generator=generator) > 0.7).float()
    last_value = torch.randn(envs, generator=generator)
    got = gae(rewards, values, dones, last_value, 0.99, 0.95)
    want = _naive_gae(rewards, values, dones, last_value, 0.99, 0.95)
    assert torch.allclose(got[0], want[0], atol=1e-5) and torch.allclose(got[1], want[1], atol=1e-5)


def test_gae_does_not_bootstrap_across_an_episode_end():
    rewards = torch.tensor([[0.0], [1.0], [0.0]])
    values = torch.tensor([[0.5], [0.5], [0.5]])
    dones = torch.tensor([[0.0], [1.0], [0.0]])
    advantages, returns = gae(rewards, values, dones, torch.tensor([100.0]), gamma=1.0, lam=1.0)
    assert returns[:2, 0].tolist() == [1.0, 1.0]  # the success ends the episode: the 100 is not seen
    assert returns[2, 0] == 100.0


def test_policy_loss_at_ratio_one_has_no_clipping_and_is_minus_the_mean_advantage():
    old = torch.randn(64)
    advantages = torch.randn(64)
    loss, diag = policy_loss(old.clone(), old, advantages, clip_eps=0.2)
    assert diag["clip_fraction"] == 0.0 and diag["ratio_mean"] == 1.0 and abs(diag["approx_kl"]) < 1e-7
    assert torch.allclose(loss, -advantages.mean())


def test_policy_loss_clips_a_ratio_past_one_plus_eps_for_a_positive_advantage():
    new, old = torch.log(torch.tensor([2.0])), torch.zeros(1)
    loss, diag = policy_loss(new, old, torch.tensor([1.0]), clip_eps=0.2)
    assert torch.allclose(loss, torch.tensor(-1.2)) and diag["clip_fraction"] == 1.0
    loss, _ = policy_loss(new, old, torch.tensor([-1.0]), clip_eps=0.2)  # negative advantage: not clipped
    assert torch.allclose(loss, torch.tensor(2.0))


def test_value_loss_takes_the_worse_of_clipped_and_unclipped():
    # old 0, new 1, return 1: unclipped error 0, clipped value 0.2 -> error 0.64 -> 0.5 * 0.64
    assert torch.allclose(value_loss(torch.tensor([1.0]), torch.tensor([0.0]), torch.tensor([1.0]), 0.2), torch.tensor(0.32))
    assert torch.allclose(value_loss(torch.tensor([1.0]), torch.tensor([0.0]), torch.tensor([1.0]), None), torch.tensor(0.0))


def test_explained_variance_and_advantage_normalisation():
    target = torch.randn(100)
    assert abs(explained_variance(target, target) - 1.0) < 1e-6
    assert abs(explained_variance(torch.full((100,), float(target.mean())), target)) < 1e-6
    normal = normalize_advantages(target * 3 + 2)
    assert abs(float(normal.mean())) < 1e-5 and abs(float(normal.std()) - 1) < 1e-4


def test_group_advantages_are_each_return_minus_its_layout_groups_mean():
    from unified_vla.rl.ppo import group_advantages

    returns = torch.tensor([1.0, 0.0, 0.0, 0.0, 1.0, 1.0])  # groups of 3: (1, 0, 0), (0, 1, 1)
    expected = torch.tensor([2 / 3, -1 / 3, -1 / 3, -2 / 3, 1 / 3, 1 / 3])
    assert torch.allclose(group_advantages(returns, 3), expected)
    assert torch.equal(group_advantages(torch.ones(4), 2), torch.zeros(4))  # all succeeded: nothing to learn
