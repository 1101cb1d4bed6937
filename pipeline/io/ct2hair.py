"""CT2Hair ``.bin`` strands (little-endian, no header), as CT2Hair writes its results.

Layout: ``int32 S``, then per strand ``int32 n`` followed by ``n * 7 float32``: x, y, z
and four further values per point that this reader skips (hairutil reads the file the
same way); the writer stores zeros there. The file records no unit: points are read as
they are (metres unless told otherwise, see ``hdhair convert --units``). Counts are
checked against the file size before anything is allocated.
"""
from __future__ import annotations

import os

from kernels.strands import Strands

from .atomic import atomic_write
from .attrs import groom_arrays
from .checks import read_bytes, reader_errors
from .counted import encode_counted, parse_counted

POINT_FLOATS = 7


def parse_bin(data: bytes, path="<bytes>") -> Strands:
    """Parse the bytes of a CT2Hair ``.bin`` file; StrandFileError (naming ``path``)."""
    return parse_counted(data, path, POINT_FLOATS)


@reader_errors("CT2Hair .bin")
def load_bin(path) -> Strands:
    """Read a CT2Hair ``.bin`` file -> Strands."""
    return parse_bin(read_bytes(path), os.fspath(path))


def encode_bin(strands: Strands, path="<bytes>") -> bytes:
    """The ``.bin`` bytes of ``strands`` (the four extra floats per point are zero)."""
    return encode_counted(strands, path, POINT_FLOATS, ".bin")


def save_bin(strands: Strands, path, *, widths=None, guide=None, group_id=None, color=None) -> None:
    """Write a CT2Hair ``.bin`` file (atomic). The format holds points only: the groom
    options are checked and not stored."""
    payload = encode_bin(strands, path)
    groom_arrays(strands, path, widths, guide, group_id, color)
    with atomic_write(path, "wb") as f:
        f.write(payload)
