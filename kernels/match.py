"""Point-set matching with tangents (Warp HashGrid): the kernel behind strand precision,
recall and F1.

A query point ``q`` with unit tangent ``t_q`` *matches* a reference set when some
reference point ``r`` lies within distance ``d`` (metres) and the angle between the
tangents is below ``a`` degrees. Tangents are compared undirected by default
(``|t_q . t_r| >= cos a``), since growers may disagree on root/tip order; pass
``directed=True`` to require ``t_q . t_r >= cos a``.
"""
from __future__ import annotations

import math

import torch
import warp as wp

from .interop import as_tensor, to_warp, warp_device


@wp.kernel
def _match_kernel(grid: wp.uint64, query: wp.array(dtype=wp.vec3), query_t: wp.array(dtype=wp.vec3),
                  ref: wp.array(dtype=wp.vec3), ref_t: wp.array(dtype=wp.vec3), radius: float,
                  cos_a: float, directed: int, matched: wp.array(dtype=wp.uint8)):
    i = wp.tid()
    q = query[i]
    tq = query_t[i]
    r2 = radius * radius
    it = wp.hash_grid_query(grid, q, radius)
    j = int(0)
    hit = wp.uint8(0)
    while wp.hash_grid_query_next(it, j):
        d = ref[j] - q
        if wp.dot(d, d) <= r2:
            c = wp.dot(tq, ref_t[j])
            if directed == 0:
                c = wp.abs(c)
            if c >= cos_a:
                hit = wp.uint8(1)
                break
    matched[i] = hit


def match_points(query, query_tangents, ref, ref_tangents, distance: float, angle_deg: float,
                 directed: bool = False) -> torch.Tensor:
    """(N,) uint8 tensor: 1 where query point i matches the reference set.

    Args:
        query, query_tangents: (N, 3) float32 world points (m) and unit tangents.
        ref, ref_tangents: (M, 3) float32 reference points and unit tangents.
        distance: match radius in metres (> 0).
        angle_deg: maximum tangent angle in degrees, in [0, 180].
    """
    if not (distance > 0 and math.isfinite(distance)):
        raise ValueError(f"distance must be a positive number of metres, got {distance}")
    if not 0 <= angle_deg <= 180:
        raise ValueError(f"angle_deg must be in [0, 180], got {angle_deg}")
    dev = query.device if isinstance(query, torch.Tensor) else torch.device("cpu")
    q = as_tensor(query, dev).reshape(-1, 3)
    qt = as_tensor(query_tangents, dev).reshape(-1, 3)
    r = as_tensor(ref, dev).reshape(-1, 3)
    rt = as_tensor(ref_tangents, dev).reshape(-1, 3)
    if q.shape != qt.shape or r.shape != rt.shape:
        raise ValueError("points and tangents must have the same shape")
    out = torch.zeros(q.shape[0], dtype=torch.uint8, device=dev)
    if q.shape[0] == 0 or r.shape[0] == 0:
        return out
    wdev = warp_device(dev)
    ref_w = to_warp(r, wp.vec3)
    # cells of the match radius: a query only visits the 27 cells around it
    grid = wp.HashGrid(128, 128, 128, device=wdev)
    grid.build(ref_w, float(distance))
    wp.launch(_match_kernel, dim=q.shape[0], device=wdev,
              inputs=[grid.id, to_warp(q, wp.vec3), to_warp(qt, wp.vec3), ref_w, to_warp(rt, wp.vec3),
                      float(distance), float(math.cos(math.radians(angle_deg))), int(directed)],
              outputs=[to_warp(out)])
    return out
