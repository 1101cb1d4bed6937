"""Cem Yuksel ``.hair`` files (little-endian).

128-byte header: ``char[4] "HAIR"``, ``uint32 hair_count``, ``uint32 point_count``,
``uint32 arrays`` (bit flags: 1 segments, 2 points, 4 thickness, 8 transparency,
16 colors), ``uint32 d_segments``, ``float d_thickness``, ``float d_transparency``,
``float d_color[3]``, ``char info[88]``; then the present arrays in this order:
``uint16 segments[hair_count]`` (points - 1 per strand), ``float points[3P]``,
``float thickness[P]``, ``float transparency[P]``, ``float colors[3P]``. Without a
segments array every strand has ``d_segments`` segments.

Limits: a strand has at most 65,535 segments (uint16) and at least one point, so
zero-point strands cannot be stored: the writer raises unless ``drop_empty=True``. The
reader requires a points array and a file size that matches the header exactly.
The writer always writes the segments and points arrays; its header default thickness is
:data:`~pipeline.io.attrs.DEFAULT_WIDTH` (metres, like the points).
"""
from __future__ import annotations

import os
import struct
from typing import Dict, Tuple

import numpy as np

from kernels.strands import Strands

from .atomic import atomic_write
from .attrs import DEFAULT_COLOR, DEFAULT_WIDTH, groom_arrays, per_strand_from_points, point_colors
from .checks import check_strand_budget, check_writable, file_size, make_strands, per_point, read_bytes, reader_errors
from .errors import StrandFileError

HEADER = struct.Struct("<4sIIIIff3f88s")
assert HEADER.size == 128
SEGMENTS, POINTS, THICKNESS, TRANSPARENCY, COLORS = 1, 2, 4, 8, 16
MAX_SEGMENTS = 65535


def _check_header(head: bytes, size: int, path):
    """The unpacked header of a ``.hair`` file of ``size`` bytes whose first bytes are
    ``head``, after every check that needs no array (sizes, counts, flags, finite
    defaults, the read budget); StrandFileError otherwise."""
    if size == 0:
        raise StrandFileError(path, "empty file (expected a 128-byte .hair header)")
    if size < HEADER.size or len(head) < HEADER.size:
        raise StrandFileError(path, f"truncated: {size} bytes, shorter than the 128-byte header")
    magic, H, P, flags, d_seg, d_thick, d_transp, c0, c1, c2, info = HEADER.unpack_from(head, 0)
    if magic != b"HAIR":
        raise StrandFileError(path, f"wrong magic {magic!r} (expected b'HAIR')")
    if flags & ~0x1F:
        raise StrandFileError(path, f"unknown array flags 0x{flags:x}")
    if not flags & POINTS:
        raise StrandFileError(path, "file has no points array")
    expected = HEADER.size + (2 * H if flags & SEGMENTS else 0) + 12 * P
    expected += 4 * P * (bool(flags & THICKNESS) + bool(flags & TRANSPARENCY)) + (12 * P if flags & COLORS else 0)
    if expected != size:  # checked before any allocation
        what = "truncated" if size < expected else "unexpected trailing bytes"
        raise StrandFileError(path, f"{what}: header (hair_count={H}, point_count={P}, flags=0x{flags:x}) "
                                    f"implies {expected} bytes, file has {size}")
    for name, v in (("thickness", d_thick), ("transparency", d_transp), ("color", (c0, c1, c2))):
        if not np.isfinite(v).all():
            raise StrandFileError(path, f"header default {name} {v!r} is not finite")
    if not flags & SEGMENTS:  # every strand has d_segments segments: check before allocating
        if H and d_seg > MAX_SEGMENTS:
            raise StrandFileError(path, f"default segment count {d_seg} exceeds {MAX_SEGMENTS}")
        if H * (d_seg + 1) != P:
            raise StrandFileError(path, f"{H} strands of {d_seg + 1} points (the default segment count) "
                                        f"make {H * (d_seg + 1)} points but point_count is {P}")
    elif H > P:
        raise StrandFileError(path, f"{H} strands need at least {H} points but point_count is {P}")
    check_strand_budget(path, H, P, size)
    return magic, H, P, flags, d_seg, d_thick, d_transp, c0, c1, c2, info


def parse_hair(data: bytes, path="<bytes>") -> Tuple[Strands, Dict]:
    """Parse ``.hair`` bytes -> ``(Strands, attrs)``.

    ``attrs``: ``thickness`` (P,) / ``transparency`` (P,) / ``colors`` (P, 3) float32
    arrays or None when absent, the header defaults ``default_thickness``,
    ``default_transparency``, ``default_color`` (3,), ``default_segments``, and ``info``
    (str).
    """
    size = len(data)
    magic, H, P, flags, d_seg, d_thick, d_transp, c0, c1, c2, info = _check_header(data[:HEADER.size], size, path)
    pos = HEADER.size
    if flags & SEGMENTS:
        seg = np.frombuffer(data, "<u2", H, pos).astype(np.int64)
        pos += 2 * H
    else:
        seg = np.full(H, d_seg, np.int64)
    counts = seg + 1
    if int(counts.sum()) != P:
        raise StrandFileError(path, f"segments add up to {int(counts.sum())} points but point_count is {P}")

    def take(n, width):
        nonlocal pos
        a = np.frombuffer(data, "<f4", n * width, pos).astype(np.float32)
        pos += 4 * n * width
        return a.reshape(n, width) if width > 1 else a

    pts = take(P, 3)
    attrs = {"thickness": None, "transparency": None, "colors": None}
    for flag, name, width in ((THICKNESS, "thickness", 1), (TRANSPARENCY, "transparency", 1),
                              (COLORS, "colors", 3)):
        if flags & flag:
            attrs[name] = take(P, width)
            if not np.isfinite(attrs[name]).all():
                raise StrandFileError(path, f"{name} array contains NaN or infinite values")
    attrs.update(default_segments=int(d_seg), default_thickness=float(d_thick),
                 default_transparency=float(d_transp),
                 default_color=np.array([c0, c1, c2], np.float32),
                 info=info.split(b"\0", 1)[0].decode("latin-1"))
    return make_strands(pts, counts, path), attrs


