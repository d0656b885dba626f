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


def init_distributed() -> DistContext:
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    if world_size <= 1:
        return DistContext()
    if not dist.is_initialized():
        backend = "nccl" if torch.cuda.is_available() else "gloo"
        dist.init_process_group(backend=backend)
    return DistContext(rank=dist.get_rank(), world_size=dist.get_world_size(),
                       local_rank=int(os.environ.get("LOCAL_RANK", "0")))


def wrap_model(model: nn.Module, ctx: DistContext, strategy: str = "ddp") -> nn.Module:
    """DDP or FSDP2 around ``model`` when running distributed; the model itself otherwise."""
    if not ctx.enabled:
        return model
    if strategy == "ddp":
        from torch.nn.parallel import DistributedDataParallel

        return DistributedDataParallel(model, find_unused_parameters=False)
    if strategy == "fsdp2":
        from torch.distributed.fsdp import fully_shard

        for child in model.children():
            if any(p.requires_grad for p in child.parameters()):
                fully_shard(child)
        return fully_shard(model)
    from unified_vla.errors import ConfigError

    raise ConfigError("distributed.strategy", strategy, "allowed: ddp, fsdp2")


def all_reduce_mean(value: torch.Tensor, ctx: DistContext) -> torch.Tensor:
    """Mean of a scalar over ranks (for logging the global loss)."""
    if not ctx.enabled:
        return value
    value = value.detach().clone()
    dist.all_reduce(value, op=dist.ReduceOp.SUM)
    return value / ctx.world_size


def shutdown(ctx: DistContext) -> None:
    """Leave together: a rank that tears its gloo pairs down while a peer still talks to it aborts
    that peer ("terminate called without an active exception", SIGABRT; seen in the 2-process test)."""
    if ctx.enabled and dist.is_initialized():
        dist.barrier()
        dist.destroy_process_group()
