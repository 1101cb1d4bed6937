"""Hole filling of voxelized hair fields (Warp).

"Inside the hair volume" is defined locally: an empty voxel is *fillable* when at least
``min_neighbors`` of its 26 neighbours (3x3x3 window, voxels outside the array count as
empty) are occupied. The default 14 is more than half the window, so a voxel next to a
flat hair surface (9 occupied neighbours) or a convex one (fewer) is never filled and the
volume cannot grow outward; isolated gaps (26), one-voxel tunnels (24) and one-voxel
slabs (18) are filled, and larger cavities are closed from their corners and edges inward
over the iterations (a cavity corner has 19 occupied neighbours).

A fillable voxel gets the trilinear-hat weighted mean of its occupied neighbours'
orientations, ``w = prod_axis (1 - |d_axis| / 2)`` (faces 1/2, edges 1/4, corners 1/8),
renormalised; if that mean vanishes (opposing directions cancel) the voxel stays empty.
Each iteration reads the previous iteration's fields only (Jacobi, order independent),
and iterations stop when an iteration fills nothing or after ``max_iters``.
"""
from __future__ import annotations

from typing import Tuple

import numpy as np
import torch
import warp as wp

from .interop import as_tensor, to_warp, warp_device

wp.set_module_options({"enable_backward": False})


@wp.kernel
def _fill_step_kernel(ori_in: wp.array3d(dtype=wp.vec3), occ_in: wp.array3d(dtype=wp.uint8),
                      min_neighbors: int,
                      ori_out: wp.array3d(dtype=wp.vec3), occ_out: wp.array3d(dtype=wp.uint8),
                      filled: wp.array(dtype=wp.int32)):
    z, y, x = wp.tid()
    D = occ_in.shape[0]
    H = occ_in.shape[1]
    W = occ_in.shape[2]
    o = occ_in[z, y, x]
    ori_out[z, y, x] = ori_in[z, y, x]
    occ_out[z, y, x] = o
    if o != wp.uint8(0):
        return
    n = int(0)
    acc = wp.vec3(0.0, 0.0, 0.0)
    for k in range(27):
        dx = k % 3 - 1
        dy = (k // 3) % 3 - 1
        dz = k // 9 - 1
        xx = x + dx
        yy = y + dy
        zz = z + dz
        if k != 13 and xx >= 0 and xx < W and yy >= 0 and yy < H and zz >= 0 and zz < D:
            if occ_in[zz, yy, xx] != wp.uint8(0):
                n += 1
                w = (1.0 - 0.5 * float(wp.abs(dx))) * (1.0 - 0.5 * float(wp.abs(dy))) \
                    * (1.0 - 0.5 * float(wp.abs(dz)))
                acc = acc + w * ori_in[zz, yy, xx]
    if n >= min_neighbors:
        L = wp.length(acc)
        if L > 1.0e-6:
            ori_out[z, y, x] = acc / L
            occ_out[z, y, x] = wp.uint8(1)
            wp.atomic_add(filled, 0, 1)


def fill_holes(orientation, occupancy, max_iters: int = 16, min_neighbors: int = 14,
               return_iterations: bool = False):
    """Fill holes inside the hair volume (see the module docstring for the rule).

    Args:
        orientation: (D,H,W,3) float32 world-frame unit vectors (tensor or numpy).
        occupancy: (D,H,W) occupancy (uint8/bool/float; nonzero = occupied).
        max_iters: bound on fill iterations (>= 0).
        min_neighbors: occupied voxels (of 26) needed to fill an empty voxel, 1..26.
    Returns:
        ``(orientation (D,H,W,3) float32, occupancy (D,H,W) uint8)`` new tensors on the
        input device (plus the number of iterations that filled something when
        ``return_iterations``).
    """
    ori = orientation if isinstance(orientation, torch.Tensor) else torch.as_tensor(np.asarray(orientation))
    occ = occupancy if isinstance(occupancy, torch.Tensor) else torch.as_tensor(np.asarray(occupancy))
    if ori.dim() != 4 or ori.shape[-1] != 3:
        raise ValueError(f"orientation must be (D,H,W,3), got {tuple(ori.shape)}")
    if tuple(occ.shape) != tuple(ori.shape[:3]):
        raise ValueError(f"occupancy must be {tuple(ori.shape[:3])}, got {tuple(occ.shape)}")
    if not 1 <= int(min_neighbors) <= 26:
        raise ValueError(f"min_neighbors must be in 1..26, got {min_neighbors}")
    if int(max_iters) < 0:
        raise ValueError(f"max_iters must be >= 0, got {max_iters}")
    dev = ori.device
    wdev = warp_device(dev)
    a_ori = as_tensor(ori, device=dev, dtype=torch.float32).clone()
    a_occ = (occ.to(dev) != 0).to(torch.uint8).contiguous()
    b_ori = torch.empty_like(a_ori)
    b_occ = torch.empty_like(a_occ)
    filled = torch.zeros(1, dtype=torch.int32, device=dev)
    iters = 0
    for _ in range(int(max_iters)):
        filled.zero_()
        wp.launch(_fill_step_kernel, dim=tuple(a_occ.shape),
                  inputs=[to_warp(a_ori, wp.vec3), to_warp(a_occ, wp.uint8), int(min_neighbors)],
                  outputs=[to_warp(b_ori, wp.vec3), to_warp(b_occ, wp.uint8), to_warp(filled)],
                  device=wdev)
        a_ori, b_ori = b_ori, a_ori
        a_occ, b_occ = b_occ, a_occ
        if int(filled[0]) == 0:
            break
        iters += 1
    return (a_ori, a_occ, iters) if return_iterations else (a_ori, a_occ)
