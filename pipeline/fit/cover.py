"""Coverage fit: branch strands into visible hair that no scalp strand reached.

Growth follows the field from the scalp, and the field of the network does not always lead
there: on real photos hair draped over a shoulder in front of the body is often a volume of
its own, while the strands from the scalp run down behind the shoulders (hidden from the
camera). After growth:

1. the strands' front silhouette (parts behind the bust hidden) is compared with the
   mask: hair columns that show volume but no strand are *uncovered*;
2. a seed on every ``stride``-th uncovered column (the front voxel of its visible hair) is
   traced upstream through the fitted field (:func:`kernels.trace.trace_strands`, whose
   backward end is the root end);
3. where that upstream end lies within :data:`CONNECT_VOXELS` of a grown strand, a branch is
   made: the grown strand from its root to its point nearest the end, a cubic Hermite
   bridge (the parent's tangent to the trace's) to the end, then a strand traced from the
   end with bust collisions (:func:`pipeline.groom.grow.grow_from_roots`, the tracer),
   which passes the uncovered hair again. Every branch is rooted where its parent is (on
   the scalp) and, like every grown point, outside the head (bridge points are pushed out
   of the body).

This runs for :data:`ROUNDS` rounds: seeds on every :data:`STRIDE`-th uncovered column first,
then on every uncovered column, and a later round's branches may join the branches of an
earlier one, so coverage spreads into draped hair from the strands that reach its edge
(on four long-hair photos, tracer, against the run's mask: silhouette IoU 0.80 -> 0.88,
0.20 -> 0.89, 0.37 -> 0.88 and 0.42 -> 0.82 from one round to three). At most
:data:`MAX_FRACTION` of the grown strand count is added over all rounds.
"""
from __future__ import annotations

from typing import Dict, Tuple

import numpy as np
import torch

from kernels.grid import HairGrid
from kernels.strands import Strands

#: branch strands at most, as a fraction of the grown strands
MAX_FRACTION = 0.2
#: voxels (x1 grid: 8 cm) between a traced upstream end and a grown strand for a branch
#: to join it; measured on real photos, the upstream ends of draped hair lie a median
#: 20 voxels from the nearest grown strand, so a branch joins its parent by a short
#: Hermite bridge
CONNECT_VOXELS = 14.0
#: one seed per this many uncovered columns along each axis (first round; later rounds: 1)
STRIDE = 2
#: cover rounds (module docstring)
ROUNDS = 3
#: shortest upstream trace (voxels) worth a branch
MIN_TRACE_VOXELS = 4.0
#: trace steps (half voxels) between the upstream end and the branch's joint
INSET_STEPS = 2


def covered_columns(strands: Strands, inputs, grid: HairGrid) -> np.ndarray:
    """(H, W) bool columns some strand shows in (its front silhouette, parts behind the
    bust hidden). The silhouette of a union of strands is the union of theirs."""
    from pipeline.metrics.image import strand_silhouette

    sil = strand_silhouette(strands, inputs.bust_depth_256, grid.at_scale(1))
    n = grid.W
    f = sil.shape[0] // n if sil.shape[0] >= n else 1
    return sil.reshape(n, f, n, f).any(axis=(1, 3)) if f > 1 else sil


def visible_front(occupancy: torch.Tensor, cols) -> np.ndarray:
    """(H, W) int front voxel of each column's visible hair (-1: none)."""
    from kernels.photo_fit import visible_span

    front, _ = visible_span(occupancy, torch.from_numpy(cols.zlim).to(occupancy.device))
    return front.cpu().numpy()


def cover_visible(strands: Strands, occupancy: torch.Tensor, orientation: torch.Tensor, inputs, cols,
                  grid: HairGrid, *, grow_occupancy: torch.Tensor, reach_m: float, device=None,
                  seed: int = 0) -> Tuple[Strands, Dict]:
    """``strands`` with branch strands appended (module docstring) and counts
    (``uncovered_columns`` before the first round, ``branch_seeds``, ``branches``).

    ``occupancy`` / ``orientation`` are the fitted fields, ``grow_occupancy`` the (dilated)
    occupancy growth used, ``reach_m`` the longest branch tail, as for
    :func:`pipeline.groom.grow.grow_from_roots`."""
    info = {"uncovered_columns": 0, "branch_seeds": 0, "branches": 0}
    if strands.num_strands == 0:
        return strands, info
    budget = int(MAX_FRACTION * strands.num_strands)
    front = visible_front(occupancy, cols)
    covered = covered_columns(strands, inputs, grid)
    out = strands
    for r in range(ROUNDS):
        if info["branches"] >= budget:
            break
        unc = cols.hair & (front >= 0) & ~covered
        if r == 0:
            info["uncovered_columns"] = int(unc.sum())
        n0 = out.num_strands
        out, ri = _cover_round(out, orientation, unc, front, grid, grow_occupancy=grow_occupancy,
                               reach_m=reach_m, device=device, seed=(seed, r), stride=STRIDE if r == 0 else 1,
                               cap=budget - info["branches"])
        info["branch_seeds"] += ri["branch_seeds"]
        info["branches"] += ri["branches"]
        if ri["branches"] == 0:
            break
        a = out.offsets[n0]  # only the new branches can cover more
        covered |= covered_columns(Strands(out.points[a:], out.offsets[n0:] - a), inputs, grid)
    return out, info


