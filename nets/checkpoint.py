"""Training checkpoints: save / load / resume.

A checkpoint is a plain dict saved with ``torch.save`` and read back with
``torch.load(..., weights_only=True)`` (only tensors, numbers, strings, lists and dicts):

- ``model``: ``state_dict`` of the (unwrapped) model
- ``optimizer``, ``scheduler``: their ``state_dict`` (or absent)
- ``step``, ``epoch``: ints (the next step to run is ``step``)
- ``rng``: torch CPU RNG state (uint8 tensor), CUDA RNG states (list) and numpy's
  MT19937 state as plain values
- ``config``: plain dict (model configuration), ``extra``: any JSON-able dict

Writes are atomic: the file is written to a temp file in the same folder and moved into
place with ``os.replace``, so a crash never leaves a half-written checkpoint.
"""
from __future__ import annotations

import contextlib
import os
import random
import tempfile
from pathlib import Path
from typing import Any, Dict, Iterator, Optional

import numpy as np
import torch

__all__ = [
    "CheckpointError",
    "atomic_torch_save",
    "inference_state_dict",
    "read_weights_file",
    "load_float_state",
    "capture_rng_state",
    "restore_rng_state",
    "save_checkpoint",
    "load_checkpoint",
    "latest_checkpoint",
    "resume",
]

LATEST_NAME = "latest.pt"


class CheckpointError(ValueError):
    """A checkpoint file is missing, unreadable or lacks required entries."""


def unwrap(model: torch.nn.Module) -> torch.nn.Module:
    """The module inside a DistributedDataParallel / DataParallel wrapper (or the model)."""
    return model.module if hasattr(model, "module") and isinstance(model.module, torch.nn.Module) else model


@contextlib.contextmanager
def atomic_path(path) -> Iterator[str]:
    """Yield a temp path next to ``path`` (same extension: some libraries choose the
    format from it); when the block ends without error it replaces ``path`` with normal
    permissions, otherwise it is deleted. The project's one atomic-write mechanism
    (``pipeline.io.atomic`` adds strand-file checks on top). The folder must exist."""
    d, name = os.path.split(os.path.abspath(os.fspath(path)))
    stem, ext = os.path.splitext(name)
    fd, tmp = tempfile.mkstemp(prefix=f".{stem}.", suffix=f".tmp{ext}", dir=d)
    os.close(fd)
    try:
        yield tmp
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def atomic_file(path, mode: str = "wb", **kwargs):
    """Open a temp file next to ``path`` for writing (parent folders are created); it
    replaces ``path`` when the block ends without error (flushed and fsynced) and is
    deleted otherwise."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        with open(tmp, mode, **kwargs) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())


def atomic_torch_save(obj: Any, path) -> Path:
    """``torch.save(obj)`` to ``path`` via a temp file + ``os.replace``."""
    with atomic_file(path) as f:
        torch.save(obj, f)
    return Path(path)


def inference_state_dict(model: torch.nn.Module, fp16: bool = True) -> Dict[str, torch.Tensor]:
    """Detached CPU copies of ``model``'s state (unwrapped from DDP); floating tensors as
    float16 when ``fp16``. What the exported weights files hold."""
    return {k: (v.detach().half() if fp16 and v.is_floating_point() else v.detach()).cpu().clone()
            for k, v in unwrap(model).state_dict().items()}


def read_weights_file(path, what: str) -> Dict[str, Any]:
    """``torch.load(path, weights_only=True)`` of a weights dict, with errors that name
    ``what`` and the file: FileNotFoundError if missing, ValueError if unreadable or not a dict."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what} weights not found: {path}")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise ValueError(f"cannot read {what} weights {path}: {exc}") from exc
    if not isinstance(obj, dict):
        raise ValueError(f"{path} is not a {what} weights file")
    return obj


def load_float_state(model: torch.nn.Module, state: Dict[str, torch.Tensor], path) -> None:
    """Load a (possibly float16) state into ``model`` as float32; a mismatch with the
    model's architecture is a ValueError naming ``path``."""
    try:
        model.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in state.items()})
    except RuntimeError as exc:
        raise ValueError(f"{path}: weights do not match the model config: {exc}") from exc


