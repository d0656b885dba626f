"""Shared test settings: hypothesis without wall-clock deadlines (timings are noisy here)."""

from __future__ import annotations

import os

import pytest
from hypothesis import HealthCheck, settings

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
