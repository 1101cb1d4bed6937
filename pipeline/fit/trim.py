"""Tip fit: strands end where the photo shows the hair ending.

Growth stops where the fitted field ends, and a strand may still run a few millimetres past
the mask's edge: along the hairline over the forehead, past the tips of short hair, over the
ears. Where the camera sees that part on a pixel the mask calls not hair, the hair shows
where the photo shows skin or background. After growth (and the cover branches) each
strand's trailing run of such points is cut (:func:`kernels.photo_trim.tip_keep`); the strand
then ends halfway between its last point on hair and the first cut one, near the mask's
edge. Only tips are cut: a strand that leaves the mask and comes back in (hair passing
over an ear) keeps its middle. A strand left with fewer than :data:`MIN_POINTS` points is
dropped (its root sat on the hair's edge and the strand ran off it at once).
"""
from __future__ import annotations

from typing import Dict, Tuple

import numpy as np

from kernels.grid import HairGrid
from kernels.strands import Strands

#: fewest points a trimmed strand keeps (as growth's pruning)
MIN_POINTS = 3


def trim_to_mask(strands: Strands, inputs, device=None) -> Tuple[Strands, Dict]:
    """``strands`` with the tips on visible non-hair cut (module docstring) and counts
    (``trimmed_strands``: strands cut, ``trimmed_points``: points removed,
    ``dropped_strands``). ``inputs``: :class:`pipeline.photo.preprocess.HairInputs` (its
    ``mask_256`` and ``bust_depth_256``, x1 voxel units)."""
    from kernels.photo_trim import tip_keep

    info = {"trimmed_strands": 0, "trimmed_points": 0, "dropped_strands": 0}
    if strands.num_strands == 0:
        return strands, info
    skin = ~np.asarray(inputs.mask_256, bool)
    keep = tip_keep(strands.points, strands.offsets, skin, inputs.bust_depth_256, HairGrid.default(),
                    device=device).cpu().numpy().astype(np.int64)
    counts = strands.counts.astype(np.int64)
    cut = keep < counts
    if not cut.any():
        return strands, info
    new = keep + cut  # a cut strand gets its end point near the mask's edge
    alive = new >= MIN_POINTS
    start = strands.offsets[:-1]
    # gather: the kept points of every surviving strand, then its end point
    rows = np.flatnonzero(alive)
    n_keep = keep[rows]
    idx = np.repeat(start[rows] - np.cumsum(np.r_[0, n_keep[:-1]]), n_keep) + np.arange(n_keep.sum())
    kept = strands.points[idx]
    out_counts = new[rows]
    pts = np.empty((int(out_counts.sum()), 3), np.float32)
    out_off = np.r_[0, np.cumsum(out_counts)].astype(np.int64)
    # kept points go first in each strand, the end point (if cut) last
    dst = np.repeat(out_off[:-1] - np.cumsum(np.r_[0, n_keep[:-1]]), n_keep) + np.arange(n_keep.sum())
    pts[dst] = kept
    c = cut[rows]
    if c.any():
        last = start[rows[c]] + keep[rows[c]] - 1
        pts[out_off[1:][c] - 1] = 0.5 * (strands.points[last] + strands.points[last + 1])
    info["trimmed_strands"] = int(cut.sum())
    info["trimmed_points"] = int((counts - keep)[cut].sum())
    info["dropped_strands"] = int((~alive).sum())
    return Strands(pts, out_off), info
