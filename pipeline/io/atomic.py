"""Atomic file writes: write a temp file in the target's directory, then ``os.replace``.

On any error the temp file is removed and an existing target is left untouched.
"""
from __future__ import annotations

import contextlib
import os
import tempfile
from typing import Iterator

from .errors import StrandFileError


def _temp_path(path: str) -> str:
    d, name = os.path.split(os.path.abspath(path))
    if not os.path.isdir(d):
        raise StrandFileError(path, f"directory {d!r} does not exist")
    if os.path.isdir(path):
        raise StrandFileError(path, "is a directory")
    stem, ext = os.path.splitext(name)
    # keep the extension: some libraries (USD) choose the format from it
    fd, tmp = tempfile.mkstemp(prefix=f".{stem}.", suffix=f".tmp{ext}", dir=d)
    os.close(fd)
    return tmp


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(path) -> Iterator[str]:
    """Yield a temp path next to ``path`` (same extension); on success it replaces
    ``path``, on any exception it is deleted."""
    path = os.fspath(path)
    tmp = _temp_path(path)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the file normal permissions
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def atomic_write(path, mode: str = "wb", **kwargs):
    """Open a temp file for writing (``mode`` "wb" or "w"); it replaces ``path`` when the
    block ends without error and is deleted otherwise."""
    if mode not in ("wb", "w"):
        raise ValueError(f"atomic_write mode must be 'wb' or 'w', got {mode!r}")
    with atomic_path(path) as tmp:
        with open(tmp, mode, **kwargs) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
