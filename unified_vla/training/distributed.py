"""Distributed setup: the same stage script runs single-process or under ``torchrun``.

``torchrun --nproc_per_node N -m stages.cpt ...`` sets RANK / WORLD_SIZE / LOCAL_RANK; we then
join a process group (gloo on CPU, nccl on CUDA) and wrap the model in DDP (tiny/small sizes)
or shard it with FSDP2 (``fully_shard``, full sizes). Without those variables nothing changes.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch import nn


@dataclass(frozen=True)
class DistContext:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1


def init_distributed(backend: str | None = None) -> DistContext:
    """``backend`` None: nccl where CUDA is available, else gloo (the RL stage names gloo for ``--device cpu``)."""
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    if world_size <= 1:
        return DistContext()
    if not dist.is_initialized():
        backend = backend or ("nccl" if torch.cuda.is_available() else "gloo")
        dist.init_process_group(backend=backend)
    return DistContext(rank=dist.get_rank(), world_size=dist.get_world_size(),
                       local_rank=int(os.environ.get("LOCAL_RANK", "0")))


def wrap_model(model: nn.Module, ctx: DistContext, strategy: str = "ddp", bf16: bool = False) -> nn.Module:
    """DDP or FSDP2 around ``model`` when running distributed; the model itself otherwise.

    FSDP2 shards block by block (``shard_per_block``) rank 0's weights; ``bf16`` (the stage config's) makes each block gather its
    parameters in bf16 and reduce gradients in fp32 (``MixedPrecisionPolicy``); without it every parameter is
    gathered in its own dtype (``params_dtype``) and gradients are reduced in fp32."""
    if not ctx.enabled:
        return model
    if strategy == "ddp":
        from torch.nn.parallel import DistributedDataParallel

        # Which parameters a step uses depends on its batch: a batch (or a whole mixture) without VL samples leaves the
        # language head without a gradient, and DDP with find_unused_parameters=False then stops at the next step
        # ("Expected to have finished reduction in the prior iteration"): measured on `uvla stage cpt --nproc 2` over
        # start frames alone. Finding them costs one graph walk per step, small beside these models' steps.
        return DistributedDataParallel(model, find_unused_parameters=True)
    if strategy == "fsdp2":
        # each rank keeps its own part of the weights it holds, and the ranks were seeded apart (seed + rank): rank
        # 0's weights first, as DDP starts from, or every tensor is a patchwork of the ranks' initialisations
        broadcast_parameters(model, ctx)
        return shard_per_block(model, bf16=bf16)
    from unified_vla.errors import ConfigError

    raise ConfigError("distributed.strategy", strategy, "allowed: ddp, fsdp2")


def shard_per_block(model: nn.Module, bf16: bool = False) -> nn.Module:
    """FSDP2 (``fully_shard``) on each block of the model, then on what each module group has left, then the root.

    One unit per block (ViT block, VLM decoder layer, DiT block / Gemma expert layer: ``FlowVLA.fsdp_units``) keeps
    about two blocks' parameters gathered at a time, where one unit per top-level child gathered the whole VLM at
    once (the memory plan's ``gathered params`` row: 21 GiB for qwen-vla-full in fp32). A unit's trainable
    parameters must share one dtype (FSDP2: "FSDP expects uniform original parameter dtype"), so a group whose
    ``params_dtype`` differs from the root's (a bf16 VLM beside the fp32 expert) gets its remaining parameter-holding
    modules (embeddings, norms, projections) as one unit of its own. A model without ``fsdp_units`` (a toy) is
    sharded per top-level child with trainable parameters, as before.

    Blocks gather their inputs' dtype too (``cast_forward_inputs``); the root does not: the batch (actions, noise,
    tau) stays fp32, so the flow-matching target and the loss are fp32 whatever the blocks compute in."""
    from torch.distributed.fsdp import (
        MixedPrecisionPolicy,
        fully_shard,
        register_fsdp_forward_method,
    )

    compute = torch.bfloat16 if bf16 else None  # None: each parameter in its own dtype
    block_policy = MixedPrecisionPolicy(param_dtype=compute, reduce_dtype=torch.float32)
    root_policy = MixedPrecisionPolicy(param_dtype=compute, reduce_dtype=torch.float32, cast_forward_inputs=False)
    for unit, methods in fsdp2_units(model):
        # a block run piece by piece (a list: pi0's shared layers) stays gathered from its forward to its backward:
        # its pieces' outputs are not all on the loss's path (the last layer's prefix MLP is not), so FSDP2's
        # re-gather before backward, hooked on the last piece's output, would not always fire
        fully_shard(unit, mp_policy=block_policy, reshard_after_forward=not isinstance(unit, list))
        for method in methods:
            register_fsdp_forward_method(unit, method)
    return fully_shard(model, mp_policy=root_policy)


def fsdp2_units(model: nn.Module) -> list[tuple[nn.Module | list[nn.Module], tuple[str, ...]]]:
    """The units ``shard_per_block`` makes before the root, in order: ``(module or list of modules, forward methods)``
    (also what the memory plan counts: ``memory_plan.fsdp_units``)."""
    if not hasattr(model, "fsdp_units"):
        return [(child, ()) for child in model.children() if any(p.requires_grad for p in child.parameters())]
    units = [(unit, methods) for _, unit, methods in model.fsdp_units()]
    sharded = {id(p) for unit, _ in units for module in (unit if isinstance(unit, list) else [unit])
               for p in module.parameters()}
    return units + [(leftover, ()) for leftover in _leftover_groups(model, sharded)]


def _leftover_groups(model: nn.Module, sharded: set[int]) -> list[list[nn.Module]]:
    """Per module group whose unsharded parameters are of another dtype than the root's (the expert's, which holds
    the adapter, the readout and the rest the model reads outside any ``forward``): its parameter-holding modules
    not inside a block, as one unit. Empty when every group has one dtype (the root takes them all)."""
    root_dtype = model.group_dtype("expert")
    groups: dict[str, list[nn.Module]] = {}
    for name, module in model.named_modules():
        own = [(n, p) for n, p in module.named_parameters(recurse=False) if id(p) not in sharded]
        if not own:
            continue
        group = model.module_group(f"{name}.{own[0][0]}")
        if own[0][1].dtype != root_dtype and group != "expert":
            groups.setdefault(group, []).append(module)
    return list(groups.values())


def all_reduce_mean(value: torch.Tensor, ctx: DistContext) -> torch.Tensor:
    """Mean of a scalar over ranks (for logging the global loss)."""
    if not ctx.enabled:
        return value
    reduced = value.detach().to(_comm_device(), copy=True)  # nccl reduces on the GPU, gloo on the CPU
    dist.all_reduce(reduced, op=dist.ReduceOp.SUM)
    return reduced.to(value.device) / ctx.world_size


# ---- collectives for loops that run no DDP forward (the RL update: its losses call the model's velocity and value
# functions, not ``forward``, so gradients are summed by hand; tensors on any device, moved to the backend's)


def _comm_device() -> torch.device:
    """Where the backend reduces: the current GPU under nccl, the CPU under gloo."""
    return torch.device("cuda", torch.cuda.current_device()) if dist.get_backend() == "nccl" else torch.device("cpu")


def all_reduce(value: torch.Tensor, ctx: DistContext, op: str = "sum") -> torch.Tensor:
    """``op`` (sum | max) of ``value`` over ranks, a new tensor on ``value``'s device (``value`` itself alone)."""
    if not ctx.enabled:
        return value
    reduce_op = {"sum": dist.ReduceOp.SUM, "max": dist.ReduceOp.MAX}[op]
    out = value.detach().to(_comm_device(), copy=True)
    dist.all_reduce(out, op=reduce_op)
    return out.to(value.device)


