"""Strand-against-strand metrics (docs/CONVENTIONS.md section 5; the strand part of HairBench-3D).

Both sets are first resampled at a common arc-length step (:class:`StrandSamples`: points
and unit tangents, metres) so that point counts measure length, not sampling.

- Matching (one code path, :func:`match_samples`): a point of one set *matches* the other
  set when a point of the other set lies within ``d`` metres and their tangents differ by
  less than ``a`` degrees, undirected by default (``|t . t'| >= cos a``), on the Warp
  HashGrid kernel :func:`kernels.match.match_points`.
- :func:`strand_fidelity`: precision / recall / F1 at the paper's three thresholds
  (2 mm 20 deg, 3 mm 30 deg, 4 mm 40 deg), 2 mm resampling.
- :func:`strand_f_score`: the HairBench-3D form, one threshold (default 4 mm, 40 deg),
  1 mm resampling, ``{"precision", "recall", "f"}``; an optional ``select`` restricts both
  sides to a region (the hidden-hair F of :mod:`pipeline.metrics.views`).
- :func:`strand_chamfer_mm`: symmetric Chamfer distance in millimetres, the mean of the
  two directed mean nearest-point distances over 1 mm samples
  (:func:`kernels.nearest.nearest_distances`).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Dict, Iterable, Optional, Tuple, Union

import numpy as np
import torch

from kernels.match import match_points
from kernels.nearest import nearest_distances
from kernels.strands import Strands

#: (distance m, angle deg) thresholds of the paper's strand metrics.
STRAND_THRESHOLDS = ((0.002, 20.0), (0.003, 30.0), (0.004, 40.0))
#: arc-length step of the HairBench-3D metrics (Chamfer, F-score), metres
BENCH_STEP_M = 0.001


@dataclass(frozen=True)
class StrandSamples:
    """Strands resampled at ``step`` metres: ``points`` (N, 3) float32 world metres and
    ``tangents`` (N, 3) float32 unit (root->tip); strands shorter than one step are dropped."""

    points: np.ndarray
    tangents: np.ndarray
    step: Optional[float]

    @classmethod
    def of(cls, strands: Union[Strands, "StrandSamples"], step: Optional[float]) -> "StrandSamples":
        """Resample ``strands`` (None keeps the points as they are); an existing
        :class:`StrandSamples` of the same step is returned unchanged."""
        if isinstance(strands, StrandSamples):
            if strands.step != step:
                raise ValueError(f"samples were taken at step {strands.step}, metric wants {step}")
            return strands
        s = strands.resample(step=step, smooth=False) if step else strands
        s = s.subset(s.counts >= 2)
        return cls(np.ascontiguousarray(s.points, np.float32), np.ascontiguousarray(s.tangents(), np.float32),
                   step)

    def __len__(self) -> int:
        return int(self.points.shape[0])


SetLike = Union[Strands, StrandSamples]


def _tensor(a: np.ndarray, device) -> torch.Tensor:
    return torch.as_tensor(a, dtype=torch.float32, device=device)


def match_samples(a: StrandSamples, b: StrandSamples, distance: float, angle_deg: float,
                  directed: bool = False, device="cpu") -> Tuple[np.ndarray, np.ndarray]:
    """(a_hit (Na,) bool, b_hit (Nb,) bool): which points of ``a`` match ``b`` and which
    points of ``b`` match ``a`` (distance in metres, angle in degrees)."""
    if len(a) == 0 or len(b) == 0:
        return np.zeros(len(a), bool), np.zeros(len(b), bool)
    ap, at, bp, bt = (_tensor(x, device) for x in (a.points, a.tangents, b.points, b.tangents))
    ah = match_points(ap, at, bp, bt, distance, angle_deg, directed).cpu().numpy().astype(bool)
    bh = match_points(bp, bt, ap, at, distance, angle_deg, directed).cpu().numpy().astype(bool)
    return ah, bh


def _prf(p: float, r: float) -> float:
    return 2 * p * r / (p + r) if p + r > 0 else 0.0


def strand_fidelity(pred: SetLike, ref: SetLike, thresholds: Iterable = STRAND_THRESHOLDS,
                    step: Optional[float] = 0.002, directed: bool = False,
                    device="cpu") -> Dict[str, Dict[str, float]]:
    """Precision (pred points matching ref), recall (ref points matching pred) and F1.

    Args:
        pred, ref: strand sets in the same frame (metres), or their :class:`StrandSamples`.
        thresholds: iterable of ``(distance_m, angle_deg)``.
        step: common resampling step in metres (None keeps the points as they are).
        directed: compare tangents with their sign.
    Returns:
        ``{"2mm_20deg": {"precision": p, "recall": r, "f1": f}, ...}``.
    """
    a, b = StrandSamples.of(pred, step), StrandSamples.of(ref, step)
    out = {}
    for d, ang in thresholds:
        ah, bh = match_samples(a, b, d, ang, directed, device)
        p = float(ah.mean()) if len(ah) else 0.0
        r = float(bh.mean()) if len(bh) else 0.0
        out[f"{d * 1000:g}mm_{ang:g}deg"] = {"precision": p, "recall": r, "f1": _prf(p, r)}
    return out


def strand_f_score(pred: SetLike, gt: SetLike, dist_m: float = 0.004, angle_deg: float = 40.0, *,
                   step: float = BENCH_STEP_M, select: Optional[Callable[[np.ndarray], np.ndarray]] = None,
                   device="cpu") -> Dict[str, float]:
    """HairBench-3D strand F-score at one threshold: ``{"precision", "recall", "f"}`` in [0, 1].

    Precision: the share of predicted points (1 mm samples) that match the ground truth;
    recall: the share of ground-truth points that match the prediction; ``f`` their
    harmonic mean. ``select(points (N,3)) -> (N,) bool`` restricts the points counted on
    both sides (matches are still searched in the whole other set); a side with no
    counted point scores 0, and ``counted_pred`` / ``counted_gt`` report the counts."""
    a, b = StrandSamples.of(pred, step), StrandSamples.of(gt, step)
    ah, bh = match_samples(a, b, dist_m, angle_deg, False, device)
    if select is not None:
        ah = ah[np.asarray(select(a.points), bool)]
        bh = bh[np.asarray(select(b.points), bool)]
    p = float(ah.mean()) if len(ah) else 0.0
    r = float(bh.mean()) if len(bh) else 0.0
    return {"precision": p, "recall": r, "f": _prf(p, r), "counted_pred": int(len(ah)), "counted_gt": int(len(bh))}


def strand_chamfer_mm(pred: SetLike, gt: SetLike, *, step: float = BENCH_STEP_M, parts: bool = False,
                      device="cpu") -> Union[float, Dict[str, float]]:
    """Symmetric Chamfer distance in millimetres between 1 mm samples of two strand sets:
    ``(mean_p min_g |p - g| + mean_g min_p |g - p|) / 2``. ``inf`` when a set is empty.
    With ``parts`` -> ``{"chamfer_mm", "pred_to_gt_mm", "gt_to_pred_mm"}``."""
    a, b = StrandSamples.of(pred, step), StrandSamples.of(gt, step)
    if len(a) == 0 or len(b) == 0:
        ab = ba = float("inf")
    else:
        pa, pb = _tensor(a.points, device), _tensor(b.points, device)
        ab = float(nearest_distances(pa, pb, radius=2 * step).double().mean()) * 1000.0
        ba = float(nearest_distances(pb, pa, radius=2 * step).double().mean()) * 1000.0
    c = 0.5 * (ab + ba)
    return {"chamfer_mm": c, "pred_to_gt_mm": ab, "gt_to_pred_mm": ba} if parts else c