def capture_rng_state() -> Dict[str, Any]:
    """torch (CPU + CUDA), numpy and python RNG states as weights_only-loadable values."""
    np_state = np.random.get_state()
    py_state = random.getstate()
    state = {
        "torch": torch.get_rng_state(),
        "numpy": {
            "name": str(np_state[0]),
            "keys": torch.from_numpy(np.asarray(np_state[1], dtype=np.int64)),
            "pos": int(np_state[2]),
            "has_gauss": int(np_state[3]),
            "cached_gaussian": float(np_state[4]),
        },
        "python": {"version": int(py_state[0]), "state": list(py_state[1]),
                   "gauss": py_state[2] if py_state[2] is None else float(py_state[2])},
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore_rng_state(state: Dict[str, Any]) -> None:
    """Inverse of :func:`capture_rng_state` (missing parts are left alone)."""
    if "torch" in state:
        torch.set_rng_state(state["torch"].cpu().to(torch.uint8))
    if "numpy" in state:
        n = state["numpy"]
        np.random.set_state((n["name"], n["keys"].cpu().numpy().astype(np.uint32), n["pos"],
                             n["has_gauss"], n["cached_gaussian"]))
    if "python" in state:
        p = state["python"]
        random.setstate((p["version"], tuple(p["state"]), p["gauss"]))
    if "cuda" in state and torch.cuda.is_available():
        cuda_states = state["cuda"]
        if len(cuda_states) == torch.cuda.device_count():
            torch.cuda.set_rng_state_all([s.cpu().to(torch.uint8) for s in cuda_states])


def save_checkpoint(path, model: torch.nn.Module, optimizer=None, scheduler=None, *,
                    step: int = 0, epoch: int = 0, config: Optional[dict] = None,
                    extra: Optional[dict] = None, scaler=None, also_latest: bool = True) -> Path:
    """Save a checkpoint dict to ``path`` atomically; return the path.

    With ``also_latest`` a copy named ``latest.pt`` is written beside it (also atomic), so
    :func:`resume` finds the newest state without listing files."""
    ckpt: Dict[str, Any] = {
        "model": unwrap(model).state_dict(),
        "step": int(step),
        "epoch": int(epoch),
        "rng": capture_rng_state(),
        "config": dict(config) if config is not None else {},
        "extra": dict(extra) if extra is not None else {},
    }
    if optimizer is not None:
        ckpt["optimizer"] = optimizer.state_dict()
    if scheduler is not None:
        ckpt["scheduler"] = scheduler.state_dict()
    if scaler is not None:
        ckpt["scaler"] = scaler.state_dict()
    path = atomic_torch_save(ckpt, path)
    if also_latest and path.name != LATEST_NAME:
        atomic_torch_save(ckpt, path.parent / LATEST_NAME)
    return path


def load_checkpoint(path, map_location="cpu") -> Dict[str, Any]:
    """Read a checkpoint dict with ``torch.load(..., weights_only=True)``."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path}")
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # corrupt / truncated / not a torch file
        raise CheckpointError(f"cannot read checkpoint {path}: {exc}") from exc
    if not isinstance(ckpt, dict) or "model" not in ckpt:
        raise CheckpointError(f"{path} is not a checkpoint dict with a 'model' entry")
    return ckpt


def latest_checkpoint(folder) -> Optional[Path]:
    """``folder/latest.pt`` if present, else the ``step_*.pt`` with the highest step."""
    folder = Path(folder)
    if not folder.is_dir():
        return None
    latest = folder / LATEST_NAME
    if latest.is_file():
        return latest
    best, best_step = None, -1
    for p in folder.glob("step_*.pt"):
        try:
            s = int(p.stem.split("_", 1)[1])
        except ValueError:
            continue
        if s > best_step:
            best, best_step = p, s
    return best


def resume(folder_or_file, model: torch.nn.Module, optimizer=None, scheduler=None, *,
           scaler=None, map_location="cpu", restore_rng: bool = True,
           strict: bool = True) -> Optional[Dict[str, Any]]:
    """Load the newest checkpoint into ``model`` / ``optimizer`` / ``scheduler`` in place.

    Returns the checkpoint dict (with ``step`` / ``epoch``), or None when there is none."""
    p = Path(folder_or_file)
    path = p if p.is_file() else latest_checkpoint(p)
    if path is None:
        return None
    ckpt = load_checkpoint(path, map_location=map_location)
    unwrap(model).load_state_dict(ckpt["model"], strict=strict)
    if optimizer is not None and "optimizer" in ckpt:
        optimizer.load_state_dict(ckpt["optimizer"])
    if scheduler is not None and "scheduler" in ckpt:
        scheduler.load_state_dict(ckpt["scheduler"])
    if scaler is not None and "scaler" in ckpt:
        scaler.load_state_dict(ckpt["scaler"])
    if restore_rng and "rng" in ckpt:
        restore_rng_state(ckpt["rng"])
    return ckpt


def set_step_schedule(optimizer, scheduler, lr: float, step_size: int, gamma: float, step: int) -> bool:
    """Put a resumed ``StepLR`` run on the schedule given now: ``lr * gamma ** (step // step_size)``.

    A checkpoint stores the optimizer's and scheduler's state, so without this a resumed run
    would silently keep the learning rate and decay interval it was started with. With the
    same values as before nothing changes (returns False); otherwise the current learning
    rate and the scheduler's base rate, interval and factor are replaced (returns True)."""
    step_size, step = int(step_size), int(step)
    if step_size < 1:
        raise ValueError(f"step_size must be >= 1, got {step_size}")
    now = float(lr) * float(gamma) ** (step // step_size)
    groups = optimizer.param_groups
    same = (scheduler.step_size == step_size and scheduler.gamma == gamma
            and all(b == lr for b in scheduler.base_lrs)
            and all(abs(g["lr"] - now) <= 1e-12 * max(1.0, now) for g in groups))
    if same:
        return False
    scheduler.step_size, scheduler.gamma = step_size, float(gamma)
    scheduler.base_lrs = [float(lr)] * len(groups)
    for g in groups:
        g["lr"] = now
        g["initial_lr"] = float(lr)
    scheduler._last_lr = [now] * len(groups)
    return True
