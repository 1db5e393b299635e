"""The ranks of a ``torchrun`` fit: which process this is, its device, sums over ranks,
and a process group that ends with the fit that began it."""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist

from and_dataset.core.errors import AndError


@dataclass
class World:
    rank: int = 0
    size: int = 1
    local_rank: int = 0
    owns_group: bool = False  # init_world began the process group: leave_world ends it

    @property
    def main(self) -> bool:
        return self.rank == 0


def init_world(device: str) -> World:
    """The ``torchrun`` environment (RANK, WORLD_SIZE, LOCAL_RANK); gloo on CPU, nccl on GPU.

    torch 2.13 keeps a gloo group alive past ``destroy_process_group`` when
    ``torch._dynamo`` (which the first optimiser imports) is first imported after the
    group began; its worker threads then outlive the interpreter and abort the process
    at exit now and then (SIGABRT, "terminate called without an active exception").
    Imported first, the group ends when it is destroyed (tests/test_train_ddp.py).
    """
    size = int(os.environ.get("WORLD_SIZE", "1"))
    if size == 1:
        return World()
    world = World(int(os.environ["RANK"]), size, int(os.environ.get("LOCAL_RANK", "0")))
    if not dist.is_initialized():
        import torch._dynamo  # noqa: F401  (see above)

        dist.init_process_group("nccl" if device.startswith("cuda") else "gloo")
        world.owns_group = True
    return world


def leave_world(world: World) -> None:
    """End the process group ``init_world`` began (one the caller began is the caller's)."""
    if world.owns_group and dist.is_initialized():
        dist.destroy_process_group()
        world.owns_group = False


def pick_device(name: str, world: World) -> torch.device:
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise AndError(f"train.device={name} but no CUDA device is available")
        if world.size > 1:
            torch.cuda.set_device(world.local_rank)
            return torch.device("cuda", world.local_rank)
    return torch.device(name)


def all_sum(values: list[float], device, world: World) -> list[float]:
    """Element-wise sums over ranks (one process: the values themselves, no tensor)."""
    if world.size == 1:
        return [float(v) for v in values]
    t = torch.tensor(values, dtype=torch.float64, device=device)
    dist.all_reduce(t)
    return [float(v) for v in t]
