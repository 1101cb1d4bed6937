"""``.npz`` strands: ``points (P, 3) float32`` + ``offsets (S+1,) int64`` (+ optional
per-point ``thickness (P,)``, ``transparency (P,)``, ``colors (P, 3)``, ``widths (P,)``
metres, and per-strand ``guide (S,) bool``, ``group_id (S,) int32``, ``color (S, 3)``
float32 sRGB).

The reader also accepts the training-sample keys ``strands_points``/``strands_offsets``
(see docs/ARCHITECTURE.md). Arrays are loaded without pickle, and every member's declared
shape is checked against its stored size before anything is allocated.
"""
from __future__ import annotations

import io
import os
import zipfile
from typing import Dict, Tuple

import numpy as np

from kernels.strands import Strands

from .atomic import atomic_write
from .attrs import groom_arrays
from .checks import check_writable, file_size, make_strands, per_point
from .errors import StrandFileError

ATTRS = {"thickness": 1, "transparency": 1, "colors": 3, "widths": 1}  # per point: width
STRAND_ATTRS = {"guide": (1, np.bool_), "group_id": (1, np.int32), "color": (3, np.float32)}
_KEYS = (("points", "offsets"), ("strands_points", "strands_offsets"))


def _read_member(zf: zipfile.ZipFile, name: str, path) -> np.ndarray:
    info = zf.getinfo(name)
    with zf.open(info) as f:
        try:
            version = np.lib.format.read_magic(f)
            if version == (1, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
            elif version in ((2, 0), (3, 0)):
                shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
            else:
                raise ValueError(f"unsupported .npy version {version}")
        except ValueError as exc:
            raise StrandFileError(path, f"member {name!r} is not a valid .npy array: {exc}") from exc
        if dtype.hasobject:
            raise StrandFileError(path, f"member {name!r} holds Python objects (refused, no pickle)")
        count = int(np.prod(shape, dtype=object)) if shape else 1
        if count * dtype.itemsize > info.file_size:
            raise StrandFileError(path, f"member {name!r} declares shape {shape} ({count * dtype.itemsize} "
                                        f"bytes) but stores only {info.file_size} bytes")
        data = f.read(count * dtype.itemsize)
    if len(data) != count * dtype.itemsize:
        raise StrandFileError(path, f"member {name!r} is truncated")
    arr = np.frombuffer(data, dtype=dtype).reshape(shape, order="F" if fortran else "C")
    return arr


def parse_npz(data: bytes, path="<bytes>") -> Tuple[Strands, Dict]:
    """Parse ``.npz`` bytes -> ``(Strands, attrs)`` (attrs: the optional per-point arrays
    present in the file)."""
    if len(data) == 0:
        raise StrandFileError(path, "empty file (expected a .npz zip archive)")
    try:
        zf = zipfile.ZipFile(io.BytesIO(data))
        names = set(zf.namelist())
    except (zipfile.BadZipFile, zipfile.LargeZipFile, ValueError, OSError, EOFError) as exc:
        raise StrandFileError(path, f"not a valid .npz (zip) archive: {exc}") from exc
    with zf:
        for pk, ok in _KEYS:
            if f"{pk}.npy" in names and f"{ok}.npy" in names:
                break
        else:
            raise StrandFileError(path, "archive has no 'points' and 'offsets' arrays")
        try:
            pts = _read_member(zf, f"{pk}.npy", path)
            off = _read_member(zf, f"{ok}.npy", path)
            extra = {k: _read_member(zf, f"{k}.npy", path) for k in (*ATTRS, *STRAND_ATTRS)
                     if f"{k}.npy" in names}
        except (zipfile.BadZipFile, OSError, EOFError, ValueError, NotImplementedError) as exc:
            if isinstance(exc, StrandFileError):
                raise
            raise StrandFileError(path, f"corrupt archive member: {exc}") from exc
    if pts.ndim != 2 or pts.shape[1] != 3 or pts.dtype.kind != "f":
        raise StrandFileError(path, f"points must be a (P, 3) float array, got {pts.dtype} {pts.shape}")
    if off.ndim != 1 or off.size < 1 or off.dtype.kind not in "iu":
        raise StrandFileError(path, f"offsets must be a non-empty 1-D integer array, got {off.dtype} {off.shape}")
    off = off.astype(np.int64)
    P = pts.shape[0]
    if off[0] != 0 or off[-1] != P or (off.size > 1 and np.any(np.diff(off) < 0)):
        raise StrandFileError(path, f"offsets must start at 0, be non-decreasing and end at the point "
                                    f"count {P}")
    strands = make_strands(pts, np.diff(off), path)
    attrs = {}
    S = strands.num_strands
    for k, arr in extra.items():
        if k in STRAND_ATTRS:
            width, dtype = STRAND_ATTRS[k]
            shape = (S,) if width == 1 else (S, width)
            if arr.shape != shape or arr.dtype.kind not in "biuf":
                raise StrandFileError(path, f"{k} must be a numeric {shape} array, got {arr.dtype} {arr.shape}")
            if arr.dtype.kind == "f" and not np.isfinite(arr).all():
                raise StrandFileError(path, f"{k} contains NaN or infinite values")
            attrs[k] = arr.astype(dtype)
            continue
        shape = (P,) if ATTRS[k] == 1 else (P, ATTRS[k])
        if arr.shape != shape or arr.dtype.kind not in "fiu":
            raise StrandFileError(path, f"{k} must be a numeric {shape} array, got {arr.dtype} {arr.shape}")
        arr = arr.astype(np.float32)
        if not np.isfinite(arr).all():
            raise StrandFileError(path, f"{k} contains NaN or infinite values")
        attrs[k] = arr
    return strands, attrs


def load_npz_file(path) -> Tuple[Strands, Dict]:
    """Read a strands ``.npz`` -> ``(Strands, attrs)``."""
    file_size(path)
    with open(path, "rb") as f:
        data = f.read()
    return parse_npz(data, os.fspath(path))


def load_npz(path) -> Strands:
    return load_npz_file(path)[0]


def save_npz(strands: Strands, path, *, widths=None, guide=None, group_id=None, color=None,
             compressed: bool = False, **attrs) -> None:
    """Write ``points``/``offsets``, the groom options (checked by
    :func:`~pipeline.io.attrs.groom_arrays`) and any of ``thickness``, ``transparency``,
    ``colors`` given as per-point arrays or scalars to ``path`` (atomic)."""
    check_writable(strands, path)
    groom = groom_arrays(strands, path, widths, guide, group_id, color)
    unknown = set(attrs) - set(ATTRS)
    if unknown:
        raise StrandFileError(path, f"unknown .npz attributes {sorted(unknown)} (known: {sorted(ATTRS)})")
    arrays = {"points": strands.points, "offsets": strands.offsets}
    arrays.update({k: v for k, v in groom._asdict().items() if v is not None})
    for k, v in attrs.items():
        a = per_point(v, strands, k, path, width=ATTRS[k])
        if a is not None:
            arrays[k] = a
    with atomic_write(path, "wb") as f:
        (np.savez_compressed if compressed else np.savez)(f, **arrays)
