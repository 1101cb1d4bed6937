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

Cost: an iteration evaluates only the empty 26-neighbours of the voxels whose state
changed (the first: of every occupied voxel, since a voxel without an occupied
neighbour cannot fill; a later one: of the previous iteration's fills, since no other
voxel's neighbourhood changed), never the whole grid. Fills are collected as a list
(voxel, value) and applied after the iteration's evaluation, which keeps the Jacobi
order and makes the result independent of the (atomic, unordered) list order.
"""
from __future__ import annotations

import numpy as np
import torch
import warp as wp

from .interop import as_tensor, to_warp, warp_device

wp.set_module_options({"enable_backward": False})


@wp.func
def _fill_value(ori: wp.array3d(dtype=wp.vec3), occ: wp.array3d(dtype=wp.uint8), z: int, y: int, x: int,
                min_neighbors: int):
    """(fills, orientation) of the empty voxel (z, y, x) under the rule of the module
    docstring, reading the current fields only."""
    D = occ.shape[0]
    H = occ.shape[1]
    W = occ.shape[2]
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
            if occ[zz, yy, xx] != wp.uint8(0):
                n += 1
                w = (1.0 - 0.5 * float(wp.abs(dx))) * (1.0 - 0.5 * float(wp.abs(dy))) \
                    * (1.0 - 0.5 * float(wp.abs(dz)))
                acc = acc + w * ori[zz, yy, xx]
    ok = False
    out = wp.vec3(0.0, 0.0, 0.0)
    if n >= min_neighbors:
        L = wp.length(acc)
        if L > 1.0e-6:
            ok = True
            out = acc / L
    return ok, out


@wp.func
def _unflatten(c: int, H: int, W: int):
    """(z, y, x) of the flat index ``c = (z * H + y) * W + x``."""
    return c // (W * H), (c // W) % H, c % W


@wp.kernel
def _fill_eval_kernel(ori: wp.array3d(dtype=wp.vec3), occ: wp.array3d(dtype=wp.uint8), min_neighbors: int,
                      cand: wp.array(dtype=wp.int32),
                      count: wp.array(dtype=wp.int32), index: wp.array(dtype=wp.int32),
                      value: wp.array(dtype=wp.vec3)):
    """Later iterations: only the candidates (empty neighbours of the voxels filled last)."""
    i = wp.tid()
    c = cand[i]
    z, y, x = _unflatten(c, occ.shape[1], occ.shape[2])
    ok, v = _fill_value(ori, occ, z, y, x, min_neighbors)
    if ok:
        slot = wp.atomic_add(count, 0, 1)
        index[slot] = c
        value[slot] = v


@wp.kernel
def _fill_apply_kernel(index: wp.array(dtype=wp.int32), value: wp.array(dtype=wp.vec3),
                       ori: wp.array3d(dtype=wp.vec3), occ: wp.array3d(dtype=wp.uint8)):
    i = wp.tid()
    c = index[i]
    z, y, x = _unflatten(c, occ.shape[1], occ.shape[2])
    ori[z, y, x] = value[i]
    occ[z, y, x] = wp.uint8(1)


@wp.kernel
def _fill_candidates_kernel(index: wp.array(dtype=wp.int32), occ: wp.array3d(dtype=wp.uint8), stamp: int,
                            mark: wp.array3d(dtype=wp.int32), count: wp.array(dtype=wp.int32),
                            cand: wp.array(dtype=wp.int32)):
    """Empty 26-neighbours of the voxels just filled, each listed once (``mark`` holds the
    iteration stamp of the last listing)."""
    i = wp.tid()
    c = index[i]
    D = occ.shape[0]
    H = occ.shape[1]
    W = occ.shape[2]
    z, y, x = _unflatten(c, H, W)
    for k in range(27):
        xx = x + k % 3 - 1
        yy = y + (k // 3) % 3 - 1
        zz = z + k // 9 - 1
        if k != 13 and xx >= 0 and xx < W and yy >= 0 and yy < H and zz >= 0 and zz < D:
            if occ[zz, yy, xx] == wp.uint8(0):
                if wp.atomic_exch(mark, zz, yy, xx, stamp) != stamp:
                    slot = wp.atomic_add(count, 0, 1)
                    cand[slot] = (zz * H + yy) * W + xx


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
    D, H, W = a_occ.shape
    V = D * H * W
    if V >= 2 ** 31:
        raise ValueError(f"fill_holes: grid of {V} voxels is too large (int32 indices)")
    w_ori, w_occ = to_warp(a_ori, wp.vec3), to_warp(a_occ, wp.uint8)
    count = torch.zeros(1, dtype=torch.int32, device=dev)
    w_count = to_warp(count)
    mark = torch.zeros((D, H, W), dtype=torch.int32, device=dev)
    # the voxels whose neighbourhood changed: first every occupied voxel, then the fills
    changed = torch.nonzero(a_occ.reshape(-1)).reshape(-1).to(torch.int32)
    n_changed = changed.numel()
    iters = 0
    for it in range(int(max_iters)):
        if n_changed == 0:
            break
        count.zero_()
        cand = torch.empty(min(26 * n_changed, V), dtype=torch.int32, device=dev)
        wp.launch(_fill_candidates_kernel, dim=n_changed, inputs=[to_warp(changed[:n_changed]), w_occ, it + 1],
                  outputs=[to_warp(mark), w_count, to_warp(cand)], device=wdev)
        n_cand = int(count[0])
        if n_cand == 0:
            break
        count.zero_()
        index = torch.empty(n_cand, dtype=torch.int32, device=dev)
        value = torch.empty((n_cand, 3), dtype=torch.float32, device=dev)
        wp.launch(_fill_eval_kernel, dim=n_cand,
                  inputs=[w_ori, w_occ, int(min_neighbors), to_warp(cand[:n_cand])],
                  outputs=[w_count, to_warp(index), to_warp(value, wp.vec3)], device=wdev)
        n_changed = int(count[0])
        if n_changed == 0:
            break
        # Jacobi: every value of this iteration was computed from the previous fields
        wp.launch(_fill_apply_kernel, dim=n_changed,
                  inputs=[to_warp(index[:n_changed]), to_warp(value[:n_changed], wp.vec3)],
                  outputs=[w_ori, w_occ], device=wdev)
        changed = index
        iters += 1
    return (a_ori, a_occ, iters) if return_iterations else (a_ori, a_occ)
