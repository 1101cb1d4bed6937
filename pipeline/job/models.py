"""The job's networks, loaded once per process.

``cached_model(loader, path, device)`` returns ``loader(path, device)`` and keeps it for
the next call with the same loader, file (resolved path, modification time and size) and
device, so a batch of photos (``hdhair run DIR``) or a second ``pipeline.run`` in one
process reads and builds each network once. A file changed on disk is loaded afresh and
its older entry dropped. Models are in eval mode and must not be modified by callers.
"""
from __future__ import annotations

import os
import threading
from pathlib import Path
from typing import Callable, Dict, Tuple

_CACHE: Dict[Tuple, object] = {}
_LOCK = threading.Lock()


def _key(loader: Callable, path, device) -> Tuple:
    p = Path(path).resolve()
    st = os.stat(p)
    return (f"{loader.__module__}.{loader.__qualname__}", str(p), str(device), st.st_mtime_ns, st.st_size)


def cached_model(loader: Callable, path, device):
    """``loader(path, device)``, cached per loader, file version and device (see the module
    docstring)."""
    key = _key(loader, path, device)
    with _LOCK:
        model = _CACHE.get(key)
        if model is None:
            model = loader(path, device)
            for k in [k for k in _CACHE if k[:3] == key[:3]]:  # an older version of the file
                del _CACHE[k]
            _CACHE[key] = model
        return model


def clear() -> None:
    """Forget every cached model (the next run loads its networks again: a cold start)."""
    with _LOCK:
        _CACHE.clear()



def prefetch(steps) -> threading.Thread:
    """Run ``steps`` (callables) one after the other on a background thread, started now:
    the run's one-time loads (networks through :func:`cached_model`, the bust's prior,
    collider and renders, modules of later stages), overlapped with preprocessing and
    ``join()``ed before they are needed. A step that fails is skipped: the run meets (and
    reports) the same problem itself. In a warm process every step finds its result made."""

    def job():
        for step in steps:
            try:
                step()
            except Exception:  # noqa: BLE001 - reported by the run when it gets there
                pass

    t = threading.Thread(target=job, name="hdhair-prefetch", daemon=True)
    t.start()
    return t
