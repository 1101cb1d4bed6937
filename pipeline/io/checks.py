"""Input checks shared by the strand readers and writers (files, counts, coordinates,
the read memory budget).

Read budget: a reader estimates the memory a file asks for from its declared counts and
sizes and calls :func:`check_budget` before allocating anything; the limit is
``HDHAIR_MAX_READ_BYTES`` (bytes, default :data:`DEFAULT_MAX_READ_BYTES`). Readers are
wrapped in :func:`reader_errors`, so any failure the checks did not foresee still
reaches the caller as a :class:`StrandFileError` naming the file.
"""
from __future__ import annotations

import functools
import os
from typing import Optional

import numpy as np

from kernels.strands import Strands, StrandsError

from .errors import MissingExtraError, StrandFileError

#: default read budget: 4 GiB (``HDHAIR_MAX_READ_BYTES`` overrides it)
DEFAULT_MAX_READ_BYTES = 4 << 30
#: bytes a reader may need per strand point and per strand while building Strands
#: (float32 points, int64 index arrays and their temporaries)
BYTES_PER_POINT = 64
BYTES_PER_STRAND = 48


def max_read_bytes(path=None) -> int:
    """The read budget in bytes (``HDHAIR_MAX_READ_BYTES`` or the default)."""
    raw = os.environ.get("HDHAIR_MAX_READ_BYTES", "").strip()
    if not raw:
        return DEFAULT_MAX_READ_BYTES
    try:
        v = int(raw)
    except ValueError:
        v = 0
    if v <= 0:
        raise StrandFileError(path, f"HDHAIR_MAX_READ_BYTES={raw!r} is not a positive whole number of bytes")
    return v


def check_budget(path, nbytes, what: str) -> None:
    """StrandFileError when reading ``what`` needs more than the read budget."""
    limit = max_read_bytes(path)
    if nbytes > limit:
        raise StrandFileError(path, f"{what} needs about {int(nbytes):,} bytes, more than the read budget "
                                    f"of {limit:,} bytes (set HDHAIR_MAX_READ_BYTES to allow more)")


def check_strand_budget(path, num_strands: int, num_points: int, extra_bytes: int = 0) -> None:
    """:func:`check_budget` for ``num_strands`` strands of ``num_points`` points in all."""
    check_budget(path, BYTES_PER_POINT * int(num_points) + BYTES_PER_STRAND * int(num_strands)
                 + int(extra_bytes), f"{int(num_strands):,} strands with {int(num_points):,} points")


def reader_errors(fmt: str):
    """Decorator for a reader ``fn(path, ...)``: an exception other than StrandFileError
    and MissingExtraError (a parser error of a library, a MemoryError, ...) becomes a
    StrandFileError naming the file, the format and the original error."""

    def wrap(fn):
        @functools.wraps(fn)
        def reader(path, *args, **kwargs):
            try:
                return fn(path, *args, **kwargs)
            except (StrandFileError, MissingExtraError):
                raise
            except MemoryError:
                raise StrandFileError(path, f"not a readable {fmt} file: out of memory while reading") from None
            except Exception as exc:  # any other failure of a hostile file
                msg = str(exc).strip().splitlines()[0][:200] if str(exc).strip() else ""
                raise StrandFileError(path, f"not a readable {fmt} file ({type(exc).__name__}"
                                            f"{': ' + msg if msg else ''})") from exc
        return reader

    return wrap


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
    """Whole file contents (after the file_size checks); refuses files over ``max_bytes``
    (default: the read budget)."""
    size = file_size(path)
    if max_bytes is None:
        check_budget(path, size, f"the whole file ({size:,} bytes)")
    elif size > max_bytes:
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


def check_finite_values(values, name: str, path) -> None:
    """StrandFileError when a per-point / per-strand attribute holds NaN or inf."""
    a = np.asarray(values)
    if a.dtype.kind in "fc" and not np.isfinite(a).all():
        i = int(np.argmax(~np.isfinite(a.reshape(len(a), -1)).all(axis=1))) if a.ndim else 0
        raise StrandFileError(path, f"{name} contains NaN or infinite values (first at index {i})")


def check_meters_per_unit(mpu, path) -> float:
    """``mpu`` as a float; StrandFileError unless it is finite and > 0."""
    try:
        v = float(mpu)
    except (TypeError, ValueError):
        raise StrandFileError(path, f"metersPerUnit {mpu!r} is not a number") from None
    if not np.isfinite(v) or v <= 0:
        raise StrandFileError(path, f"metersPerUnit {v!r} must be finite and > 0 (0 collapses the "
                                    "points, a negative value mirrors them)")
    return v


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
