"""Input checks shared by the strand readers and writers (files, counts, coordinates)."""
from __future__ import annotations

import os
from typing import Optional

import numpy as np

from kernels.strands import Strands, StrandsError

from .errors import StrandFileError


def file_size(path) -> int:
    """Size in bytes of a readable regular file, or StrandFileError (missing, directory)."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise StrandFileError(path, "file does not exist")
    if os.path.isdir(path):
        raise StrandFileError(path, "is a directory, not a strand file")
    if not os.path.isfile(path):
        raise StrandFileError(path, "is not a regular file")
    return os.path.getsize(path)


def read_bytes(path, max_bytes: Optional[int] = None) -> bytes:
    """Whole file contents (after the file_size checks); refuses files over ``max_bytes``."""
    size = file_size(path)
    if max_bytes is not None and size > max_bytes:
        raise StrandFileError(path, f"file is {size} bytes, more than the limit of {max_bytes}")
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError as exc:
        raise StrandFileError(path, f"cannot read: {exc.strerror or exc}") from exc
    if len(data) != size:
        raise StrandFileError(path, "file changed size while being read")
    return data


def check_finite_points(points: np.ndarray, offsets: np.ndarray, path) -> None:
    """StrandFileError naming the first NaN/inf point and its strand."""
    bad = ~np.isfinite(points).all(axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        s = int(np.searchsorted(offsets, i, side="right") - 1)
        raise StrandFileError(path, f"non-finite coordinate at point {i} (strand {s})")


def make_strands(points: np.ndarray, counts: np.ndarray, path) -> Strands:
    """Strands from flat points and counts, checking finiteness; errors name ``path``."""
    counts = np.asarray(counts, dtype=np.int64)
    offsets = np.zeros(counts.size + 1, np.int64)
    np.cumsum(counts, out=offsets[1:])
    points = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    check_finite_points(points, offsets, path)
    try:
        return Strands(points, offsets)
    except StrandsError as exc:
        raise StrandFileError(path, str(exc)) from exc


def check_writable(strands, path, allow_empty_strands: bool = True) -> Strands:
    """Validate strands before writing: a Strands, finite points, and (optionally) no
    zero-point strands. Errors are StrandFileError naming ``path``."""
    if not isinstance(strands, Strands):
        raise StrandFileError(path, f"expected kernels.Strands, got {type(strands).__name__}")
    try:
        strands.validate()
    except StrandsError as exc:
        raise StrandFileError(path, f"invalid strands: {exc}") from exc
    check_finite_points(strands.points, strands.offsets, path)
    if not allow_empty_strands and strands.num_strands and (strands.counts == 0).any():
        i = int(np.argmax(strands.counts == 0))
        raise StrandFileError(path, f"strand {i} has zero points, which this format cannot "
                                    "store (pass drop_empty=True to drop zero-point strands)")
    return strands


def per_point(values, strands: Strands, name: str, path, width: int = 1) -> Optional[np.ndarray]:
    """Optional per-point attribute as float32 (P,) or (P, width); a scalar broadcasts."""
    if values is None:
        return None
    a = np.asarray(values, dtype=np.float32)
    P = strands.num_points
    shape = (P,) if width == 1 else (P, width)
    if a.ndim == 0 or (width > 1 and a.shape == (width,)):
        a = np.broadcast_to(a, shape)
    if a.shape != shape:
        raise StrandFileError(path, f"{name} must have shape {shape} (one per point), got {a.shape}")
    if not np.isfinite(a).all():
        raise StrandFileError(path, f"{name} contains NaN or infinite values")
    return np.ascontiguousarray(a)
