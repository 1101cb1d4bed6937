"""Atomic file writes: write a temp file in the target's directory, then ``os.replace``.

On any error the temp file is removed and an existing target is left untouched.
"""
from __future__ import annotations

import contextlib
import os
from typing import Iterator

from nets.checkpoint import atomic_file
from nets.checkpoint import atomic_path as _atomic_path

from .errors import StrandFileError


def _check_target(path: str) -> None:
    d = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(d):
        raise StrandFileError(path, f"directory {d!r} does not exist")
    if os.path.isdir(path):
        raise StrandFileError(path, "is a directory")


@contextlib.contextmanager
def atomic_path(path) -> Iterator[str]:
    """Yield a temp path next to ``path`` (same extension); on success it replaces
    ``path``, on any exception it is deleted (:func:`nets.checkpoint.atomic_path`)."""
    path = os.fspath(path)
    _check_target(path)
    with _atomic_path(path) as tmp:
        yield tmp


@contextlib.contextmanager
def atomic_write(path, mode: str = "wb", **kwargs):
    """Open a temp file for writing (``mode`` "wb" or "w"); it replaces ``path`` when the
    block ends without error and is deleted otherwise (:func:`nets.checkpoint.atomic_file`)."""
    if mode not in ("wb", "w"):
        raise ValueError(f"atomic_write mode must be 'wb' or 'w', got {mode!r}")
    path = os.fspath(path)
    _check_target(path)
    with atomic_file(path, mode, **kwargs) as f:
        yield f
