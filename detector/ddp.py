"""Training in several processes (``torchrun --nproc_per_node N synthgen train ...``): torch DDP, gloo on
the CPU and NCCL on CUDA, one global batch split between the processes.

Every process draws the same global batches (same seeds); process r trains on items r, r + N, ... of
each, and DDP averages the gradients, so N processes take the steps one process would take with the
whole batch (batch-norm statistics are each process's own share). Process 0 alone validates and writes
checkpoints and logs; decisions that depend on the clock (a budget run's length, when to stop) are
taken by process 0 and broadcast (:func:`agree`), so every process takes the same number of steps.
Without torchrun's environment (``WORLD_SIZE`` unset or 1) every function here is a no-op.

On this 2-core machine, quiet, two processes with one thread each train 1.21 times as many images a
second as one process with two threads (``python -m bench train``, twice: 32.0 against 26.5 and 43.6
against 35.9 images/s), since a second thread does little for the cpu preset's small tensors.
"""

from __future__ import annotations

import os

import torch
import torch.distributed as dist


def world() -> tuple[int, int]:
    """``(rank, world size)`` from torchrun's environment; ``(0, 1)`` in a plain process."""
    return int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1))


def start(device: torch.device) -> tuple[int, int]:
    """Join the process group torchrun set up (once per process); returns ``(rank, world size)``."""
    rank, size = world()
    if size > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    return rank, size


def wrap(model: torch.nn.Module, device: torch.device) -> torch.nn.Module:
    """The model DDP-wrapped when several processes train, else the model itself."""
    if not dist.is_initialized():
        return model
    ids = [device.index] if device.type == "cuda" else None
    return torch.nn.parallel.DistributedDataParallel(model, device_ids=ids)


class ShardedBatches(torch.utils.data.Sampler):
    """This process's share of each of the global ``batches`` (a list of index lists), as a batch
    sampler: items ``rank::size``. A batch smaller than the world (a short last batch) is skipped by
    every process alike."""

    def __init__(self, batches: list[list[int]], rank: int, size: int):
        self.batches = [b[rank::size] for b in batches if len(b) >= size]

    def __len__(self) -> int:
        return len(self.batches)

    def __iter__(self):
        return iter(self.batches)


def agree(values: list[int]) -> list[int]:
    """Process 0's ``values`` in every process (integers)."""
    if not dist.is_initialized():
        return values
    t = torch.tensor(values, dtype=torch.int64)
    dist.broadcast(t, src=0)
    return t.tolist()


def finish() -> None:
    """Leave the process group (all processes wait for each other first)."""
    if dist.is_initialized():
        dist.barrier()
        dist.destroy_process_group()
