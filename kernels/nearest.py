"""Nearest-neighbour distances between point sets (Warp HashGrid): the kernel behind the
strand Chamfer distance.

For every query point ``q`` the distance to the closest reference point, exactly:

1. build a hash grid over the reference points with cell size ``r`` (start: ``radius``);
2. one thread per query point visits the cells within ``r`` and keeps the smallest
   distance ``<= r`` (or marks the point unresolved when none lies within ``r``);
3. unresolved points are queried again with ``r`` twice as large while ``r`` stays below
   ``max_radius`` (a point farther than ``r`` from every reference point cannot have its
   nearest neighbour inside the ball, so the answer of a resolved point is exact);
4. the few points farther than ``max_radius`` from every reference point go to a k-d tree
   on the host (``scipy.spatial.cKDTree``, exact): a ball that large holds a large part of
   a dense strand set, which makes the hash-grid walk quadratic.
"""
from __future__ import annotations

import torch
import warp as wp

from .interop import as_tensor, to_warp, warp_device


@wp.kernel
def _nearest_kernel(grid: wp.uint64, query: wp.array(dtype=wp.vec3), index: wp.array(dtype=wp.int32),
                    ref: wp.array(dtype=wp.vec3), radius: float, dist: wp.array(dtype=float)):
    k = wp.tid()
    i = index[k]
    q = query[i]
    best = radius * radius
    found = int(0)
    it = wp.hash_grid_query(grid, q, radius)
    j = int(0)
    while wp.hash_grid_query_next(it, j):
        d = ref[j] - q
        d2 = wp.dot(d, d)
        if d2 <= best:
            best = d2
            found = 1
    if found == 1:
        dist[i] = wp.sqrt(best)
    else:
        dist[i] = -1.0


#: largest hash-grid search radius (metres); farther points go to the k-d tree
MAX_RADIUS = 0.016


def nearest_distances(query, ref, radius: float = 0.002, max_radius: float = MAX_RADIUS) -> torch.Tensor:
    """(N,) float32 tensor: distance (metres, or the points' unit) from each query point to
    its nearest reference point; ``inf`` for every point when ``ref`` is empty.

    Args:
        query: (N, 3) float32 points (numpy or torch; the result is on the query's device).
        ref: (M, 3) float32 points.
        radius: first search radius (> 0); the typical answer, e.g. the sampling step.
        max_radius: largest hash-grid radius (step 4 above takes the rest).
    """
    if not radius > 0:
        raise ValueError(f"radius must be > 0, got {radius}")
    dev = query.device if isinstance(query, torch.Tensor) else torch.device("cpu")
    q = as_tensor(query, dev).reshape(-1, 3)
    r = as_tensor(ref, dev).reshape(-1, 3)
    out = torch.full((q.shape[0],), float("inf"), dtype=torch.float32, device=dev)
    if q.shape[0] == 0 or r.shape[0] == 0:
        return out
    if not (bool(torch.isfinite(q).all()) and bool(torch.isfinite(r).all())):
        raise ValueError("points contain NaN or inf")
    wdev = warp_device(dev)
    ref_w, q_w = to_warp(r, wp.vec3), to_warp(q, wp.vec3)
    pending = torch.arange(q.shape[0], dtype=torch.int32, device=dev)
    rad = float(radius)
    while pending.numel() and rad <= max(float(max_radius), float(radius)):
        grid = wp.HashGrid(128, 128, 128, device=wdev)
        grid.build(ref_w, rad)
        wp.launch(_nearest_kernel, dim=pending.numel(), device=wdev,
                  inputs=[grid.id, q_w, to_warp(pending.contiguous()), ref_w, rad], outputs=[to_warp(out)])
        pending = pending[out[pending.long()] < 0]
        rad *= 2.0
    if pending.numel():
        from scipy.spatial import cKDTree

        idx = pending.long()
        d, _ = cKDTree(r.cpu().numpy()).query(q[idx].cpu().numpy(), k=1, workers=-1)
        out[idx] = torch.as_tensor(d, dtype=torch.float32, device=dev)
    return out
