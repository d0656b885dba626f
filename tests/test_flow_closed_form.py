"""The flow-matching maths in closed form (docs/design.md, "Flow matching"), derived by hand, not by the code under test.

Convention: ``Y_tau = (1 - tau) a + tau eps`` (``a`` data, ``eps`` noise), target ``v = eps - a``,
sampling from tau = 1 to 0 with ``N`` Euler steps ``x <- x - v(x, tau) / N`` at
``tau = 1, 1 - 1/N, ..., 1/N``.

On the straight path ``x_tau - a = tau (eps - a)``, so the exact velocity written as a field of
``(x, tau)`` alone is ``v(x, tau) = (x - a) / tau``. One Euler step from ``tau`` to ``tau - 1/N``
gives ``x - a -> (x - a) (1 - 1 / (N tau)) = (x - a) (tau - 1/N) / tau``: it stays on the path,
so ``N`` steps from tau = 1 land on ``a`` exactly, for every ``N``. A grid run 0 -> 1, or one
step off (evaluating at ``tau = 0``), divides by zero or ends elsewhere; a constant field
``eps - a`` would not notice (any grid of total length 1 integrates a constant exactly).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from unified_vla.models.sampling import euler_sample, interpolate, sample_time
from unified_vla.presets import get_preset


def straight_path_field(a: torch.Tensor, record: list | None = None):
    def velocity(x, tau):
        if record is not None:
            record.append((x.clone(), tau.clone()))
        return (x - a) / tau[:, None, None]
    return velocity


@pytest.mark.parametrize("steps", [1, 2, 3, 7, 10])
def test_euler_from_noise_lands_on_the_data_for_any_step_count(steps):
    g = torch.Generator().manual_seed(steps)
    a, eps = torch.randn(2, 4, 3, generator=g), torch.randn(2, 4, 3, generator=g)
    out = euler_sample(straight_path_field(a), eps, steps)
    torch.testing.assert_close(out, a, rtol=0, atol=1e-5)


def test_euler_visits_tau_one_down_to_one_over_n_along_the_straight_path():
    a = torch.tensor([[[2.0, -1.0]]])
    eps = torch.tensor([[[-1.0, 3.0]]])
    record: list = []
    euler_sample(straight_path_field(a, record), eps, num_steps=4)
    assert [float(tau[0]) for _, tau in record] == [1.0, 0.75, 0.5, 0.25]
    for x, tau in record:  # each evaluation point is Y_tau = (1 - tau) a + tau eps
        t = float(tau[0])
        torch.testing.assert_close(x, (1 - t) * a + t * eps, rtol=0, atol=1e-6)
    # hand-worked: after the first step (tau 1 -> 0.75) x = 0.25 a + 0.75 eps = (-0.25, 2.0)
    torch.testing.assert_close(record[1][0], torch.tensor([[[-0.25, 2.0]]]), rtol=0, atol=1e-6)


def test_one_euler_step_of_a_constant_field_moves_by_minus_v():
    """tau 1 -> 0 in one step of dt = -1: x = eps - v; with v = eps - a that is a."""
    out = euler_sample(lambda x, tau: torch.full_like(x, 0.5), torch.full((1, 2, 2), 3.0), num_steps=1)
    torch.testing.assert_close(out, torch.full((1, 2, 2), 2.5))


def test_interpolate_is_the_straight_path_and_its_velocity():
    a = torch.tensor([[[2.0, 0.0]]])
    eps = torch.tensor([[[-1.0, 4.0]]])
    y, v = interpolate(a, eps, torch.tensor([0.25]))
    torch.testing.assert_close(y, torch.tensor([[[1.25, 1.0]]]))  # 0.75 * 2 + 0.25 * -1, 0.25 * 4
    torch.testing.assert_close(v, torch.tensor([[[-3.0, 4.0]]]))  # eps - a
    y0, _ = interpolate(a, eps, torch.tensor([0.0]))
    y1, _ = interpolate(a, eps, torch.tensor([1.0]))
    assert torch.equal(y0, a) and torch.equal(y1, eps)  # tau = 0 is the data, tau = 1 the noise


def test_model_sampling_integrates_the_models_field_from_noise_to_data():
    """The whole model's sampler: a velocity that is the straight path's returns the data, masked."""
    from unified_vla.models.fake import fake_samples
    from unified_vla.models.modeling import build_model

    torch.manual_seed(0)
    model = build_model(get_preset("qwen-vla-tiny")).eval()
    batch = model.processor()(fake_samples(model.preset, 2, seed=0, images=False))
    mask = batch["action_mask"].float()
    target = batch["actions"]
    noise = torch.randn(target.shape, generator=torch.Generator().manual_seed(1))
    model.velocity = lambda context, x, tau: (x - target * mask) / tau[:, None, None]
    out = model.sample_actions(batch, noise=noise, num_steps=5)
    torch.testing.assert_close(out, target * mask, rtol=0, atol=1e-5)
    assert (target * mask).abs().max() > 0.1 and not out[~batch["action_mask"]].any()


def test_uniform_time_sampler_covers_its_range():
    """Qwen-VLA: tau ~ U[time_min, time_max) = U[0.001, 1): in range, mean 0.5005, flat histogram."""
    flow = get_preset("qwen-vla-tiny").flow
    assert (flow.time_distribution, flow.time_min, flow.time_max) == ("uniform", 0.001, 1.0)
    tau = sample_time(flow, 200_000, generator=torch.Generator().manual_seed(0)).numpy()
    assert tau.min() >= 0.001 and tau.max() < 1.0
    assert tau.min() < 0.001 + 1e-3 and tau.max() > 1.0 - 1e-3  # it reaches both ends
    assert abs(tau.mean() - 0.5005) < 3e-3  # std of the mean: 0.999 / sqrt(12 * 200000) = 6.4e-4
    counts, _ = np.histogram(tau, bins=10, range=(0.001, 1.0))
    np.testing.assert_allclose(counts / len(tau), 0.1, atol=0.005)
    narrow = get_preset("qwen-vla-tiny", {"flow.time_min": 0.2, "flow.time_max": 0.6}).flow
    tau = sample_time(narrow, 50_000, generator=torch.Generator().manual_seed(1)).numpy()
    assert tau.min() >= 0.2 and tau.max() < 0.6 and abs(tau.mean() - 0.4) < 3e-3
