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


# ---- checkpoints of an FSDP2 stage run: gathered to the files a one-process run writes, and resumed from them -------

CKPT_STEPS, CKPT_EMA = 4, 0.9


def _stage_config(root, per_rank: int, distributed: str):
    """qwen-vla-tiny SFT on 3 MobileNav demos, 4 steps, a checkpoint every 2, with EMA (the full configs' fsdp2 runs
    keep one)."""
    from unified_vla.training.config import shipped_stage_config

    return shipped_stage_config("sft", PRESET, {
        "batch_size": per_rank, "warmup_steps": 1, "log_every": 1, "steps": CKPT_STEPS, "save_every": 2,
        "keep_last": 3, "num_workers": 0, "ema_decay": CKPT_EMA, "distributed": distributed,
        "mixture": str(root / "nav.yaml"), "branch": "teleop"})


def _tied_toy():
    """An embedding tied to its output head (the full presets tie theirs): saved once under its first name."""
    torch.manual_seed(0)
    toy = torch.nn.Sequential(torch.nn.Embedding(10, 4), torch.nn.Linear(4, 4), torch.nn.Linear(4, 10, bias=False))
    toy[2].weight = toy[0].weight
    return toy


def _checkpoint_worker(rank: int, world_size: int, ports: list[int], root: str, queue) -> None:
    """A tied toy's gathered save, then the 2-process FSDP2 stage run, then its resume from step 2 (a copy of the run
    folder without step 4: what a run killed after step 2's checkpoint leaves)."""
    import copy
    import os
    import shutil
    import warnings
    from pathlib import Path

    warnings.filterwarnings("ignore")
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(ports[0]), RANK=str(rank),
                      WORLD_SIZE=str(world_size), LOCAL_RANK=str(rank))
    torch.set_num_threads(1)
    from safetensors.torch import save_model
    from torch.distributed.fsdp import fully_shard

    from unified_vla.training.checkpoint import _save_full_model, gather_full_state, is_sharded
    from unified_vla.training.distributed import init_distributed, shutdown
    from unified_vla.training.stage_scripts import load_stage_module

    root = Path(root)
    ctx = init_distributed("gloo")
    toy = _tied_toy()
    if ctx.is_main:
        save_model(copy.deepcopy(toy), str(root / "toy_plain.safetensors"))
    fully_shard(toy)
    optimizer = torch.optim.AdamW(toy.parameters(), lr=1e-3)
    full = gather_full_state(toy, optimizer)
    if ctx.is_main:
        _save_full_model(full, root / "toy_sharded.safetensors")
        queue.put({"toy_sharded": is_sharded(toy), "toy_tied": full.tied,
                   "toy_moments": sorted(full.optimizer["state"])})
    shutdown(ctx)

    config = _stage_config(root, per_rank=2, distributed="fsdp2")
    stage = load_stage_module("sft")
    os.environ["MASTER_PORT"] = str(ports[1])
    stage.main(config, root / "fsdp2")
    if rank == 0:  # the other rank reads no checkpoint file: it waits for rank 0 in the process group's start
        shutil.copytree(root / "fsdp2", root / "resumed")
        shutil.rmtree(root / "resumed" / "checkpoints" / f"step_{CKPT_STEPS:08d}")
    os.environ["MASTER_PORT"] = str(ports[2])
    stage.main(config, root / "resumed", resume=True)


@pytest.fixture(scope="module")
def fsdp2_checkpoints(tmp_path_factory):
    """The FSDP2 run (2 gloo processes at 2 samples each), its resume, and one process at 4 samples: the same draws."""
    import torch.multiprocessing as mp

    from unified_vla.data.collect import collect
    from unified_vla.training.stage_scripts import load_stage_module

    root = tmp_path_factory.mktemp("fsdp2-checkpoints")
    collect("uvla/MobileNav-v0", 3, root / "data" / "nav")
    (root / "nav.yaml").write_text("name: nav\ndescription: test\ndatasets:\n"
                                   f"  - {{path: {root}/data/nav, weight: 1.0, loss: action, stages: [sft]}}\n")
    queue = mp.get_context("spawn").SimpleQueue()
    mp.start_processes(_checkpoint_worker, args=(2, [_free_port() for _ in range(3)], str(root), queue), nprocs=2,
                       start_method="spawn", join=True)
    load_stage_module("sft").main(_stage_config(root, per_rank=4, distributed="ddp"), root / "single")
    return {"root": root, **queue.get()}


def _step(root, run: str, step: int = CKPT_STEPS):
    return root / run / "checkpoints" / f"step_{step:08d}"


def _header(file) -> tuple[dict, dict]:
    from safetensors import safe_open

    with safe_open(str(file), framework="pt") as handle:
        return ({key: (handle.get_slice(key).get_dtype(), handle.get_slice(key).get_shape()) for key in handle.keys()},
                handle.metadata())


