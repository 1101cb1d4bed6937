"""Groom structure from the strands: guide strands, clump groups and tapered widths.

- features: per strand the root (3) and its shape, the strand resampled to
  :data:`SHAPE_POINTS` points at equal arc length, relative to the root, scaled by
  ``shape_weight / sqrt(SHAPE_POINTS)`` (so the shape term is an RMS distance in metres).
- guides: farthest-point sampling in that feature space (torch, float64), starting from a
  strand drawn with ``seed``: evenly spread over the scalp *and* over the shapes.
- clumps: every strand joins the clump of its nearest guide in feature space
  (``group_id`` = the guide's rank); a guide is in its own clump.
- widths: per point, linear in the arc-length fraction from ``root_width`` at the root to
  ``tip_width`` at the tip (metres).
"""
from __future__ import annotations

from typing import Optional, Tuple

import numpy as np
import torch

from kernels.strands import Strands

SHAPE_POINTS = 8
#: metres; human scalp hair is 50-100 um thick at the root and thins toward the tip
ROOT_WIDTH_M = 8.0e-5
TIP_WIDTH_M = 2.0e-5


def default_guide_count(num_strands: int) -> int:
    """Guides for ``num_strands`` strands: ``2.5 sqrt(S)`` clipped to [1, 400] (250 for 10,000)."""
    return int(max(1, min(num_strands, 400, round(2.5 * np.sqrt(max(num_strands, 1))))))


def strand_features(strands: Strands, shape_weight: float = 1.0) -> np.ndarray:
    """(S, 3 + 3 * SHAPE_POINTS) float64 root + scaled root-relative shape features."""
    S = strands.num_strands
    rs = strands.resample(n=SHAPE_POINTS, smooth=False)
    pad, lengths = rs.to_padded(SHAPE_POINTS)
    root = strands.roots().astype(np.float64)
    pad = pad.astype(np.float64)
    short = lengths < SHAPE_POINTS  # zero-length strands come back as their root only
    pad[short] = root[short, None, :]
    rel = (pad - root[:, None, :]) * (shape_weight / np.sqrt(SHAPE_POINTS))
    return np.concatenate([root, rel.reshape(S, -1)], axis=1)


def _fps(x: torch.Tensor, n: int, start: int) -> torch.Tensor:
    dist = torch.full((x.shape[0],), float("inf"), dtype=x.dtype)
    idx = torch.empty(n, dtype=torch.long)
    j = int(start)
    for i in range(n):
        idx[i] = j
        dist = torch.minimum(dist, ((x - x[j]) ** 2).sum(1))
        j = int(torch.argmax(dist))
    return idx


def guides_and_clumps(strands: Strands, seed: int = 0, n_guides: Optional[int] = None,
                      shape_weight: float = 1.0) -> Tuple[np.ndarray, np.ndarray]:
    """-> ``(guide (S,) bool, group_id (S,) int32)`` (rules in the module docstring);
    deterministic for a given ``seed``."""
    S = strands.num_strands
    if S == 0:
        return np.zeros(0, bool), np.zeros(0, np.int32)
    n = default_guide_count(S) if n_guides is None else int(n_guides)
    if not 1 <= n <= S:
        raise ValueError(f"n_guides must be in [1, {S}], got {n}")
    x = torch.from_numpy(strand_features(strands, shape_weight))
    start = int(np.random.default_rng(seed).integers(S))
    gidx = _fps(x, n, start)
    group = torch.empty(S, dtype=torch.long)
    g = x[gidx]
    for a in range(0, S, 8192):
        group[a:a + 8192] = torch.cdist(x[a:a + 8192], g).argmin(1)
    group[gidx] = torch.arange(n)
    guide = np.zeros(S, bool)
    guide[gidx.numpy()] = True
    return guide, group.numpy().astype(np.int32)


def tapered_widths(strands: Strands, root_width: float = ROOT_WIDTH_M, tip_width: float = TIP_WIDTH_M) -> np.ndarray:
    """(P,) float32 widths (metres), linear in arc-length fraction root -> tip."""
    if not (root_width > 0 and tip_width > 0):
        raise ValueError("widths must be > 0")
    arc, L = strands._arc_and_lengths()
    Lp = np.repeat(L, strands.counts)
    u = np.divide(arc, Lp, out=np.zeros_like(arc), where=Lp > 0)
    return (root_width + (tip_width - root_width) * u).astype(np.float32)