def broadcast(value: torch.Tensor, ctx: DistContext, src: int = 0) -> torch.Tensor:
    """Rank ``src``'s ``value`` on every rank (a new tensor on ``value``'s device)."""
    if not ctx.enabled:
        return value
    out = value.detach().to(_comm_device(), copy=True)
    dist.broadcast(out, src=src)
    return out.to(value.device)


def broadcast_parameters(module: nn.Module, ctx: DistContext, src: int = 0) -> None:
    """Start every rank from rank ``src``'s weights (what DDP does at wrap time), in place."""
    if not ctx.enabled:
        return
    with torch.no_grad():
        for tensor in [*module.parameters(), *module.buffers()]:
            tensor.copy_(broadcast(tensor, ctx, src))


def all_gather_rows(value: torch.Tensor, ctx: DistContext) -> tuple[torch.Tensor, int]:
    """``(rows of every rank concatenated in rank order [sum M_r, ...], this rank's offset in them)``; the ranks may
    hold different numbers of rows ``M_r`` (padded to the longest for the collective)."""
    if not ctx.enabled:
        return value, 0
    device = _comm_device()
    sizes = [torch.zeros(1, dtype=torch.long, device=device) for _ in range(ctx.world_size)]
    dist.all_gather(sizes, torch.tensor([value.shape[0]], dtype=torch.long, device=device))
    counts = [int(size) for size in sizes]
    padded = torch.zeros((max(counts), *value.shape[1:]), dtype=value.dtype, device=device)
    padded[: value.shape[0]] = value.detach().to(device)
    parts = [torch.empty_like(padded) for _ in range(ctx.world_size)]
    dist.all_gather(parts, padded)
    rows = torch.cat([part[:count] for part, count in zip(parts, counts, strict=True)]).to(value.device)
    return rows, sum(counts[: ctx.rank])


def all_reduce_gradients(params: list[nn.Parameter], ctx: DistContext) -> None:
    """Sum each parameter's gradient over ranks, in place, in one collective.

    Each rank's loss must be its rows' share of the global mean (their sum over the global count), so the sum is
    that mean's gradient. A gradient no rank has stays None (the optimiser skips it, as one process's would); one
    that only some ranks have counts as 0 on the others."""
    if not ctx.enabled or not params:
        return
    device = _comm_device()
    present = torch.tensor([p.grad is not None for p in params], dtype=torch.float32, device=device)
    flat = torch.cat([present, *[(p.grad if p.grad is not None else torch.zeros_like(p)).detach().reshape(-1)
                                 .to(device, torch.float32) for p in params]])
    dist.all_reduce(flat, op=dist.ReduceOp.SUM)
    offset, had = len(params), flat[: len(params)].cpu() > 0
    for i, p in enumerate(params):
        size = p.numel()
        if had[i]:
            p.grad = flat[offset: offset + size].view_as(p).to(p.device, p.dtype)
        offset += size


def shutdown(ctx: DistContext) -> None:
    """Leave together: a rank that tears its gloo pairs down while a peer still talks to it aborts
    that peer ("terminate called without an active exception", SIGABRT; seen in the 2-process test)."""
    if ctx.enabled and dist.is_initialized():
        dist.barrier()
        dist.destroy_process_group()
