"""Root placement helpers (Warp): which surface points the hair volume covers, and
blue-noise (farthest-point) subsets of candidate points.

- :func:`covered_roots`: one thread per candidate root; marches from the root along its
  outward normal in steps of half a voxel up to ``max_distance`` metres and reports
  whether any step lands in an occupied voxel (nearest-voxel test).
- :func:`farthest_point_sampling`: greedy farthest-point subset (the first chosen point
  is ``start``; each next one is the candidate farthest from the chosen set, first
  maximum wins ties). One Warp thread on the CPU: ``O(n * M)`` work, ~1 s for 10,000 of
  40,000 candidates.
"""
from __future__ import annotations

import numpy as np
import torch
import warp as wp

from .field import check_field, check_points, grid_args, nearest_u8, world_to_voxel
from .grid import HairGrid
from .interop import init, to_warp, torch_stream_scope, warp_device

wp.set_module_options({"enable_backward": False})


@wp.kernel
def _covered_kernel(occ: wp.array3d(dtype=wp.uint8), roots: wp.array(dtype=wp.vec3),
                    normals: wp.array(dtype=wp.vec3), h: float, n_steps: int,
                    origin: wp.vec3, inv_s: float, D: int, H: int, W: int, out: wp.array(dtype=wp.uint8)):
    i = wp.tid()
    p = roots[i]
    nrm = normals[i]
    hit = wp.uint8(0)
    for k in range(n_steps + 1):
        q = p + (float(k) * h) * nrm
        if nearest_u8(occ, world_to_voxel(q, origin, inv_s, H, D), D, H, W) != 0:
            hit = wp.uint8(1)
            break
    out[i] = hit


def covered_roots(occupancy, roots, normals, grid: HairGrid, max_distance: float) -> torch.Tensor:
    """(K,) bool on the occupancy's device: True where an occupied voxel lies within
    ``max_distance`` metres of root k along its normal. ``occupancy`` (D,H,W) of
    ``grid.shape``; ``roots``/``normals`` (K,3) world."""
    occ = check_field(occupancy, grid, "occupancy")
    if occ.dim() != 3:
        raise ValueError(f"occupancy must be (D,H,W), got {tuple(occ.shape)}")
    dev = occ.device
    occ = (occ != 0).to(torch.uint8).contiguous()
    r = check_points(roots, dev, "roots")
    n = check_points(normals, dev, "normals")
    if n.shape != r.shape:
        raise ValueError(f"normals must match roots {tuple(r.shape)}, got {tuple(n.shape)}")
    if not (np.isfinite(max_distance) and max_distance >= 0):
        raise ValueError(f"max_distance must be a finite number >= 0, got {max_distance}")
    h = 0.5 * grid.voxel_size
    steps = int(np.ceil(max_distance / h))
    out = torch.zeros(r.shape[0], dtype=torch.uint8, device=dev)
    if r.shape[0]:
        origin, inv_s, D, H, W = grid_args(grid)
        with torch_stream_scope(dev):
            wp.launch(_covered_kernel, dim=r.shape[0],
                      inputs=[to_warp(occ, wp.uint8), to_warp(r, wp.vec3), to_warp(n, wp.vec3), float(h), steps,
                              origin, inv_s, D, H, W],
                      outputs=[to_warp(out, wp.uint8)], device=warp_device(dev))
    return out != 0


@wp.kernel
def _fps_kernel(x: wp.array(dtype=wp.vec3), dist: wp.array(dtype=float), n: int, start: int,
                idx: wp.array(dtype=wp.int32)):
    m = x.shape[0]
    j = start
    for i in range(n):
        idx[i] = j
        c = x[j]
        best = float(-1.0)
        bj = int(0)
        for k in range(m):
            d = wp.length_sq(x[k] - c)
            if d < dist[k]:
                dist[k] = d
            if dist[k] > best:
                best = dist[k]
                bj = k
        j = bj


def farthest_point_sampling(points, n: int, start: int = 0) -> np.ndarray:
    """Indices (n,) int64 of a greedy farthest-point subset of ``points`` (M,3) (numpy or
    torch; computed on the CPU), starting from index ``start``."""
    init()
    x = points.detach().cpu().numpy() if isinstance(points, torch.Tensor) else np.asarray(points)
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"points must be (M, 3), got {x.shape}")
    m = len(x)
    if not 0 <= int(n) <= m:
        raise ValueError(f"cannot choose {n} of {m} points")
    if n == 0:
        return np.zeros(0, np.int64)
    if not 0 <= int(start) < m:
        raise ValueError(f"start index {start} outside [0, {m})")
    xa = wp.array(np.ascontiguousarray(x, np.float32), dtype=wp.vec3, device="cpu")
    dist = wp.array(np.full(m, np.inf, np.float32), dtype=float, device="cpu")
    idx = wp.zeros(int(n), dtype=wp.int32, device="cpu")
    wp.launch(_fps_kernel, dim=1, inputs=[xa, dist, int(n), int(start)], outputs=[idx], device="cpu")
    return idx.numpy().astype(np.int64)
