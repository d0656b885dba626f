"""Flow-SDE: the Euler step as a Gaussian, its log-density, and the rollout sampler's draws."""

from __future__ import annotations

import math

import pytest
import torch

from unified_vla.errors import ConfigError
from unified_vla.rl.flow_sde import log_prob, sde_sample, sde_step, transition_log_prob

H, K = 6, 5


def _velocity(x: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
    """A fixed nonlinear field that depends on x and tau (no model needed to test the sampler)."""
    return torch.tanh(0.7 * x) - 0.3 * tau[:, None, None] + 0.1


@pytest.mark.parametrize("t", [1.0, 0.9, 0.5, 0.1])
def test_as_the_noise_level_vanishes_the_sde_step_is_the_euler_step(t):
    torch.manual_seed(0)
    x, v, dt = torch.randn(3, H, K), torch.randn(3, H, K), 0.1
    mean, std = sde_step(x, v, torch.full((3,), t), dt, noise_level=1e-9)
    assert torch.allclose(mean, x - dt * v, atol=1e-6)
    assert float(std.max()) < 1e-6


def test_the_sde_step_matches_the_stated_formula_and_guards_t_equal_one():
    torch.manual_seed(1)
    x, v, dt, a = torch.randn(2, H, K), torch.randn(2, H, K), 0.25, 0.7
    for t in (0.5, 1.0):
        mean, std = sde_step(x, v, torch.full((2,), t), dt, a)
        ratio = t / max(1 - t, dt)  # at t = 1 the denominator is clamped to dt (Flow-GRPO's next grid point)
        sigma = a * math.sqrt(ratio)
        expected = x - dt * (v + sigma**2 / (2 * t) * (x + (1 - t) * v))
        assert torch.allclose(mean, expected, atol=1e-6)
        assert torch.allclose(std.flatten(), torch.full((2,), sigma * math.sqrt(dt)), atol=1e-7)
    assert torch.isfinite(sde_step(x, v, torch.ones(2), dt, a)[0]).all()


def test_log_prob_is_the_normal_density_summed_over_the_mask():
    torch.manual_seed(2)
    x_next, mean = torch.randn(4, H, K), torch.randn(4, H, K)
    std = torch.rand(4, 1, 1) + 0.1
    mask = torch.rand(4, H, K) > 0.4
    reference = (torch.distributions.Normal(mean, std.expand_as(mean)).log_prob(x_next) * mask).sum((1, 2))
    assert torch.allclose(log_prob(x_next, mean, std, mask), reference, atol=1e-6)
    garbage = x_next.clone()
    garbage[~mask] = 1e6  # what a masked-out entry holds changes nothing
    assert torch.allclose(log_prob(garbage, mean, std, mask), reference, atol=1e-6)


def test_log_prob_and_the_step_are_float32_for_bf16_inputs_under_autocast():
    """A bf16 velocity (autocast model) must not make the density bf16: PPO's ratios need float32."""
    torch.manual_seed(3)
    x_next, mean, std = torch.randn(2, H, K), torch.randn(2, H, K), torch.full((2, 1, 1), 0.05)
    mask = torch.ones(2, H, K, dtype=torch.bool)
    x16, mean16 = x_next.bfloat16(), mean.bfloat16()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        density = log_prob(x16, mean16, std, mask)
        step_mean, step_std = sde_step(x16, mean16, torch.full((2,), 0.5), 0.1, 0.5)
    assert density.dtype == step_mean.dtype == step_std.dtype == torch.float32
    assert torch.equal(density, log_prob(x16.float(), mean16.float(), std, mask))
    assert torch.equal(step_mean, sde_step(x16.float(), mean16.float(), torch.full((2,), 0.5), 0.1, 0.5)[0])


def test_bad_step_arguments_name_the_field():
    x = torch.zeros(1, H, K)
    with pytest.raises(ConfigError) as err:
        sde_step(x, x, torch.ones(1), dt=-0.1, noise_level=0.5)
    assert err.value.field == "dt"
    with pytest.raises(ConfigError) as err:
        sde_sample(_velocity, x, 4, 0.5, x.bool(), x.bool(), sde_steps="some")
    assert err.value.field == "sde_steps"


def test_rollout_draws_have_the_stated_mean_and_std_and_one_uniform_stochastic_step():
    """Seeded statistics over 4000 chunks: standardised residuals ~ N(0, 1), steps ~ uniform."""
    torch.manual_seed(4)
    b, steps, a = 4000, 5, 0.6
    mask = torch.zeros(b, H, K, dtype=torch.bool)
    mask[:, :4, :3] = True  # 4 valid steps x 3 channels
    run_mask = mask.clone()
    run_mask[:, 2:] = False  # the env executes 2 of them
    noise = torch.randn(b, H, K)
    drawn = sde_sample(_velocity, noise, steps, a, run_mask, mask, generator=torch.Generator().manual_seed(5))
    assert drawn.x_t.shape == (b, 1, H, K) and drawn.t.shape == (b, 1)
    t = drawn.t[:, 0]
    assert torch.allclose(t, 1 - drawn.step_index[:, 0].float() / steps)
    v = _velocity(drawn.x_t[:, 0], t)
    mean, std = sde_step(drawn.x_t[:, 0], v, t, 1 / steps, a)
    z = ((drawn.x_next[:, 0] - mean) / std)[run_mask]  # the credited cells are drawn ...
    assert abs(float(z.mean())) < 0.02 and abs(float(z.std()) - 1) < 0.02
    rest = mask & ~run_mask  # ... the other valid cells take the Euler step (what the log-prob does not credit)
    assert torch.allclose(drawn.x_next[:, 0][rest], (drawn.x_t[:, 0] - v / steps)[rest], atol=1e-6)
    counts = torch.bincount(drawn.step_index[:, 0], minlength=steps).float()
    expected = b / steps
    assert (counts - expected).abs().max() < 5 * math.sqrt(expected)  # every step chosen, uniformly
    # after the stochastic step the sampler is the deterministic Euler ODE
    x = drawn.x_next[:, 0]
    for i in range(steps):
        later = (drawn.step_index[:, 0] < i)[:, None, None]
        tau = torch.full((b,), 1 - i / steps)
        x = torch.where(later, (x - _velocity(x, tau) / steps) * mask, x)
    done_last = drawn.step_index[:, 0] == steps - 1
    assert torch.allclose(drawn.chunk[~done_last], x[~done_last], atol=1e-5)
    assert torch.equal(drawn.chunk[~mask], torch.zeros_like(drawn.chunk[~mask]))  # padding stays 0


def test_stored_log_prob_is_recomputed_exactly_from_the_transition():
    torch.manual_seed(6)
    mask = torch.ones(8, H, K, dtype=torch.bool)
    for mode in ("one", "all"):
        drawn = sde_sample(_velocity, torch.randn(8, H, K), 4, 0.5, mask, mask, sde_steps=mode)
        again = transition_log_prob(_velocity, drawn.x_t, drawn.x_next, drawn.t, 4, 0.5, mask, mask)
        assert torch.allclose(again, drawn.log_prob, atol=1e-4, rtol=1e-6), mode
    assert drawn.x_t.shape[1] == 4  # "all": every step stored


def test_first_mode_makes_the_first_step_the_stochastic_one_and_is_deterministic_after():
    torch.manual_seed(7)
    mask = torch.ones(64, H, K, dtype=torch.bool)
    noise = torch.randn(64, H, K)
    drawn = sde_sample(_velocity, noise, 4, 1.0, mask, mask, sde_steps="first")
    assert torch.equal(drawn.step_index, torch.zeros(64, 1, dtype=torch.long)) and torch.equal(drawn.t, torch.ones(64, 1))
    assert torch.equal(drawn.x_t[:, 0], noise)  # the transition starts from the initial noise
    x = drawn.x_next[:, 0]
    for i in range(1, 4):
        x = x - _velocity(x, torch.full((64,), 1 - i / 4)) / 4
    assert torch.allclose(drawn.chunk, x, atol=1e-5)
