"""FSDP2 per block (issue 37, part 3): 2 gloo processes sharding qwen-vla-tiny (and pi0-tiny) block by block train
as one process.

The unsharded reference is one process on the whole batch of 4; each FSDP2 rank gets its 2 samples (and their
rows of the fixed flow noise / tau), and FSDP2 averages the gradients, so the global loss (the mean of the two
ranks' means) and every update equal the reference's up to float summation order. Compared over 3 AdamW steps of
the trainer's own pieces (``build_optimizer``, ``_forward_loss``, the clip), every parameter trained (CPT's rule).
"""

from __future__ import annotations

import math
import socket

import pytest
import torch

PRESET = "qwen-vla-tiny"
PI0 = "pi0-tiny"
BATCH, STEPS, LR = 4, 3, 1e-3
LOSS_RTOL = 1e-5


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _setup(rows: slice, preset: str = PRESET):
    """The model (seeded, expert gates perturbed so every block gets a gradient) and the batch of ``rows``."""
    import warnings

    warnings.filterwarnings("ignore")
    from unified_vla.models.fake import fake_samples
    from unified_vla.models.modeling import build_model
    from unified_vla.presets import get_preset

    torch.manual_seed(0)
    model = build_model(get_preset(preset)).train()
    model.configure_stage(freeze_backbone=False, text_only=False)
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for name, param in model.named_parameters():
            if not name.startswith("vlm."):
                param.add_(torch.randn(param.shape, generator=g) * 0.05)
    samples = fake_samples(model.preset, BATCH, seed=0)
    draws = model.preset.flow.noise_samples
    noise = torch.randn((draws, BATCH, model.preset.action.horizon, model.preset.action.action_dim), generator=g)
    tau = torch.rand((draws, BATCH), generator=g)
    batch = model.processor()(samples[rows])
    batch["noise"] = noise[:, rows].reshape(-1, *noise.shape[2:])  # draw-major, as compute_loss expects
    batch["tau"] = tau[:, rows].reshape(-1)
    return model, batch


def _train(model, wrapped, batch, ctx, steps: int = STEPS) -> list[float]:
    from unified_vla.training.distributed import all_reduce_mean
    from unified_vla.training.optim import build_optimizer
    from unified_vla.training.run import _forward_loss

    optimizer = build_optimizer(model, LR, 0.01)
    losses = []
    for _ in range(steps):
        optimizer.zero_grad(set_to_none=True)
        loss, _ = _forward_loss(wrapped, batch)
        loss.backward()
        norm = torch.nn.utils.clip_grad_norm_([p for p in model.parameters() if p.requires_grad], 1.0)
        if hasattr(norm, "full_tensor"):
            norm = norm.full_tensor()
        assert math.isfinite(float(norm))
        optimizer.step()
        losses.append(float(all_reduce_mean(loss.detach(), ctx)))
    return losses


def _worker(rank: int, world_size: int, port: int, queue) -> None:
    import os

    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank),
                      WORLD_SIZE=str(world_size), LOCAL_RANK=str(rank))
    torch.set_num_threads(1)
    from torch.distributed.fsdp import FSDPModule

    from unified_vla.training.distributed import init_distributed, shutdown, wrap_model

    ctx = init_distributed("gloo")
    per = BATCH // world_size
    model, batch = _setup(slice(rank * per, (rank + 1) * per))
    units = len(model.fsdp_units())
    wrapped = wrap_model(model, ctx, "fsdp2")
    sharded = [name for name, m in model.named_modules() if isinstance(m, FSDPModule)]
    losses = _train(model, wrapped, batch, ctx)
    # the other two precisions, one step each: a bf16 VLM beside the fp32 expert (its leftovers a unit of their own:
    # FSDP2 wants one dtype per unit), and the mixed precision policy (gathered in bf16, reduced in fp32)
    model, batch = _setup(slice(rank * per, (rank + 1) * per))
    model.set_params_dtype({"vlm": torch.bfloat16})
    bf16_vlm = _train(model, wrap_model(model, ctx, "fsdp2"), batch, ctx, steps=1)
    vlm_dtypes = sorted({str(p.dtype) for n, p in model.named_parameters() if n.startswith("vlm.")})
    model, batch = _setup(slice(rank * per, (rank + 1) * per))
    mixed = _train(model, wrap_model(model, ctx, "fsdp2", bf16=True), batch, ctx, steps=1)
    # pi0: its Gemma layers run piece by piece around the shared attention, so each is one FSDP group of its pieces
    model, batch = _setup(slice(rank * per, (rank + 1) * per), PI0)
    pi0 = _train(model, wrap_model(model, ctx, "fsdp2"), batch, ctx)
    if ctx.is_main:
        queue.put({"losses": losses, "units": units, "sharded": sharded, "bf16_vlm": bf16_vlm, "mixed": mixed,
                   "vlm_dtypes": vlm_dtypes, "pi0": pi0})
    shutdown(ctx)


pytestmark = pytest.mark.slow  # 2 spawned processes importing torch + transformers: ~45 s on 2 busy cores


@pytest.fixture(scope="module")
def sharded_run():
    import torch.multiprocessing as mp

    queue = mp.get_context("spawn").SimpleQueue()
    mp.start_processes(_worker, args=(2, _free_port(), queue), nprocs=2, start_method="spawn", join=True)
    return queue.get()


def test_every_block_is_its_own_fsdp2_unit(sharded_run):
    sharded = set(sharded_run["sharded"])
    blocks = {f"vlm.model.visual.blocks.{i}" for i in range(2)} | {
        f"vlm.model.language_model.layers.{i}" for i in range(4)} | {f"expert.blocks.{i}" for i in range(4)}
    assert blocks <= sharded, sorted(sharded)
    assert "" in sharded  # then the root
    assert sharded_run["units"] == len(blocks)


def test_sharded_losses_agree_with_one_process_over_3_steps(sharded_run):
    from unified_vla.training.distributed import DistContext

    torch.set_num_threads(1)
    model, batch = _setup(slice(0, BATCH))
    single = _train(model, model, batch, DistContext())
    sharded = sharded_run["losses"]
    assert len(sharded) == STEPS
    for a, b in zip(sharded, single, strict=True):
        assert a == pytest.approx(b, rel=LOSS_RTOL), (sharded, single)
    assert single[-1] < single[0], "the 3 steps must actually train"


def test_a_bf16_vlm_and_the_bf16_policy_shard_and_train(sharded_run):
    """A bf16 VLM (params_dtype) and FSDP2's bf16 mixed precision each run a sharded step near the fp32 loss (their
    first loss is on the same weights and batch as the fp32 run's first)."""
    fp32 = sharded_run["losses"][0]
    assert sharded_run["vlm_dtypes"] == ["torch.bfloat16"]
    assert sharded_run["bf16_vlm"][0] == pytest.approx(fp32, rel=1e-2)
    assert sharded_run["mixed"][0] == pytest.approx(fp32, rel=2e-2)
    assert sharded_run["mixed"][0] != fp32  # bf16 really ran


def test_pi0_sharded_per_layer_agrees_with_one_process(sharded_run):
    from unified_vla.training.distributed import DistContext

    torch.set_num_threads(1)
    model, batch = _setup(slice(0, BATCH), PI0)
    single = _train(model, model, batch, DistContext())
    for a, b in zip(sharded_run["pi0"], single, strict=True):
        assert a == pytest.approx(b, rel=LOSS_RTOL), (sharded_run["pi0"], single)
