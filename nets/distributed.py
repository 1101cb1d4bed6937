"""Distributed data parallel helpers (torchrun), a no-op in a single process.

``init_distributed()`` reads the torchrun environment (``RANK``, ``WORLD_SIZE``,
``LOCAL_RANK``, ``MASTER_ADDR``, ``MASTER_PORT``) and starts a process group: ``nccl``
when the device is CUDA, ``gloo`` on CPU. Without those variables (or with
``WORLD_SIZE=1``) nothing is initialised and every helper answers for one process.
The rendezvous is torchrun's ``env://`` (``MASTER_ADDR``/``MASTER_PORT``) unless
``init_method`` names another (``file:///shared/path``, ``tcp://host:port``).
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Optional

import torch
import torch.distributed as dist

__all__ = [
    "DistInfo",
    "init_distributed",
    "is_distributed",
    "get_rank",
    "get_world_size",
    "is_main_process",
    "barrier",
    "wrap_ddp",
    "all_reduce_mean",
    "cleanup",
]


@dataclass(frozen=True)
class DistInfo:
    rank: int
    world_size: int
    local_rank: int
    device: torch.device
    backend: Optional[str]  # None when not distributed


def is_distributed() -> bool:
    return dist.is_available() and dist.is_initialized()


def get_rank() -> int:
    return dist.get_rank() if is_distributed() else 0


def get_world_size() -> int:
    return dist.get_world_size() if is_distributed() else 1


def is_main_process() -> bool:
    return get_rank() == 0


def _env_int(name: str, default: int) -> int:
    v = os.environ.get(name)
    if v is None or v == "":
        return default
    try:
        return int(v)
    except ValueError as exc:
        raise ValueError(f"environment variable {name}={v!r} is not an integer") from exc


def init_distributed(device=None, backend: Optional[str] = None, timeout_s: float = 600.0,
                     init_method: Optional[str] = None) -> DistInfo:
    """Initialise from torchrun env vars; return rank, world size and this process's device.

    ``device``: None picks ``cuda:LOCAL_RANK`` when CUDA is available, else CPU. A CUDA
    device string without an index gets ``LOCAL_RANK``. Backend: nccl on CUDA, gloo on CPU
    (override with ``backend``). ``init_method``: the rendezvous URL, default ``env://``
    (torchrun's ``MASTER_ADDR``/``MASTER_PORT``); ``file:///path`` (a file that does not
    exist yet, on a file system every rank sees) needs no port. Rank and world size come
    from ``RANK``/``WORLD_SIZE`` either way. If a process group already exists it is
    used as it is."""
    world = _env_int("WORLD_SIZE", 1)
    rank = _env_int("RANK", 0)
    local_rank = _env_int("LOCAL_RANK", 0)
    if device is None:
        dev = torch.device(f"cuda:{local_rank}") if torch.cuda.is_available() else torch.device("cpu")
    else:
        dev = torch.device(device)
        if dev.type == "cuda" and dev.index is None:
            dev = torch.device(f"cuda:{local_rank if world > 1 else torch.cuda.current_device()}")
    if dev.type == "cuda":
        torch.cuda.set_device(dev)
    if world <= 1:
        return DistInfo(0, 1, 0, dev, None)
    if rank < 0 or rank >= world:
        raise ValueError(f"RANK={rank} out of range for WORLD_SIZE={world}")
    backend = backend or ("nccl" if dev.type == "cuda" else "gloo")
    if not is_distributed():
        import datetime

        dist.init_process_group(backend=backend, init_method=init_method or "env://", rank=rank,
                                world_size=world, timeout=datetime.timedelta(seconds=timeout_s))
    return DistInfo(get_rank(), get_world_size(), local_rank, dev, dist.get_backend())


def barrier() -> None:
    if is_distributed():
        dist.barrier()


def wrap_ddp(model: torch.nn.Module, device=None, find_unused_parameters: bool = False) -> torch.nn.Module:
    """DistributedDataParallel around ``model`` when distributed, else ``model`` itself."""
    if not is_distributed():
        return model
    from torch.nn.parallel import DistributedDataParallel as DDP

    dev = torch.device(device) if device is not None else next(model.parameters()).device
    if dev.type == "cuda":
        return DDP(model, device_ids=[dev.index], output_device=dev.index,
                   find_unused_parameters=find_unused_parameters)
    return DDP(model, find_unused_parameters=find_unused_parameters)


def all_reduce_mean(t: torch.Tensor) -> torch.Tensor:
    """Mean of ``t`` over all processes (a copy; ``t`` itself when single process)."""
    if not is_distributed():
        return t
    out = t.detach().clone()
    dist.all_reduce(out, op=dist.ReduceOp.SUM)
    return out / get_world_size()


def cleanup() -> None:
    """Destroy the process group if one was started."""
    if is_distributed():
        dist.destroy_process_group()
