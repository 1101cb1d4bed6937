"""USC-HairSalon ``.data`` strands (little-endian, no header).

Layout: ``int32 S``, then per strand ``int32 n`` followed by ``n * 3 float32`` (x, y, z
in metres, root first). In the dataset, ``n == 1`` strands mean "no hair at this root":
they are KEPT as 1-point strands on load so that a load/save round trip is byte-exact
(use ``strands.filter_by_length(min_points=2)`` to drop them). ``n == 0`` strands are
read and written as zero-point strands. Trailing bytes after the last strand are an
error.
"""
from __future__ import annotations

import os

from kernels.strands import Strands

from .atomic import atomic_write
from .attrs import groom_arrays
from .checks import read_bytes, reader_errors
from .counted import encode_counted, parse_counted


def parse_data(data: bytes, path="<bytes>") -> Strands:
    """Parse the bytes of a ``.data`` file; StrandFileError (naming ``path``) if invalid."""
    return parse_counted(data, path, 3)


@reader_errors("USC-HairSalon .data")
def load_data(path) -> Strands:
    """Read a USC-HairSalon ``.data`` file -> Strands (1-point strands kept)."""
    return parse_data(read_bytes(path), os.fspath(path))


def encode_data(strands: Strands, path="<bytes>") -> bytes:
    """The ``.data`` bytes of ``strands`` (checked: finite, counts fit int32)."""
    return encode_counted(strands, path, 3, ".data")


def save_data(strands: Strands, path, *, widths=None, guide=None, group_id=None, color=None) -> None:
    """Write ``strands`` as a USC-HairSalon ``.data`` file (atomic). The format holds
    points only: the groom options are checked and not stored."""
    payload = encode_data(strands, path)
    groom_arrays(strands, path, widths, guide, group_id, color)
    with atomic_write(path, "wb") as f:
        f.write(payload)