def test_a_tied_model_gathers_to_the_bytes_save_model_writes(fsdp2_checkpoints):
    root = fsdp2_checkpoints["root"]
    assert fsdp2_checkpoints["toy_sharded"]
    assert fsdp2_checkpoints["toy_tied"] == [["0.weight", "2.weight"]]
    assert fsdp2_checkpoints["toy_moments"] == [0, 1, 2]  # numbered as optimizer.state_dict() numbers them
    assert (root / "toy_sharded.safetensors").read_bytes() == (root / "toy_plain.safetensors").read_bytes()


def test_an_fsdp2_run_writes_the_files_of_a_one_process_run(fsdp2_checkpoints):
    from unified_vla.training.checkpoint import list_checkpoints, verify_files

    root = fsdp2_checkpoints["root"]
    assert [p.name for p in list_checkpoints(root / "fsdp2")] == ["step_00000002", "step_00000004"]
    sharded, single = _step(root, "fsdp2"), _step(root, "single")
    assert sorted(p.name for p in sharded.iterdir()) == sorted(p.name for p in single.iterdir())
    verify_files(sharded, [p.name for p in sharded.iterdir() if p.name not in ("checksums.json", "lineage.json")])
    for name in ("model.safetensors", "ema.safetensors"):
        assert _header(sharded / name) == _header(single / name), name
    ours = torch.load(sharded / "training_state.pt", weights_only=True)
    theirs = torch.load(single / "training_state.pt", weights_only=True)
    assert ours["scheduler"] == theirs["scheduler"] and ours["preset"] == theirs["preset"]
    assert ours["optimizer"]["param_groups"] == theirs["optimizer"]["param_groups"]
    assert list(ours["optimizer"]["state"]) == list(theirs["optimizer"]["state"])
    for index, moments in theirs["optimizer"]["state"].items():
        for key, value in moments.items():
            assert type(ours["optimizer"]["state"][index][key]) is torch.Tensor
            assert ours["optimizer"]["state"][index][key].shape == value.shape, (index, key)


def test_fsdp2_checkpoint_weights_equal_one_process_training(fsdp2_checkpoints):
    """Weights, EMA and the AdamW moments after 4 steps equal one process's on the whole batch, to FSDP2's summation
    order; ``load_policy`` and ``--init`` load the FSDP2 checkpoint as any other."""
    from safetensors.torch import load_file

    from unified_vla.models.modeling import build_model
    from unified_vla.policy import load_policy
    from unified_vla.presets import get_preset
    from unified_vla.training.run import init_from

    root = fsdp2_checkpoints["root"]
    sharded, single = _step(root, "fsdp2"), _step(root, "single")
    for name in ("model.safetensors", "ema.safetensors"):
        ours, theirs = load_file(str(sharded / name)), load_file(str(single / name))
        assert ours.keys() == theirs.keys()
        for key, value in theirs.items():
            torch.testing.assert_close(ours[key], value, rtol=1e-5, atol=1e-6, msg=f"{name} {key}")
    ours = torch.load(sharded / "training_state.pt", weights_only=True)["optimizer"]["state"]
    theirs = torch.load(single / "training_state.pt", weights_only=True)["optimizer"]["state"]
    for index, moments in theirs.items():
        for key in ("exp_avg", "exp_avg_sq"):
            torch.testing.assert_close(ours[index][key], moments[key], rtol=1e-4, atol=1e-7)
        assert float(ours[index]["step"]) == float(moments["step"]) == CKPT_STEPS
    policy, _, _ = load_policy(sharded)
    averages = load_file(str(sharded / "ema.safetensors"))
    params = dict(policy.model.named_parameters())
    assert all(torch.equal(params[k], v) for k, v in averages.items())
    model = build_model(get_preset(PRESET))
    init_from(model, str(sharded), "rl", PRESET)
    weights = load_file(str(sharded / "model.safetensors"))
    assert all(torch.equal(t, weights[k]) for k, t in model.state_dict().items())


def test_fsdp2_resume_from_step_2_gives_the_uninterrupted_run(fsdp2_checkpoints):
    from safetensors.torch import load_file

    from unified_vla.training.metrics import read_metrics

    root = fsdp2_checkpoints["root"]
    straight, resumed = _step(root, "fsdp2"), _step(root, "resumed")
    for name in ("model.safetensors", "ema.safetensors"):
        ours, theirs = load_file(str(resumed / name)), load_file(str(straight / name))
        assert ours.keys() == theirs.keys()
        assert all(torch.equal(ours[k], theirs[k]) for k in theirs), name
    ours = torch.load(resumed / "training_state.pt", weights_only=True)
    theirs = torch.load(straight / "training_state.pt", weights_only=True)
    assert ours["scheduler"] == theirs["scheduler"]
    for index, moments in theirs["optimizer"]["state"].items():
        assert all(torch.equal(ours["optimizer"]["state"][index][k], v) for k, v in moments.items())
    losses = {m["step"]: m["loss"] for m in read_metrics(root / "fsdp2")}
    again = {m["step"]: m["loss"] for m in read_metrics(root / "resumed")}
    assert [again[s] for s in range(1, CKPT_STEPS + 1)] == [losses[s] for s in range(1, CKPT_STEPS + 1)]
