"""The groom attributes every strand writer accepts, checked once.

``widths`` (P,) float32 metres per point (a scalar broadcasts), ``guide`` (S,) bool per
strand, ``group_id`` (S,) int32 per strand, ``color`` (S, 3) float32 sRGB in [0, 1] per
strand (a 3-vector broadcasts). Any may be None. Each format stores what it can hold
(see :mod:`pipeline.io.formats`) and ignores the rest; :func:`groom_arrays` validates all
four the same way for every writer, and readers return the same keys where the file holds
them.
"""
from __future__ import annotations

from typing import NamedTuple, Optional

import numpy as np

from kernels.strands import Strands

from .checks import per_point
from .errors import StrandFileError

GROOM_KEYS = ("widths", "guide", "group_id", "color")
DEFAULT_WIDTH = 1e-4  # metres: a human hair is ~50-100 micrometres thick
#: sRGB colour written where a format needs one and none is given (a mid brown)
DEFAULT_COLOR = (0.36, 0.25, 0.17)


class Groom(NamedTuple):
    """Validated groom attributes (see the module docstring); None where not given."""
    widths: Optional[np.ndarray]  # (P,) float32 metres
    guide: Optional[np.ndarray]  # (S,) bool
    group_id: Optional[np.ndarray]  # (S,) int32
    color: Optional[np.ndarray]  # (S, 3) float32 sRGB in [0, 1]

    def for_strands(self, keep: np.ndarray) -> "Groom":
        """The attributes of the strands where ``keep`` (S,) bool is True (per-point
        arrays unchanged: used when zero-point strands are dropped)."""
        return Groom(self.widths, *(None if a is None else a[keep]
                                    for a in (self.guide, self.group_id, self.color)))


def groom_arrays(strands: Strands, path, widths=None, guide=None, group_id=None, color=None) -> Groom:
    """Check and normalise the four groom options for ``strands``; StrandFileError naming
    ``path`` and the option on a wrong shape, a non-finite value, a negative width, a
    ``group_id`` outside int32 or a colour outside [0, 1]."""
    S = strands.num_strands
    w = per_point(widths, strands, "widths", path)
    if w is not None and w.size and w.min() < 0:
        raise StrandFileError(path, "widths must be >= 0 (metres)")

    def per_strand(values, name, dtype, width=1):
        if values is None:
            return None
        a = np.asarray(values)
        shape = (S,) if width == 1 else (S, width)
        if a.ndim == 0 or (width > 1 and a.shape == (width,)):
            a = np.broadcast_to(a, shape)
        if a.shape != shape:
            raise StrandFileError(path, f"{name} must have shape {shape} (one per strand), got {a.shape}")
        if a.dtype.kind not in "biuf":
            raise StrandFileError(path, f"{name} must be numeric, got {a.dtype}")
        if a.dtype.kind == "f" and not np.isfinite(a).all():
            raise StrandFileError(path, f"{name} contains NaN or infinite values")
        return a

    g = per_strand(guide, "guide", bool)
    if g is not None:
        g = np.ascontiguousarray(g != 0)
    gid = per_strand(group_id, "group_id", np.int32)
    if gid is not None:
        if gid.dtype.kind == "f" and gid.size and not np.all(gid == np.round(gid)):
            raise StrandFileError(path, "group_id must hold whole numbers")
        if gid.size and (gid.min() < -2**31 or gid.max() >= 2**31):
            raise StrandFileError(path, "group_id does not fit int32")
        gid = np.ascontiguousarray(gid, np.int32)
    col = per_strand(color, "color", np.float32, width=3)
    if col is not None:
        col = np.ascontiguousarray(col, np.float32)
        if col.size and (col.min() < 0 or col.max() > 1):
            raise StrandFileError(path, "color must be sRGB in [0, 1]")
    return Groom(w, g, gid, col)


def point_colors(strands: Strands, color: Optional[np.ndarray], default=DEFAULT_COLOR) -> np.ndarray:
    """Per-point (P, 3) float32 colours: each strand's ``color`` repeated over its
    points, or ``default`` everywhere when ``color`` is None."""
    if color is None:
        return np.broadcast_to(np.asarray(default, np.float32), (strands.num_points, 3)).copy()
    return np.repeat(np.asarray(color, np.float32), strands.counts, axis=0)


def per_strand_from_points(values: np.ndarray, strands: Strands) -> Optional[np.ndarray]:
    """(S, ...) per-strand values from per-point ``values`` (P, ...) when every strand's
    points agree (the form a per-strand attribute takes in a per-point format); None when
    they differ within a strand or a strand has no points."""
    values = np.asarray(values)
    if strands.num_strands == 0:
        return values[:0]
    if (strands.counts == 0).any():
        return None
    first = values[strands.offsets[:-1]]
    if not np.array_equal(np.repeat(first, strands.counts, axis=0), values):
        return None
    return first


def to_uchar(color01: np.ndarray) -> np.ndarray:
    """sRGB floats in [0, 1] -> uint8 (rounded)."""
    return np.clip(np.rint(np.asarray(color01, np.float64) * 255.0), 0, 255).astype(np.uint8)
