"""Data-parallel training under ``torchrun``: the process group, and a check that replicas agree.

``torchrun --nproc_per_node N recipes/train.py ...`` sets ``RANK``/``WORLD_SIZE``; `train` then
wraps its loss module in `DistributedDataParallel` (nccl when the training device is a GPU,
each rank on its own ``LOCAL_RANK`` GPU; gloo on the CPU), samples its own
shard of the store, and lets rank 0 alone write checkpoints, logs and evaluations. Run plainly,
nothing here does anything.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist


@dataclass(frozen=True)
class DistributedContext:
    rank: int = 0
    world_size: int = 1

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def init_distributed(device: torch.device | None = None) -> DistributedContext:
    """Join the process group that ``torchrun`` describes in the environment (if any): nccl
    for a CUDA ``device`` (the rank's tensors live there), gloo otherwise."""
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    if world_size <= 1:
        return DistributedContext()
    if not dist.is_initialized():
        cuda = device is not None and torch.device(device).type == "cuda"
        if cuda:
            torch.cuda.set_device(device)
        dist.init_process_group("nccl" if cuda else "gloo")
    return DistributedContext(dist.get_rank(), dist.get_world_size())


def shutdown_distributed(context: DistributedContext) -> None:
    if context.enabled and dist.is_initialized():
        dist.destroy_process_group()


def fingerprint(module: torch.nn.Module) -> torch.Tensor:
    """[n_tensors, 2] float64 sum and sum of squares of every parameter and buffer."""
    tensors = [*module.parameters(), *module.buffers()]
    return torch.stack(
        [torch.stack([t.double().sum(), t.double().square().sum()]) for t in tensors]
    )


def replicas_agree(module: torch.nn.Module, context: DistributedContext) -> bool:
    """Whether every rank holds bit-identical weights (compared through their fingerprints)."""
    if not context.enabled:
        return True
    mine = fingerprint(module)
    gathered = [torch.empty_like(mine) for _ in range(context.world_size)]
    dist.all_gather(gathered, mine)
    return all(torch.equal(g, gathered[0]) for g in gathered)


def mean_over_ranks(values: torch.Tensor, context: DistributedContext) -> torch.Tensor:
    """The mean of ``values`` over the ranks (collective; ``values`` itself when not
    distributed): what a logger should show of per-rank losses."""
    if not context.enabled:
        return values
    total = values.detach().clone()
    dist.all_reduce(total, op=dist.ReduceOp.SUM)
    return total / context.world_size


def gather_objects(value, context: DistributedContext) -> list:
    """``value`` from every rank, in rank order (one element when not distributed)."""
    if not context.enabled:
        return [value]
    out = [None] * context.world_size
    dist.all_gather_object(out, value)
    return out
