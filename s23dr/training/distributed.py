"""The device side of training: who this process is under torchrun, and how it computes on its device.

``setup_distributed`` initialises the process group when torchrun started several processes
(nccl on CUDA, gloo on the CPU) and names this one's rank, world size and device (``Dist``);
``all_sum`` adds a tensor over the ranks. On CUDA, training runs under autocast where the card
supports it (``amp_policy``: bfloat16 on Ampere and newer, float16 with a gradient scaler on
Volta / Turing such as the T4, none on older cards and on the CPU), copies batches from pinned
memory without blocking (``to_device``), and starts DataLoader workers as every pool of the
project does (``s23dr.workers.start_method``: ``spawn`` once CUDA is in use).
Which device the nets run on outside training is ``device.py``'s rule.
"""
from __future__ import annotations

import dataclasses
import os
from contextlib import AbstractContextManager, nullcontext
from datetime import timedelta

import torch
import torch.distributed as dist
from torch import Tensor

__all__ = ["AmpPolicy", "Dist", "all_sum", "amp_policy", "barrier", "close_distributed", "setup_distributed", "to_device"]


# ----------------------------------------------------------------------------- distributed


@dataclasses.dataclass(frozen=True)
class Dist:
    """Who this process is: ``rank`` of ``world`` processes, running on ``device``."""

    rank: int = 0
    world: int = 1
    device: torch.device = torch.device("cpu")
    owns_group: bool = False  # this call initialised the process group (and tears it down)

    @property
    def main(self) -> bool:
        """Rank 0: the one that logs and writes."""
        return self.rank == 0


def setup_distributed(device: str | None = None, timeout: timedelta | None = None) -> Dist:
    """Init the process group under torchrun (nccl on CUDA, gloo on CPU) unless one is up; pick the device."""
    want = device or ("cuda" if torch.cuda.is_available() else "cpu")
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Dist(device=torch.device(want))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    if want.startswith("cuda"):
        torch.cuda.set_device(local)
        dev = torch.device("cuda", local)
    else:
        dev = torch.device("cpu")
    owns = not dist.is_initialized()
    if owns:
        dist.init_process_group("nccl" if dev.type == "cuda" else "gloo", **({"timeout": timeout} if timeout else {}))
    return Dist(dist.get_rank(), dist.get_world_size(), dev, owns)


def all_sum(x: Tensor, d: Dist) -> Tensor:
    """Sum a tensor over ranks (identity on one process)."""
    if d.world > 1:
        x = x.to(d.device)
        dist.all_reduce(x, op=dist.ReduceOp.SUM)
    return x.cpu()


# ----------------------------------------------------------------------------- device policy


@dataclasses.dataclass(frozen=True)
class AmpPolicy:
    """Mixed precision of one device: autocast ``dtype`` (None: full float32) and whether a grad scaler is needed."""

    device_type: str = "cpu"
    dtype: torch.dtype | None = None
    scaler: bool = False

    def autocast(self) -> AbstractContextManager:
        """The autocast context of this policy (a no-op without a dtype)."""
        return torch.autocast(self.device_type, dtype=self.dtype) if self.dtype is not None else nullcontext()

    def grad_scaler(self) -> torch.amp.GradScaler:
        """A gradient scaler, enabled only where float16 needs one."""
        return torch.amp.GradScaler(self.device_type, enabled=self.scaler)


def amp_policy(device: torch.device | str, enabled: bool = True) -> AmpPolicy:
    """bfloat16 on CUDA cards of compute capability 8.0+ (Ampere on), float16 + grad scaler on 7.x
    (Volta, Turing: the T4), float32 on older cards, on the CPU and when not ``enabled``."""
    device = torch.device(device)
    if not enabled or device.type != "cuda":
        return AmpPolicy(device.type)
    major, _minor = torch.cuda.get_device_capability(device)
    if major >= 8:
        return AmpPolicy("cuda", torch.bfloat16)
    if major == 7:
        return AmpPolicy("cuda", torch.float16, scaler=True)
    return AmpPolicy("cuda")


def to_device(batch: dict[str, Tensor], device: torch.device) -> dict[str, Tensor]:
    """Move a batch dict to ``device`` (asynchronous from pinned memory on CUDA)."""
    return {k: v.to(device, non_blocking=device.type == "cuda") for k, v in batch.items()}


def barrier(d: Dist) -> None:
    """Wait for every rank (a no-op on one process)."""
    if d.world > 1:
        dist.barrier()


def close_distributed(d: Dist) -> None:
    """Wait for every rank, then tear the process group down if ``setup_distributed`` set it up."""
    if d.world > 1:
        dist.barrier()
        if d.owns_group:
            dist.destroy_process_group()
