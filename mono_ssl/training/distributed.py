"""Where a training process runs: its device, its place in a torchrun group, and the figures ranks share.

Under ``torchrun`` (``WORLD_SIZE`` > 1) each process trains on its share of every batch with
DistributedDataParallel (gloo on CPU, NCCL on GPU). Every decision that changes what the ranks do next
(stop now, stop before the next epoch) is taken on figures all ranks share (:func:`all_reduce_max`), so
that they stay in step.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from dataclasses import dataclass

from mono_ssl.errors import UserError


@dataclass(frozen=True)
class DistContext:
    """This process's place in a (possibly single-process) run."""

    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def active(self) -> bool:
        return self.world > 1


def resolve_device(device: str | None) -> str:
    """``cpu``, ``cuda`` or ``cuda:N``; ``None``/``auto`` picks CUDA when present. CUDA asked for but absent is
    a UserError."""
    import torch

    if device in (None, "auto"):
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise UserError(f"--device {device}: CUDA is not available on this machine")
    if device != "cpu" and not device.startswith("cuda"):
        raise UserError(f"--device must be cpu or cuda, got {device!r}")
    return device


def init_distributed(device: str) -> DistContext:
    """Join the torchrun process group when ``WORLD_SIZE`` > 1 (gloo on CPU, NCCL on CUDA)."""
    import torch.distributed as dist

    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistContext()
    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device.startswith("cuda") else "gloo")
    return DistContext(rank=dist.get_rank(), world=dist.get_world_size(),
                       local_rank=int(os.environ.get("LOCAL_RANK", "0")))


def place(device: str | None) -> tuple[str, DistContext]:
    """The device of this process (``cuda:LOCAL_RANK`` under torchrun on GPUs, made current) and its context."""
    import torch

    device = resolve_device(device)
    ctx = init_distributed(device)
    if device == "cuda" and ctx.active:
        device = f"cuda:{ctx.local_rank}"
    if device.startswith("cuda"):
        torch.cuda.set_device(torch.device(device))
    return device, ctx


def logger(log: Callable[[str], None] | None, ctx: DistContext | None = None) -> Callable[[str], None]:
    """``log``, or a line to stderr when it is None; silent on every rank but the first."""
    if ctx is not None and not ctx.is_main:
        return lambda msg: None
    if log is not None:
        return log
    return lambda msg: print(msg, file=sys.stderr, flush=True)


def all_reduce_sum(values: list[float], ctx: DistContext) -> list[float]:
    """The element-wise sum of ``values`` over the ranks (``values`` itself in a single process)."""
    if not ctx.active:
        return values
    import torch
    import torch.distributed as dist

    t = torch.tensor(values, dtype=torch.float64)
    dist.all_reduce(t)
    return t.tolist()


def all_reduce_max(value: float, ctx: DistContext) -> float:
    """The largest ``value`` of all ranks (``value`` itself in a single process)."""
    if not ctx.active:
        return value
    import torch
    import torch.distributed as dist

    t = torch.tensor([value], dtype=torch.float64)
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return float(t.item())


def barrier(ctx: DistContext) -> None:
    """Wait for every rank (nothing in a single process)."""
    if ctx.active:
        import torch.distributed as dist

        dist.barrier()