def _cover_round(strands: Strands, orientation, unc: np.ndarray, front: np.ndarray, grid: HairGrid, *,
                 grow_occupancy, reach_m: float, device, seed, stride: int, cap: int) -> Tuple[Strands, Dict]:
    """One round of :func:`cover_visible`: seeds on every ``stride``-th of the uncovered
    columns ``unc`` (at their ``front`` voxel), at most ``cap`` of them."""
    from scipy.spatial import cKDTree

    from kernels.trace import trace_strands
    from pipeline.data.bust import push_outside
    from pipeline.groom.grow import COLLISION_OFFSET_M, grow_from_roots

    info = {"branch_seeds": 0, "branches": 0}
    yy, xx = np.nonzero(unc & (np.arange(grid.H)[:, None] % stride == 0) & (np.arange(grid.W)[None] % stride == 0))
    if len(yy) > cap:
        pick = np.sort(np.random.default_rng(seed).choice(len(yy), cap, replace=False))
        yy, xx = yy[pick], xx[pick]
    info["branch_seeds"] = int(len(yy))
    if len(yy) == 0:
        return strands, info
    dev = orientation.device
    v = np.stack([xx + 0.5, yy + 0.5, front[yy, xx] + 0.5], axis=1)
    seeds = torch.from_numpy(grid.voxel_to_world(v).astype(np.float32)).to(dev)
    pts, offs, _ = trace_strands(orientation, grow_occupancy, seeds, grid, max_steps=400, return_tensors=True)
    pts, offs = pts.cpu().numpy(), offs.cpu().numpy()
    if len(offs) < 2:
        return strands, info
    # the branch joins the trace a voxel (two steps) inside its upstream end, where the
    # field is whole (at the end itself it fades into the empty voxels next to it)
    last = offs[1:] - 1
    start = pts[np.minimum(offs[:-1] + INSET_STEPS, last)]
    second = pts[np.minimum(offs[:-1] + INSET_STEPS + 1, last)]
    long_enough = (offs[1:] - offs[:-1]) * 0.5 >= MIN_TRACE_VOXELS
    r = CONNECT_VOXELS * grid.voxel_size
    # only the grown points near some upstream end can be its nearest within r
    lo, hi = start.min(0) - r, start.max(0) + r
    cand = np.flatnonzero(((strands.points >= lo) & (strands.points <= hi)).all(1))
    if len(cand) == 0:
        return strands, info
    dist, k = cKDTree(strands.points[cand]).query(start, distance_upper_bound=r)
    ok = np.isfinite(dist) & long_enough
    near = np.where(ok, cand[np.minimum(k, len(cand) - 1)], -1)
    if not ok.any():
        return strands, info
    roots = np.asarray(push_outside(start[ok], offset=COLLISION_OFFSET_M), np.float32)
    heads = second[ok] - start[ok]
    heads /= np.maximum(np.linalg.norm(heads, axis=1, keepdims=True), 1e-9)
    tails, entered = grow_from_roots(orientation, grow_occupancy, grid, roots, heads.astype(np.float32),
                                     grower="trace", reach_m=reach_m, device=device, max_gap=grid.voxel_size)
    parents = near[ok][entered]
    sid = strands.strand_ids()
    tangents = strands.tangents()
    bridges = [_bridge(strands.points[p], tangents[p], tails.points[tails.offsets[k]:tails.offsets[k + 1]],
                       0.5 * grid.voxel_size) for k, p in enumerate(parents)]
    if bridges:  # a bridge may cut a corner of the body: out, as every grown point
        flat = np.concatenate(bridges)
        if len(flat):
            flat = np.asarray(push_outside(flat, offset=COLLISION_OFFSET_M), np.float32)
        cuts = np.cumsum([0] + [len(b) for b in bridges])
        bridges = [flat[cuts[k]:cuts[k + 1]] for k in range(len(bridges))]
    pieces, counts = [strands.points], [strands.counts]
    for k, p in enumerate(parents):
        root = strands.offsets[sid[p]]
        piece = np.concatenate([strands.points[root:p + 1], bridges[k], tails.points[tails.offsets[k]:tails.offsets[k + 1]]])
        pieces.append(piece)
        counts.append(np.array([len(piece)], np.int64))
    info["branches"] = int(len(parents))
    c = np.concatenate(counts)
    return Strands(np.concatenate(pieces).astype(np.float32), np.concatenate([[0], np.cumsum(c)]).astype(np.int64)), info


def _bridge(p: np.ndarray, t: np.ndarray, tail: np.ndarray, step: float) -> np.ndarray:
    """Points of a cubic Hermite curve from ``p`` (tangent ``t``) to the first point of
    ``tail`` (tangent along its first segment), every ``step`` metres, both ends excluded."""
    q = tail[0].astype(np.float64)
    p = p.astype(np.float64)
    L = float(np.linalg.norm(q - p))
    n = int(L // step)
    if n < 1:
        return np.zeros((0, 3), np.float32)
    t0 = t / max(np.linalg.norm(t), 1e-9) * L
    t1 = (tail[1] - tail[0]) if len(tail) > 1 else (q - p)
    t1 = t1 / max(np.linalg.norm(t1), 1e-9) * L
    u = (np.arange(1, n + 1) / (n + 1))[:, None]
    h00, h10, h01, h11 = 2 * u**3 - 3 * u**2 + 1, u**3 - 2 * u**2 + u, -2 * u**3 + 3 * u**2, u**3 - u**2
    return (h00 * p + h10 * t0 + h01 * q + h11 * t1).astype(np.float32)
