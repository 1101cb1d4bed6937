"""Training query points with Gaussian decay around strands, and random occupied seeds (Warp).

Point ``i`` of a sample set uses its own RNG stream ``wp.rand_init(seed, i)``, so a seed
reproduces the set exactly on CPU (and on CUDA up to float rounding).

- Near points (the first ``n_near``): a uniformly chosen strand vertex plus an isotropic
  offset ``N(0, sigma^2 I)`` (sigma in metres), so the density decays like a Gaussian of
  the distance to the strands (DeepSDF-style). Near points that fall outside the grid box
  are kept; their ground truth is zero.
- Uniform points (the last ``n_uniform``): uniform in the grid's world box.
- Ground truth: occupancy and orientation of the voxel containing each point (nearest
  voxel, zero outside the grid), read from the given fields or from a fresh
  :func:`kernels.voxelize.voxelize` of the strands.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch
import warp as wp

from .field import check_field, grid_args, inside_index, voxel_to_world, world_to_voxel
from .grid import HairGrid
from .interop import to_warp, warp_device
from .voxelize import strand_tensors, voxelize

wp.set_module_options({"enable_backward": False})


class SampledPoints(NamedTuple):
    points: torch.Tensor  # (N,3) float32 world metres
    occupancy: torch.Tensor  # (N,) uint8
    orientation: torch.Tensor  # (N,3) float32 world-frame unit vectors (zero where empty)


@wp.kernel
def _sample_kernel(strand_pts: wp.array(dtype=wp.vec3), n_near: int, sigma: float, seed: int,
                   lo: wp.vec3, ext: wp.vec3,
                   occ: wp.array3d(dtype=wp.uint8), ori: wp.array3d(dtype=wp.vec3),
                   origin: wp.vec3, inv_s: float, D: int, H: int, W: int,
                   out_p: wp.array(dtype=wp.vec3), out_occ: wp.array(dtype=wp.uint8),
                   out_ori: wp.array(dtype=wp.vec3)):
    tid = wp.tid()
    state = wp.rand_init(seed, tid)
    q = wp.vec3(0.0, 0.0, 0.0)
    if tid < n_near:
        k = wp.randi(state, 0, strand_pts.shape[0])
        g = wp.vec3(wp.randn(state), wp.randn(state), wp.randn(state))
        q = strand_pts[k] + sigma * g
    else:
        u = wp.vec3(wp.randf(state), wp.randf(state), wp.randf(state))
        q = lo + wp.cw_mul(ext, u)
    out_p[tid] = q
    v = world_to_voxel(q, origin, inv_s, H, D)
    ix = int(wp.floor(v[0]))
    iy = int(wp.floor(v[1]))
    iz = int(wp.floor(v[2]))
    o = wp.uint8(0)
    d = wp.vec3(0.0, 0.0, 0.0)
    if inside_index(ix, iy, iz, D, H, W):
        o = occ[iz, iy, ix]
        d = ori[iz, iy, ix]
    out_occ[tid] = o
    out_ori[tid] = d


@wp.kernel
def _seed_kernel(cells: wp.array(dtype=wp.int64), seed: int,
                 origin: wp.vec3, s: float, D: int, H: int, W: int,
                 out: wp.array(dtype=wp.vec3)):
    tid = wp.tid()
    state = wp.rand_init(seed, tid)
    c = cells[wp.randi(state, 0, cells.shape[0])]
    ix = int(c % wp.int64(W))
    iy = int((c // wp.int64(W)) % wp.int64(H))
    iz = int(c // wp.int64(W * H))
    v = wp.vec3(float(ix) + wp.randf(state), float(iy) + wp.randf(state), float(iz) + wp.randf(state))
    out[tid] = voxel_to_world(v, origin, s, H, D)


def _check_count(n, name):
    n = int(n)
    if n < 0 or n > 2**31 - 1:
        raise ValueError(f"{name} must be in [0, 2^31), got {n}")
    return n


def sample_points(strands, grid: HairGrid, n_near: int, n_uniform: int, sigma: float, seed: int,
                  orientation=None, occupancy=None, device=None) -> SampledPoints:
    """Query points ``(n_near + n_uniform, 3)`` with ground truth (see module docstring).

    ``strands``: :class:`Strands` or ``(points, offsets)`` tensors; ``sigma`` metres;
    ``orientation`` (D,H,W,3) / ``occupancy`` (D,H,W) optional GT fields (both or
    neither). Runs on ``device`` (default: the strands' device)."""
    n_near = _check_count(n_near, "n_near")
    n_uniform = _check_count(n_uniform, "n_uniform")
    if not (np.isfinite(sigma) and sigma >= 0):
        raise ValueError(f"sigma must be a finite number >= 0 (metres), got {sigma}")
    pts, off = strand_tensors(strands, device)
    dev = pts.device
    if n_near and pts.shape[0] == 0:
        raise ValueError("n_near > 0 needs at least one strand point")
    if (orientation is None) != (occupancy is None):
        raise ValueError("give both orientation and occupancy, or neither")
    if orientation is None:
        vf = voxelize((pts, off), grid)
        orientation, occupancy = vf.orientation, vf.occupancy
    ori = check_field(orientation, grid, "orientation")
    occ = check_field(occupancy, grid, "occupancy")
    if ori.dim() != 4 or ori.shape[3] != 3 or occ.dim() != 3:
        raise ValueError("orientation must be (D,H,W,3) and occupancy (D,H,W)")
    ori = ori.to(dev, torch.float32).contiguous()
    occ = (occ.to(dev) != 0).to(torch.uint8).contiguous()
    N = n_near + n_uniform
    out_p = torch.empty((N, 3), dtype=torch.float32, device=dev)
    out_o = torch.empty((N,), dtype=torch.uint8, device=dev)
    out_d = torch.empty((N, 3), dtype=torch.float32, device=dev)
    if N:
        lo, hi = grid.bounds
        origin, inv_s, D, H, W = grid_args(grid)
        wp.launch(_sample_kernel, dim=N,
                  inputs=[to_warp(pts, wp.vec3), n_near, float(sigma), int(seed) & 0x7FFFFFFF,
                          wp.vec3(*map(float, lo)), wp.vec3(*map(float, hi - lo)),
                          to_warp(occ, wp.uint8), to_warp(ori, wp.vec3), origin, inv_s, D, H, W],
                  outputs=[to_warp(out_p, wp.vec3), to_warp(out_o, wp.uint8), to_warp(out_d, wp.vec3)],
                  device=warp_device(dev))
    return SampledPoints(out_p, out_o, out_d)


def random_occupied_seeds(occupancy, grid: HairGrid, n: int, seed: int) -> torch.Tensor:
    """``n`` world points (n,3) uniform inside uniformly chosen occupied voxels of
    ``occupancy`` (D,H,W), on the occupancy's device."""
    n = _check_count(n, "n")
    occ = check_field(occupancy, grid, "occupancy")
    if occ.dim() != 3:
        raise ValueError(f"occupancy must be (D,H,W), got {tuple(occ.shape)}")
    cells = torch.nonzero(occ.reshape(-1) != 0).reshape(-1).contiguous()
    out = torch.empty((n, 3), dtype=torch.float32, device=occ.device)
    if n == 0:
        return out
    if cells.numel() == 0:
        raise ValueError("occupancy has no occupied voxel to seed from")
    o = grid.origin
    D, H, W = grid.shape
    wp.launch(_seed_kernel, dim=n,
              inputs=[to_warp(cells), int(seed) & 0x7FFFFFFF, wp.vec3(*map(float, o)),
                      float(grid.voxel_size), D, H, W],
              outputs=[to_warp(out, wp.vec3)], device=warp_device(occ.device))
    return out
