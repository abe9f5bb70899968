"""Training in several processes: torch DDP, gloo on the CPU and NCCL on CUDA, one global batch split
between the processes. ``synthgen train`` starts its own processes on a multi-core CPU (:func:`launch`,
:func:`processes_for`); ``torchrun --nproc_per_node N -m synthgen train ...`` starts them from outside.

Every process draws the same global batches (same seeds); process r trains on items r, r + N, ... of
each, and DDP averages the gradients, so N processes take the steps one process would take with the
whole batch (batch-norm statistics are each process's own share). Process 0 alone writes checkpoints
and logs; decisions that depend on the clock (a budget run's length, when to stop) are
taken by process 0 and broadcast (:func:`agree`), so every process takes the same number of steps.
Validation is shared out too: each process scores its :func:`share` of the images with process 0's
weights (:func:`same_weights`), and process 0 gathers the detections (:func:`gather_shares`). Without a
process group (``WORLD_SIZE`` unset or 1) the group's functions do nothing or hand back their input.

On this 2-core machine, quiet, two processes with one thread each train 1.16-1.21 times as many images a
second as one process with two threads (``python -m bench train``, three runs: 32.0 against 26.5, 43.6
against 35.9 and 45.3 against 39.2 images/s), since a second thread does little for the cpu preset's small
tensors; at 20- and 40-minute budgets they took 36 % and 18 % more steps and scored higher on held-out sets
(``bench/ABLATION.md``, "Training speed").
"""

from __future__ import annotations

import os
import socket
import sys
from typing import Any, Callable

import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from detector.detect import torch_threads
from synthgen.errors import UserError

#: Images of the global batch each process should hold at least, so that its batch-norm statistics
#: mean something (two processes of four images each were measured; fewer were not).
IMAGES_PER_PROCESS = 4


def world() -> tuple[int, int]:
    """``(rank, world size)`` from torchrun's environment; ``(0, 1)`` in a plain process."""
    return int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1))


def processes_for(device: torch.device, batch: int, asked: int | None) -> int:
    """How many processes ``synthgen train`` starts: ``asked`` when given (CPU only), else one per core this
    process may use, but few enough that each holds :data:`IMAGES_PER_PROCESS` images of a ``batch``; one on
    a GPU, and none of its own under torchrun (whose processes these already are)."""
    if asked is not None and asked < 1:
        raise UserError(f"--processes {asked} must be 1 or more (1: one process with all the cores' threads)")
    if world()[1] > 1:
        if asked not in (None, 1):
            raise UserError(f"--processes {asked} under torchrun: torchrun starts the processes; leave --processes out")
        return 1
    if device.type != "cpu":
        if asked not in (None, 1):
            raise UserError(f"--processes {asked} is for the CPU; on GPUs start one process per GPU with torchrun "
                            "--nproc_per_node N -m synthgen train ...")
        return 1
    if asked is not None:
        return check_share(batch, asked)
    return max(1, min(len(os.sched_getaffinity(0)), batch // IMAGES_PER_PROCESS))


def check_share(batch: int, processes: int) -> int:
    """``processes``, when each gets at least one image of every ``batch``; UserError otherwise."""
    if batch < processes:
        raise UserError(f"--batch {batch} is smaller than the {processes} training processes; give each at least "
                        "one image")
    return processes


def launch(processes: int, fn: Callable[..., Any], **kwargs) -> Any:
    """``fn(**kwargs)`` in ``processes`` processes of one process group, this one process 0; returns this
    process's result. The cores are shared out as threads (at least one each; this process's thread count
    and environment are restored afterwards). The others are fresh (spawned) processes on this machine; an
    error they share with process 0 (bad input) is reported by process 0 alone, and they are stopped when
    process 0 fails."""
    if processes == 1:
        return fn(**kwargs)
    threads = max(1, len(os.sched_getaffinity(0)) // processes)
    group = {"MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(_free_port()), "WORLD_SIZE": str(processes),
             "OMP_NUM_THREADS": str(threads)}
    saved = {k: os.environ.get(k) for k in [*group, "RANK", "LOCAL_RANK"]}
    os.environ.update(group)
    context = mp.get_context("spawn")
    others = [context.Process(target=_process, args=(rank, threads, fn, kwargs)) for rank in range(1, processes)]
    try:
        for other in others:
            other.start()
        os.environ.update(RANK="0", LOCAL_RANK="0")
        with torch_threads(threads):
            result = fn(**kwargs)
    except BaseException:
        for other in others:
            other.terminate()
        raise
    finally:
        for other in others:
            other.join()
        if dist.is_initialized():  # fn failed inside the group: leave it, so that this process trains alone again
            dist.destroy_process_group()
        _restore(saved)
    failed = [other.exitcode for other in others if other.exitcode]
    if failed:
        raise RuntimeError(f"training processes 1-{processes - 1} ended with exit codes {failed}")
    return result


def _process(rank: int, threads: int, fn: Callable[..., Any], kwargs: dict) -> None:
    """Process ``rank`` of :func:`launch`: ``fn(**kwargs)``, quiet on the errors process 0 reports."""
    os.environ.update(RANK=str(rank), LOCAL_RANK=str(rank))
    torch.set_num_threads(threads)
    try:
        fn(**kwargs)
    except (UserError, KeyboardInterrupt):
        sys.exit(2)


def _restore(saved: dict[str, str | None]) -> None:
    """The environment variables ``saved`` as they were (``None``: unset)."""
    for name, value in saved.items():
        if value is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = value


def _free_port() -> int:
    """A TCP port of this machine that nothing listens on now (process 0's rendezvous)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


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


def share(items: list) -> list:
    """This process's share of ``items``: ``items[rank::size]`` (all of them in a plain process)."""
    rank, size = (dist.get_rank(), dist.get_world_size()) if dist.is_initialized() else (0, 1)
    return items[rank::size]


def gather_shares(mine: list, total: int) -> list | None:
    """In process 0, every process's :func:`share` of a list of ``total`` results put back in the list's
    order; ``None`` in the others (``mine`` itself in a plain process)."""
    if not dist.is_initialized():
        return mine
    rank, size = dist.get_rank(), dist.get_world_size()
    shares = [None] * size if rank == 0 else None
    dist.gather_object(mine, shares, dst=0)
    if rank:
        return None
    merged = [None] * total
    for r, results in enumerate(shares):
        merged[r::size] = results
    return merged


def same_weights(model: torch.nn.Module) -> None:
    """Process 0's weights and buffers in every process's ``model`` (a weight average's batch-norm statistics
    follow each process's own batches)."""
    if dist.is_initialized():
        for tensor in model.state_dict().values():
            dist.broadcast(tensor, src=0)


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
