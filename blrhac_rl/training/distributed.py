"""Data-parallel pretraining under ``torchrun``: plain :class:`torch.nn.parallel.DistributedDataParallel`.

``torchrun --nproc-per-node=N recipes/pretrain.py ...`` starts N copies of the recipe with ``RANK``,
``WORLD_SIZE`` and ``LOCAL_RANK`` set; :func:`world` reads them (a plain ``python`` run is rank 0 of 1). The
configured batch is the global batch: every rank draws the same global batch of step t from (seed, t) and
keeps its own contiguous share, so N ranks x batch/N average the same gradient as 1 process x batch. Rank 0
alone writes checkpoints, metrics, logs and the out_dir's lock; the others only compute.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as torch_dist

from ..errors import ConfigError


@dataclass(frozen=True)
class World:
    """Where this process sits in a ``torchrun`` job."""

    rank: int = 0  #: global rank (0 writes)
    world_size: int = 1  #: processes in the job
    local_rank: int = 0  #: rank on this node (its GPU under CUDA)

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1

    def share(self, batch_size: int) -> int:
        """This rank's share of a global batch; refused unless the world size divides it."""
        if batch_size % self.world_size:
            raise ConfigError(
                f"optim.batch_size: the global batch {batch_size} must be divisible by the world size "
                f"{self.world_size} (torchrun --nproc-per-node x --nnodes); choose a multiple of {self.world_size}"
            )
        return batch_size // self.world_size


def world() -> World:
    """This process's place in the job, from torchrun's environment variables."""
    env = os.environ
    try:
        return World(int(env.get("RANK", 0)), int(env.get("WORLD_SIZE", 1)), int(env.get("LOCAL_RANK", 0)))
    except ValueError:
        raise ConfigError(
            f"RANK/WORLD_SIZE/LOCAL_RANK: expected integers (set by torchrun), got "
            f"{env.get('RANK')!r}/{env.get('WORLD_SIZE')!r}/{env.get('LOCAL_RANK')!r}"
        ) from None


def is_main_process() -> bool:
    return world().is_main


def device_for(device: torch.device, where: World) -> torch.device:
    """Each rank's device: its own GPU (``cuda:LOCAL_RANK``) under CUDA, the CPU otherwise."""
    if device.type == "cuda" and where.distributed:
        return torch.device("cuda", where.local_rank)
    return device


def start(where: World, device: torch.device) -> bool:
    """Join the process group (nccl on CUDA, gloo on CPU) unless this is a single process or it is joined
    already; returns True when this call started it (and so :func:`stop` should end it)."""
    if not where.distributed or torch_dist.is_initialized():
        return False
    if device.type == "cuda":
        torch.cuda.set_device(device)
    torch_dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")
    return True


def stop(started: bool) -> None:
    if started and torch_dist.is_initialized():
        torch_dist.destroy_process_group()


def barrier(where: World) -> None:
    if where.distributed:
        torch_dist.barrier()


def all_sum(values: torch.Tensor, where: World) -> torch.Tensor:
    """Sum ``values`` over the ranks (identity in a single process)."""
    if where.distributed:
        values = values.clone()
        torch_dist.all_reduce(values)
    return values


def wrap(module: torch.nn.Module, where: World, device: torch.device) -> torch.nn.Module:
    """``module`` under DDP in a job of several processes, unchanged otherwise. The parameters stay those of
    ``module`` (DDP holds it as ``.module``), so the optimiser and the checkpoints use the unwrapped model."""
    if not where.distributed:
        return module
    ids = [device.index] if device.type == "cuda" else None
    return torch.nn.parallel.DistributedDataParallel(module, device_ids=ids)
