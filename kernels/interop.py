"""Torch <-> Warp interop: device mapping and zero-copy views.

Every kernel wrapper takes torch tensors (CPU or CUDA) and launches Warp on the matching
device through views made here; no host copies. ``wp.from_torch`` shares memory with a
contiguous tensor; ``wp.to_torch`` shares memory back.
"""
from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Callable, List, Optional, Sequence

import torch
import warp as wp

_init_lock = threading.Lock()
_initialized = False


def init() -> None:
    """Initialise Warp once (quietly). Honours ``WARP_CACHE_PATH`` for the kernel cache."""
    global _initialized
    if _initialized:
        return
    with _init_lock:
        if _initialized:
            return
        wp.config.quiet = True
        if hasattr(wp, "LOG_WARNING"):
            wp.config.log_level = wp.LOG_WARNING
        cache = os.environ.get("WARP_CACHE_PATH")
        if cache:
            wp.config.kernel_cache_dir = cache
        wp.init()
        _initialized = True


def warp_device(device) -> str:
    """Torch device (or string) -> Warp device string ("cpu" or "cuda:N")."""
    init()
    dev = torch.device(device) if not isinstance(device, torch.device) else device
    if dev.type == "cpu":
        return "cpu"
    if dev.type == "cuda":
        name = f"cuda:{dev.index if dev.index is not None else torch.cuda.current_device()}"
        _share_torch_stream(name)
        return name
    raise ValueError(f"unsupported device for Warp kernels: {dev}")


_stream_shared = set()


def _share_torch_stream(name: str) -> None:
    """Make Warp launch on torch's current stream of that GPU (set once per device), so
    kernels reading or writing torch-allocated buffers are ordered with torch's work."""
    if name in _stream_shared:
        return
    with _init_lock:
        if name not in _stream_shared:
            wp.set_stream(wp.stream_from_torch(torch.cuda.current_stream(torch.device(name))), device=name)
            _stream_shared.add(name)


def default_device() -> torch.device:
    """CUDA when torch sees a GPU (and Warp supports it), else CPU."""
    if torch.cuda.is_available():
        init()
        if wp.is_cuda_available():
            return torch.device("cuda")
    return torch.device("cpu")


def as_tensor(x, device=None, dtype=torch.float32) -> torch.Tensor:
    """numpy array / tensor -> contiguous tensor of ``dtype`` on ``device``."""
    if isinstance(x, torch.Tensor):
        t = x.to(device=device or x.device, dtype=dtype)
    else:
        t = torch.as_tensor(x, dtype=dtype, device=device or "cpu")
    return t.contiguous()


def to_warp(t: torch.Tensor, dtype=None) -> "wp.array":
    """Zero-copy Warp view of a contiguous torch tensor (``dtype`` e.g. ``wp.vec3`` for a
    (..., 3) float32 tensor)."""
    init()
    if not t.is_contiguous():
        raise ValueError("to_warp needs a contiguous tensor (a copy would break zero-copy)")
    return wp.from_torch(t, dtype=dtype, requires_grad=False)


def to_torch(a: "wp.array") -> torch.Tensor:
    """Zero-copy torch view of a Warp array."""
    return wp.to_torch(a, requires_grad=False)


def torch_stream_scope(device):
    """Context manager running Warp launches on torch's current CUDA stream (no-op on CPU)."""
    dev = torch.device(device)
    if dev.type == "cuda":
        return wp.ScopedStream(wp.stream_from_torch(torch.cuda.current_stream(dev)))
    import contextlib

    return contextlib.nullcontext()


def run_threads(jobs: Sequence[Callable[[], object]], max_workers: Optional[int] = None) -> List[object]:
    """Run ``jobs`` (callables) on up to ``max_workers`` threads (default: one each) and
    return their results in order; the first exception is re-raised here. A Warp CPU
    launch runs on its calling thread and releases the GIL, so this is how the CPU
    wrappers use both cores. The pool lives for this call only, so no idle thread is left
    behind for a ``fork`` (data loader workers) to lose."""
    if len(jobs) <= 1:
        return [j() for j in jobs]
    with ThreadPoolExecutor(max_workers=max_workers or len(jobs)) as pool:
        return list(pool.map(lambda j: j(), jobs))