@reader_errors("Cem Yuksel .hair")
def load_hair_file(path) -> Tuple[Strands, Dict]:
    """Read a ``.hair`` file -> ``(Strands, attrs)``: :func:`parse_hair`'s attrs plus the
    groom keys it holds: ``widths`` (P,) = the thickness array, ``color`` (S, 3) = the
    colour array where each strand has one colour."""
    size = file_size(path)
    with open(path, "rb") as f:  # the header's counts are checked before the file is read
        _check_header(f.read(HEADER.size), size, path)
    strands, attrs = parse_hair(read_bytes(path), os.fspath(path))
    if attrs["thickness"] is not None:
        attrs["widths"] = attrs["thickness"]
    if attrs["colors"] is not None:
        col = per_strand_from_points(attrs["colors"], strands)
        if col is not None and (col.size == 0 or (col.min() >= 0 and col.max() <= 1)):
            attrs["color"] = col
    return strands, attrs


def load_hair(path) -> Strands:
    """Read a ``.hair`` file -> Strands (attributes dropped)."""
    return load_hair_file(path)[0]


def encode_hair(strands: Strands, path="<bytes>", *, widths=None, guide=None, group_id=None,
                color=None, thickness=None, transparency=None, colors=None, info: str = "hdhair",
                default_thickness: float = DEFAULT_WIDTH, default_transparency: float = 0.0,
                default_color=DEFAULT_COLOR, default_segments=None, drop_empty: bool = False) -> bytes:
    """``.hair`` bytes. ``thickness``/``transparency`` (P,) and ``colors`` (P, 3) are
    optional per-point arrays (a scalar / 3-vector broadcasts to every point); the groom
    options fill them: ``widths`` (metres) is the thickness array, ``color`` (S, 3) the
    colour array (each strand's colour on its points); ``guide``/``group_id`` are checked
    and not stored. The ``default_*`` values go in the header (thickness in metres, like
    the points); ``default_segments`` (header only: the segments array is always written)
    defaults to the first strand's. ``drop_empty`` drops zero-point strands (otherwise they raise);
    attributes refer to the points, which are unchanged."""
    check_writable(strands, path)
    groom = groom_arrays(strands, path, widths, guide, group_id, color)
    if thickness is not None and groom.widths is not None:
        raise StrandFileError(path, "give widths or thickness, not both (they are the same array)")
    if colors is not None and groom.color is not None:
        raise StrandFileError(path, "give color (per strand) or colors (per point), not both")
    if groom.widths is not None:
        thickness = groom.widths
    if groom.color is not None:
        colors = point_colors(strands, groom.color)
    if drop_empty:
        strands = strands.compact()
    check_writable(strands, path, allow_empty_strands=False)
    H, P = strands.num_strands, strands.num_points
    seg = strands.counts - 1
    if H and int(seg.max()) > MAX_SEGMENTS:
        i = int(np.argmax(seg))
        raise StrandFileError(path, f"strand {i} has {int(seg[i])} segments; .hair stores at most "
                                    f"{MAX_SEGMENTS} (uint16)")
    if P >= 2**32 or H >= 2**32:
        raise StrandFileError(path, "too many strands or points for the uint32 counts of .hair")
    arrays = [("thickness", THICKNESS, per_point(thickness, strands, "thickness", path)),
              ("transparency", TRANSPARENCY, per_point(transparency, strands, "transparency", path)),
              ("colors", COLORS, per_point(colors, strands, "colors", path, width=3))]
    info_b = str(info).encode("latin-1", "replace")[:87]
    dc = np.asarray(default_color, np.float32).reshape(3)
    flags = SEGMENTS | POINTS
    for _, flag, arr in arrays:
        if arr is not None:
            flags |= flag
    d_seg = (int(seg[0]) if H else 0) if default_segments is None else int(default_segments)
    if not 0 <= d_seg < 2**32:
        raise StrandFileError(path, f"default_segments {d_seg} does not fit the uint32 header field")
    header = HEADER.pack(b"HAIR", H, P, flags, d_seg, float(default_thickness),
                         float(default_transparency), float(dc[0]), float(dc[1]), float(dc[2]),
                         info_b.ljust(88, b"\0"))
    parts = [header, seg.astype("<u2").tobytes(), strands.points.astype("<f4").tobytes()]
    parts += [arr.astype("<f4").tobytes() for _, _, arr in arrays if arr is not None]
    return b"".join(parts)


def save_hair(strands: Strands, path, **opts) -> None:
    """Write a ``.hair`` file (atomic); ``opts`` as for :func:`encode_hair`."""
    payload = encode_hair(strands, path, **opts)
    with atomic_write(path, "wb") as f:
        f.write(payload)
