"""Issue 33, "Defects found by review": one test (or a few) per defect of the RL stage.

1. a large ``noise_level`` drew the stochastic step off the flow's marginal: bounded for ``sde_kind: sde``,
   ``sde_kind: cps`` (Flow-CPS) keeps it at any level;
2. SDE noise was drawn in cells the log-probability never credits;
3. ``sde_steps: all`` multiplied every step's ratio into one;
4. the value clip (0.2, in raw return units) held the critic back;
5. the critic saw neither time nor the proprio state (not Markov under time-outs);
6. the progress term was not potential-based.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch

from unified_vla.errors import ConfigError
from unified_vla.rl import flow_sde
from unified_vla.rl.config import shipped_rl_config
from unified_vla.rl.flow_sde import sde_sample, sde_step, transition_log_prob

ENV = "uvla/MobileNav-v0"
H, K = 6, 5
DATA_VAR = 0.25  # the probe's data: N(0, 0.25) per cell


def _probe_velocity(x: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
    """The exact flow velocity E[Y1 - Y0 | Y_tau = x] for data N(0, DATA_VAR), noise N(0, 1), Y_tau = (1 - tau) Y0 + tau Y1."""
    t = tau.reshape(-1, *([1] * (x.dim() - 1)))
    marginal = (1 - t) ** 2 * DATA_VAR + t**2
    return (t - (1 - t) * DATA_VAR) / marginal * x


def _marginal_var(t: float) -> float:
    return (1 - t) ** 2 * DATA_VAR + t**2


def _elementwise_velocity(x: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
    """Each cell's velocity depends on that cell only, so an un-credited cell's ODE is computable alone."""
    return torch.tanh(0.7 * x) - 0.3 * tau[:, None, None] + 0.1


def _masks(b: int):
    action_mask = torch.zeros(b, H, K, dtype=torch.bool)
    action_mask[:, :4, :3] = True  # 4 valid steps x 3 channels (the rest is padding)
    credited = action_mask.clone()
    credited[:, 2:] = False  # the env executes the first 2 steps
    return credited, action_mask


# ---- 1. the stochastic step stays on the marginal ----------------------------------------------------------------
@pytest.mark.parametrize("t", [1.0, 0.9])
def test_the_stochastic_step_keeps_the_marginal_variance_within_the_bound_and_cps_at_any_level(t):
    """x_t drawn from the exact marginal at t, one transition to t - dt: the variance of what it draws against the
    marginal's at t - dt. The SDE's grows as ~ a^4 (a = 2: ~6x, the issue's probe), which the config's bound refuses;
    Flow-CPS re-mixes the predicted noise with fresh noise on the unit circle, on the marginal at every level."""
    generator = torch.Generator().manual_seed(0)
    b, dt = 20_000, 0.1  # 10 denoising steps, the presets'
    x = math.sqrt(_marginal_var(t)) * torch.randn(b, 4, 4, generator=generator)
    tau = torch.full((b,), t)
    target = _marginal_var(t - dt)

    def drawn_var(level: float, kind: str) -> float:
        mean, std = sde_step(x, _probe_velocity(x, tau), tau, dt, level, kind=kind)
        return float((mean + std * torch.randn(x.shape, generator=generator)).var()) / target

    assert abs(drawn_var(0.5, "sde") - 1) < 0.08  # the default level
    assert abs(drawn_var(flow_sde.MAX_SDE_NOISE_LEVEL, "sde") - 1) < 0.2  # the bound
    assert drawn_var(2.0, "sde") > 3  # what the bound refuses
    for eta in (0.25, 0.5, 1.0):
        assert abs(drawn_var(eta, "cps") - 1) < 0.03, eta


def test_a_noise_level_past_the_sde_bound_is_refused_naming_the_field_and_cps_takes_it():
    with pytest.raises(ConfigError) as err:
        shipped_rl_config("qwen-vla-tiny", {"noise_level": 2.0})
    assert (err.value.field, err.value.value) == ("noise_level", 2.0) and str(flow_sde.MAX_SDE_NOISE_LEVEL) in str(err.value)
    assert "sde_kind: cps" in str(err.value)
    assert shipped_rl_config("qwen-vla-tiny", {"noise_level": 1.0, "sde_kind": "cps"}).sde_kind == "cps"
    with pytest.raises(ConfigError) as err:
        shipped_rl_config("qwen-vla-tiny", {"noise_level": 1.5, "sde_kind": "cps"})
    assert (err.value.field, err.value.value) == ("noise_level", 1.5)
    with pytest.raises(ConfigError) as err:
        shipped_rl_config("qwen-vla-tiny", {"sde_kind": "cps", "num_inference_steps": 1})
    assert (err.value.field, err.value.value) == ("num_inference_steps", 1)
    with pytest.raises(ConfigError) as err:
        shipped_rl_config("qwen-vla-tiny", {"sde_kind": "ddim"})
    assert err.value.field == "sde_kind"


@pytest.mark.parametrize("mode", ["one", "first", "all"])
def test_cps_draws_recompute_to_ratio_one_and_never_make_the_last_step_stochastic(mode):
    """Flow-CPS's last step (to t = 0) has no noise left (std 0): it stays deterministic, the others are Gaussian."""
    torch.manual_seed(1)
    mask = torch.ones(256, H, K, dtype=torch.bool)
    drawn = sde_sample(_elementwise_velocity, torch.randn(256, H, K), 4, 1.0, mask, mask, sde_steps=mode, kind="cps")
    assert torch.isfinite(drawn.log_prob).all()
    assert int(drawn.step_index.max()) <= 2  # of steps 0..3
    again = transition_log_prob(_elementwise_velocity, drawn.x_t, drawn.x_next, drawn.t, 4, 1.0, mask, mask, kind="cps")
    torch.testing.assert_close(again, drawn.log_prob, atol=1e-4, rtol=1e-6)
    with pytest.raises(ConfigError) as err:
        sde_sample(_elementwise_velocity, torch.randn(2, H, K), 1, 0.5, mask[:2], mask[:2], kind="cps")
    assert err.value.field == "num_steps"


# ---- 2. only credited cells are stochastic ------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["sde", "cps"])
def test_cells_outside_the_credited_set_take_the_plain_euler_step(kind):
    """The log-probability credits the executed rows x active channels only; noise drawn anywhere else would be
    randomness the update never sees. Outside them every step is the deterministic Euler step, so (with a velocity
    that reads each cell alone) those cells of the chunk are exactly the ODE's from the same initial noise."""
    torch.manual_seed(2)
    b, steps = 64, 5
    credited, action_mask = _masks(b)
    noise = torch.randn(b, H, K) * action_mask
    drawn = sde_sample(_elementwise_velocity, noise, steps, 0.5, credited, action_mask, sde_steps="all", kind=kind)
    ode, dt = noise.clone(), 1.0 / steps
    for i in range(steps):
        ode = (ode - dt * _elementwise_velocity(ode, torch.full((b,), 1.0 - i * dt))) * action_mask
    outside = action_mask & ~credited
    assert torch.equal(drawn.chunk[outside], ode[outside])
    step_v = _elementwise_velocity(drawn.x_t.flatten(0, 1), drawn.t.flatten()).view_as(drawn.x_t)
    euler = drawn.x_t - dt * step_v
    assert torch.equal(drawn.x_next[:, :, outside[0]], euler[:, :, outside[0]])
    assert not torch.allclose(drawn.x_next[:, :, credited[0]], euler[:, :, credited[0]])  # the credited ones are drawn


# ---- 3. sde_steps all: one ratio on the per-step scale ------------------------------------------------------------
def test_all_mode_log_prob_is_the_mean_of_its_steps_and_recomputes_to_ratio_one():
    """Ten per-step ratios multiplied make a ratio that leaves PPO's clip range from ten small moves: ``all``
    averages the per-step log-probabilities (RLinf's joint log-prob averaging), one ratio on the per-step scale."""
    torch.manual_seed(3)
    b, steps = 32, 10
    credited, action_mask = _masks(b)
    drawn = sde_sample(_elementwise_velocity, torch.randn(b, H, K), steps, 0.5, credited, action_mask, sde_steps="all")
    per_step = torch.stack([
        transition_log_prob(_elementwise_velocity, drawn.x_t[:, s:s + 1], drawn.x_next[:, s:s + 1], drawn.t[:, s:s + 1],
                            steps, 0.5, credited, action_mask) for s in range(steps)], 1)  # [B, steps]
    torch.testing.assert_close(drawn.log_prob, per_step.mean(1), atol=1e-4, rtol=1e-5)
    again = transition_log_prob(_elementwise_velocity, drawn.x_t, drawn.x_next, drawn.t, steps, 0.5, credited, action_mask)
    torch.testing.assert_close((again - drawn.log_prob).exp(), torch.ones(b), atol=1e-5, rtol=0)
    one = sde_sample(_elementwise_velocity, torch.randn(b, H, K), steps, 0.5, credited, action_mask, sde_steps="one")
    assert float(drawn.log_prob.abs().mean()) < 3 * float(one.log_prob.abs().mean())  # not ten steps' sum


# ---- 4. the value clip ---------------------------------------------------------------------------------------------
def test_the_value_clip_is_off_by_default_so_the_critic_reaches_returns_of_a_few_units():
    """0.2 in raw return units holds V within 0.2 of its rollout value for a whole update: with returns of 2-3 (the
    progress term) the critic lags by iterations. Off by default, it reaches them within one update."""
    from unified_vla.presets import preset_names
    from unified_vla.rl.noise_actor import NoiseActor
    from unified_vla.rl.update import ppo_update
    from unified_vla.rl.value import ValueHead, build_rl_optimizer

    assert all(shipped_rl_config(p).value_clip_eps is None for p in preset_names())
    config = shipped_rl_config("qwen-vla-tiny", {"lr": 2e-3, "epochs": 4, "minibatch_size": 16})
    torch.manual_seed(4)
    m, width = 64, 8
    actor, value_head = NoiseActor(width, H, K, hidden_width=16), ValueHead(width, hidden_width=16)
    pooled = torch.randn(m, width)
    mean, std = actor(pooled)
    noise = mean + std * torch.randn(m, H, K)
    rows = {"pooled": pooled, "noise": noise, "logprob_mask": torch.ones(m, H, K, dtype=torch.bool),
            "log_prob": torch.zeros(m), "values": torch.zeros(m), "time": torch.zeros(m)}
    optimizer = build_rl_optimizer(list(actor.parameters()), value_head, config.lr, config.critic_lr_mult)
    returns = torch.full((m,), 2.5)
    ppo_update(None, value_head, optimizer, rows, torch.zeros(m), returns, config=config, num_steps=10,
               generator=torch.Generator().manual_seed(0), train_actor=False, noise_actor=actor)
    with torch.no_grad():
        assert float(value_head(pooled, rows["time"]).mean()) > 1.5


# ---- 5. a Markov critic --------------------------------------------------------------------------------------------
def test_the_value_head_reads_the_chunk_index_and_the_proprio_state_detached():
    """Episodes end at a time limit: the same view early and at the last chunk has different values, and the same
    view at other odometry too, so the critic reads time (chunk index / the episode's chunks) and the state."""
    from unified_vla.rl.value import ValueHead

    torch.manual_seed(5)
    head = ValueHead(8, hidden_width=16, state_width=3)
    with torch.no_grad():
        for param in head.parameters():
            param.add_(0.3 * torch.randn(param.shape))
    assert head.net[0].in_features == 8 + 1 + 3  # mean VLM state, time, proprio
    pooled, state = torch.randn(2, 8), torch.randn(2, 3)
    early, late = torch.zeros(2), torch.ones(2)
    assert not torch.allclose(head(pooled, early, state), head(pooled, late, state))
    assert not torch.allclose(head(pooled, early, state), head(pooled, early, state + 1))
    inputs = [pooled.requires_grad_(), late.clone().requires_grad_(), state.requires_grad_()]
    head(*inputs).sum().backward()
    assert all(x.grad is None for x in inputs)  # behind a stop-gradient, like the VLM state


def test_the_rollout_gives_the_critic_each_chunks_index_and_the_observed_state(tiny_nav_sft):
    from unified_vla.envs.vector import make_vector_env
    from unified_vla.policy import load_policy
    from unified_vla.rl.rollout import collect_rollout
    from unified_vla.rl.update import new_log_prob_and_value
    from unified_vla.rl.value import value_head_for

    policy, _, _ = load_policy(tiny_nav_sft)
    policy.model.configure_stage(freeze_backbone=True, text_only=False)
    value_head = value_head_for(policy.model, 32)
    assert value_head.state_width == policy.model.preset.action.action_dim
    with torch.no_grad():
        value_head.net[-1].weight.normal_()  # a head that can tell its inputs apart
    envs = make_vector_env(ENV, 2, mode="sync", chunk_size=4)
    try:
        buffer, _, _ = collect_rollout(
            policy, value_head, envs, embodiment="sim_base", dataset="nav", chunks=3, execute_steps=4,
            noise_level=0.5, sde_steps="first", num_steps=10, generator=torch.Generator().manual_seed(0),
            first_episode=0, config_seed=0, episode_chunks=20)
    finally:
        envs.close()
    time = buffer.stacked("time")  # [T, N]
    assert torch.allclose(time, torch.tensor([[0.0, 0.0], [0.05, 0.05], [0.1, 0.1]]))  # no episode ends this early
    state = buffer.stacked("critic_state")  # [T, N, K]
    assert state.shape == (3, 2, policy.model.preset.action.action_dim) and not state[:, :, 3:].any()
    assert state[1:, :, :3].abs().sum() > 0  # the odometry, once the base has moved
    rows = buffer.flatten(policy.model.frozen_layout())
    _, value = new_log_prob_and_value(policy.model, value_head, rows, torch.arange(6), 10, 0.5)
    torch.testing.assert_close(value, rows["values"], atol=1e-5, rtol=1e-5)  # the update reads the same inputs


# ---- 6. potential-based progress ----------------------------------------------------------------------------------
class _Scripted(gym.Env):
    """An env whose distance to the goal follows a script; success (reward 1) at its end."""

    observation_space = gym.spaces.Box(-1, 1, (1,))
    action_space = gym.spaces.Box(-1, 1, (1,))

    def __init__(self, distances):
        self.distances, self.i = distances, 0

    def reset(self, *, seed=None, options=None):
        self.i = 0
        return np.zeros(1, np.float32), {"distance": self.distances[0]}

    def step(self, action):
        self.i += 1
        end = self.i == len(self.distances) - 1
        return np.zeros(1, np.float32), float(end), end, False, {"distance": self.distances[self.i], "success": end}


def test_the_progress_term_is_potential_based_and_telescopes_with_gamma():
    """Potential -c d: each step pays c (d - gamma d'), so the discounted return is the task's plus c (d_0 - gamma^T
    d_T) whatever the path (Ng et al. 1999: the optimal policy is unchanged); success is the env's own."""
    from unified_vla.envs.vector import ProgressReward

    coef, gamma = 0.5, 0.9
    distances = [3.0, 2.0, 2.5, 1.0, 0.2]
    env = ProgressReward(_Scripted(distances), coef, gamma=gamma)
    env.reset(seed=0)
    rewards, successes = [], []
    for _ in range(len(distances) - 1):
        _, reward, terminated, _, info = env.step(np.zeros(1, np.float32))
        rewards.append(reward)
        successes.append(info["success"])
    assert rewards[0] == pytest.approx(coef * (3.0 - gamma * 2.0))
    discounted = sum(gamma**t * r for t, r in enumerate(rewards))
    steps = len(rewards)
    assert discounted == pytest.approx(gamma ** (steps - 1) * 1.0 + coef * (distances[0] - gamma**steps * distances[-1]))
    assert successes == [False, False, False, True] and terminated


def test_the_vector_env_pays_the_potential_per_chunk_and_the_stage_passes_its_gamma(tiny_nav_sft, tmp_path, monkeypatch):
    """One PPO step is one chunk, so the potential is taken at the chunk's ends with the RL config's gamma."""
    from unified_vla.envs import vector
    from unified_vla.training.stage_scripts import load_stage_module

    coef, gamma = 0.5, 0.9
    shaped = vector.make_vector_env(ENV, 1, mode="sync", chunk_size=4, progress_reward=coef, progress_gamma=gamma)
    sparse = vector.make_vector_env(ENV, 1, mode="sync", chunk_size=4)
    try:
        _, info = vector.reset_envs(shaped, np.ones(1, bool), [3])
        vector.reset_envs(sparse, np.ones(1, bool), [3])
        before = float(info["distance"][0])
        for _ in range(3):
            chunk = np.tile(np.array([[[0.2, 0.0, 0.1]]], np.float32), (1, 4, 1))
            _, reward, *_, info = shaped.step(chunk)
            _, sparse_reward, *_ = sparse.step(chunk)
            after = float(info["distance"][0])
            assert float(reward[0]) == pytest.approx(float(sparse_reward[0]) + coef * (before - gamma * after), abs=1e-6)
            before = after
    finally:
        shaped.close(), sparse.close()

    seen = {}

    class Stop(Exception):
        pass

    def capture(*args, **kwargs):
        seen.update(kwargs)
        raise Stop

    monkeypatch.setattr(vector, "make_vector_env", capture)
    config = shipped_rl_config("qwen-vla-tiny", {"env": ENV, "num_envs": 2, "iterations": 1, "progress_reward": coef,
                                                 "gamma": 0.95, "value_warmup_iterations": 0})
    with pytest.raises(Stop):
        load_stage_module("rl").main(config, tmp_path / "rl", init=str(tiny_nav_sft), progress=False)
    assert seen["progress_reward"] == coef and seen["progress_gamma"] == 0.95
