"""Count-prefixed strand files: ``int32 S``, then per strand ``int32 n`` followed by
``n * point_floats`` float32 whose first three are x, y, z (USC-HairSalon ``.data``:
3 floats a point; CT2Hair ``.bin``: 7). One parser and one encoder for both formats.
"""
from __future__ import annotations

import struct

import numpy as np

from kernels.strands import Strands

from .checks import check_strand_budget, check_writable, make_strands
from .errors import StrandFileError

I32_MAX = 2**31 - 1


def parse_counted(data: bytes, path, point_floats: int) -> Strands:
    """Parse ``int32 S``, then per strand ``int32 n`` + ``n * point_floats`` float32 whose
    first three are x, y, z (``.data``: 3; CT2Hair ``.bin``: 7). Every count is checked
    against the bytes left before anything is allocated."""
    size = len(data)
    stride = 4 * point_floats
    if size == 0:
        raise StrandFileError(path, "empty file (expected an int32 strand count first)")
    if size < 4:
        raise StrandFileError(path, f"truncated: {size} bytes, too short for the strand count")
    (S,) = struct.unpack_from("<i", data, 0)
    if S < 0:
        raise StrandFileError(path, f"negative strand count {S}")
    if S > (size - 4) // 4:  # every strand needs at least its 4-byte point count
        raise StrandFileError(path, f"strand count {S} is larger than a file of {size} bytes can hold")
    check_strand_budget(path, S, 0, size)
    counts = np.empty(S, np.int64)
    starts = np.empty(S, np.int64)  # byte offset of each strand's first float
    pos = 4
    unpack = struct.Struct("<i").unpack_from
    for i in range(S):
        if pos + 4 > size:
            raise StrandFileError(path, f"truncated: file ends before the point count of strand {i} "
                                        f"(of {S})")
        (n,) = unpack(data, pos)
        if n < 0:
            raise StrandFileError(path, f"negative point count {n} for strand {i}")
        pos += 4
        if n > (size - pos) // stride:
            raise StrandFileError(path, f"truncated: strand {i} claims {n} points but only "
                                        f"{size - pos} bytes remain")
        counts[i] = n
        starts[i] = pos
        pos += stride * n
    if pos != size:
        raise StrandFileError(path, f"{size - pos} unexpected trailing bytes after strand {S - 1}")
    # gather the float32 payload without the per-strand count words
    words = np.frombuffer(data, dtype="<f4")
    P = int(counts.sum())
    check_strand_budget(path, S, P, size)
    first = starts // 4
    before = np.concatenate([[0], np.cumsum(counts)[:-1]]) if S else np.zeros(0, np.int64)
    point_word = np.repeat(first - point_floats * before, counts) + point_floats * np.arange(P)
    idx = (point_word[:, None] + np.arange(3)[None, :]).reshape(-1)
    pts = words[idx].astype(np.float32).reshape(P, 3)
    return make_strands(pts, counts, path)


def encode_counted(strands: Strands, path, point_floats: int, fmt: str) -> bytes:
    """The bytes of ``strands`` in the count-prefixed layout (floats after x, y, z are
    zero); checked: finite points, counts that fit int32 (``fmt`` names the format)."""
    check_writable(strands, path)
    S, P = strands.num_strands, strands.num_points
    if S > I32_MAX or (S and int(strands.counts.max()) > I32_MAX):
        raise StrandFileError(path, f"too many strands or points for the int32 counts of {fmt}")
    out = np.empty(1 + S + point_floats * P, dtype="<i4")
    out[0] = S
    head = 1 + np.arange(S, dtype=np.int64) + point_floats * strands.offsets[:-1]  # index of each n
    is_head = np.zeros(out.size, bool)
    is_head[head] = True
    out[head] = strands.counts
    rec = np.zeros((P, point_floats), "<f4")
    rec[:, :3] = strands.points
    out[1:][~is_head[1:]] = rec.reshape(-1).view("<i4")
    return out.tobytes()
