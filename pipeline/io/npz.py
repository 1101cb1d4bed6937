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
from .checks import check_strand_budget, check_writable, make_strands, per_point, read_bytes, reader_errors
from .errors import StrandFileError

ATTRS = {"thickness": 1, "transparency": 1, "colors": 3, "widths": 1}  # per point: width
STRAND_ATTRS = {"guide": (1, np.bool_), "group_id": (1, np.int32), "color": (3, np.float32)}
_KEYS = (("points", "offsets"), ("strands_points", "strands_offsets"))


_CHUNK = 1 << 20


def _member_header(zf: zipfile.ZipFile, name: str, path):
    """``(info, shape, fortran, dtype, nbytes)`` of a member, from its zip entry and its
    .npy header alone (nothing of the array is decompressed)."""
    info = zf.getinfo(name)
    if info.flag_bits & 0x1:
        raise StrandFileError(path, f"member {name!r} is encrypted")
    if info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
        raise StrandFileError(path, f"member {name!r} uses zip compression method {info.compress_type} "
                                    "(only stored and deflated, as numpy writes them, are read)")
    try:
        with zf.open(info) as f:
            version = np.lib.format.read_magic(f)
            if version == (1, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
            elif version in ((2, 0), (3, 0)):
                shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
            else:
                raise ValueError(f"unsupported .npy version {version}")
            header_len = f.tell()
    except (StrandFileError, zipfile.BadZipFile):
        raise
    except Exception as exc:  # ValueError, SyntaxError, tokenize errors, zlib.error, ...
        raise StrandFileError(path, f"member {name!r} is not a valid .npy array: "
                                    f"{type(exc).__name__}: {exc}") from exc
    if dtype.hasobject:
        raise StrandFileError(path, f"member {name!r} holds Python objects (refused, no pickle)")
    count = int(np.prod(shape, dtype=object)) if shape else 1
    nbytes = count * dtype.itemsize
    if header_len + nbytes != info.file_size:
        raise StrandFileError(path, f"member {name!r} declares shape {shape} ({nbytes} bytes) but "
                                    f"stores {info.file_size - header_len} bytes")
    return info, shape, fortran, dtype, nbytes


def _read_member(zf: zipfile.ZipFile, name: str, path, header=None) -> np.ndarray:
    """The member's array, decompressed in chunks into a buffer of its declared size
    (never more: a deflate bomb stops at the declared size, which the caller checked
    against the read budget)."""
    info, shape, fortran, dtype, nbytes = header or _member_header(zf, name, path)
    buf = bytearray(nbytes)
    view = memoryview(buf)
    with zf.open(info) as f:
        f.read(info.file_size - nbytes)  # the .npy header, read again
        got = 0
        while got < nbytes:
            chunk = f.read(min(_CHUNK, nbytes - got))
            if not chunk:
                raise StrandFileError(path, f"member {name!r} is truncated")
            view[got:got + len(chunk)] = chunk
            got += len(chunk)
        if f.read(1):
            raise StrandFileError(path, f"member {name!r} holds more data than its header declares")
    return np.frombuffer(buf, dtype=dtype).reshape(shape, order="F" if fortran else "C")


def parse_npz(data: bytes, path="<bytes>") -> Tuple[Strands, Dict]:
    """Parse ``.npz`` bytes -> ``(Strands, attrs)`` (attrs: the optional per-point arrays
    present in the file)."""
    if len(data) == 0:
        raise StrandFileError(path, "empty file (expected a .npz zip archive)")
    try:
        zf = zipfile.ZipFile(io.BytesIO(data))
        names = set(zf.namelist())
    except Exception as exc:  # BadZipFile, LargeZipFile, ValueError, OSError, EOFError, ...
        raise StrandFileError(path, f"not a valid .npz (zip) archive: {type(exc).__name__}: {exc}") from exc
    with zf:
        for pk, ok in _KEYS:
            if f"{pk}.npy" in names and f"{ok}.npy" in names:
                break
        else:
            raise StrandFileError(path, "archive has no 'points' and 'offsets' arrays")
        try:
            wanted = [(None, f"{pk}.npy"), (None, f"{ok}.npy")]
            wanted += [(k, f"{k}.npy") for k in (*ATTRS, *STRAND_ATTRS) if f"{k}.npy" in names]
            heads = [_member_header(zf, m, path) for _, m in wanted]
            total = sum(h[4] for h in heads)
            P = int(np.prod(heads[0][1], dtype=object)) // 3 if heads[0][1] else 0
            S = max(int(np.prod(heads[1][1], dtype=object)) - 1, 0) if heads[1][1] else 0
            check_strand_budget(path, S, P, 2 * total)  # before anything is decompressed
            arrays = [_read_member(zf, m, path, h) for (_, m), h in zip(wanted, heads)]
        except StrandFileError:
            raise
        except Exception as exc:  # zlib.error, BadZipFile (CRC), OSError, EOFError, ...
            raise StrandFileError(path, f"corrupt archive member: {type(exc).__name__}: {exc}") from exc
        pts, off = arrays[0], arrays[1]
        extra = {k: a for (k, _), a in zip(wanted[2:], arrays[2:])}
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


@reader_errors(".npz")
def load_npz_file(path) -> Tuple[Strands, Dict]:
    """Read a strands ``.npz`` -> ``(Strands, attrs)``."""
    return parse_npz(read_bytes(path), os.fspath(path))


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
