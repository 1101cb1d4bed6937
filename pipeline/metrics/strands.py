"""Strand-against-strand metrics (DESIGN.md section 8).

- :func:`strand_fidelity`: strand precision / recall / F1. A point of one set matches the
  other set when a point of the other set lies within ``d`` metres and their tangents
  differ by less than ``a`` degrees (undirected by default). Both sets are resampled to a
  common arc-length step first so that point counts measure length, not sampling.
"""
from __future__ import annotations

from typing import Dict, Iterable, Optional, Tuple

import numpy as np
import torch

from kernels.match import match_points
from kernels.strands import Strands

#: (distance m, angle deg) thresholds of the paper's strand metrics.
STRAND_THRESHOLDS = ((0.002, 20.0), (0.003, 30.0), (0.004, 40.0))


def _points_and_tangents(strands: Strands, step: Optional[float]) -> Tuple[np.ndarray, np.ndarray]:
    s = strands.resample(step=step, smooth=False) if step else strands
    s = s.subset(s.counts >= 2)
    return s.points, s.tangents()


def strand_fidelity(pred: Strands, ref: Strands, thresholds: Iterable = STRAND_THRESHOLDS,
                    step: Optional[float] = 0.002, directed: bool = False,
                    device="cpu") -> Dict[str, Dict[str, float]]:
    """Precision (pred points matching ref), recall (ref points matching pred) and F1.

    Args:
        pred, ref: strand sets in the same frame (metres).
        thresholds: iterable of ``(distance_m, angle_deg)``.
        step: common resampling step in metres (None keeps the points as they are).
        directed: compare tangents with their sign.
    Returns:
        ``{"2mm_20deg": {"precision": p, "recall": r, "f1": f}, ...}``.
    """
    pp, pt = _points_and_tangents(pred, step)
    rp, rt = _points_and_tangents(ref, step)
    to = lambda a: torch.as_tensor(a, dtype=torch.float32, device=device)
    out = {}
    for d, a in thresholds:
        if len(pp) == 0 or len(rp) == 0:
            p = r = 0.0
        else:
            p = float(match_points(to(pp), to(pt), to(rp), to(rt), d, a, directed).float().mean())
            r = float(match_points(to(rp), to(rt), to(pp), to(pt), d, a, directed).float().mean())
        f = 2 * p * r / (p + r) if p + r > 0 else 0.0
        out[f"{d * 1000:g}mm_{a:g}deg"] = {"precision": p, "recall": r, "f1": f}
    return out
