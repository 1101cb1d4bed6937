"""Strand tips cut where the photo shows no hair (Warp; one thread per strand).

Strands are CSR (``points (P, 3) float32`` world metres, ``offsets (S+1,) int64``, root
first). A point is *on skin* when the camera sees it (its image depth ``vz`` is at most
``depth[py, px] + tol``, the occluder's front depth at its pixel of the grid's image
frame, :mod:`kernels.grid`) and the pixel is not hair (``skin[py, px]`` is 1). Points outside
the frame are never on skin.

:func:`tip_keep` walks each strand back from its tip over the points on skin and returns how
many points stay: ``keep[s]`` is one past the last point not on skin (at least 1: the root
always stays). The caller rebuilds the strands (:func:`pipeline.fit.trim.trim_to_mask`).
:func:`on_skin` is the same rule per point (one thread each; the rooting's
:class:`pipeline.fit.roots.SkinRoots`).
"""
from __future__ import annotations

import numpy as np
import torch
import warp as wp

from .grid import HairGrid
from .interop import as_tensor, to_warp, warp_device

wp.set_module_options({"enable_backward": False})


@wp.func
def _on_skin(p: wp.vec3, scale: wp.vec3, shift: wp.vec3, skin: wp.array2d(dtype=wp.uint8),
             depth: wp.array2d(dtype=float), tol: float):
    q = wp.cw_mul(p, scale) + shift
    n = skin.shape[0]
    if q[0] < 0.0 or q[1] < 0.0 or q[0] >= float(n) or q[1] >= float(n):
        return False
    px = int(wp.floor(q[0]))
    py = int(wp.floor(q[1]))
    return skin[py, px] != wp.uint8(0) and q[2] <= depth[py, px] + tol


@wp.kernel
def _keep_kernel(points: wp.array(dtype=wp.vec3), offsets: wp.array(dtype=wp.int64),
                 scale: wp.vec3, shift: wp.vec3, skin: wp.array2d(dtype=wp.uint8),
                 depth: wp.array2d(dtype=float), tol: float, keep: wp.array(dtype=wp.int32)):
    s = wp.tid()
    a = int(offsets[s])
    k = int(offsets[s + 1]) - a
    while k > 1 and _on_skin(points[a + k - 1], scale, shift, skin, depth, tol):
        k -= 1
    keep[s] = k


@wp.kernel
def _point_kernel(points: wp.array(dtype=wp.vec3), scale: wp.vec3, shift: wp.vec3,
                  skin: wp.array2d(dtype=wp.uint8), depth: wp.array2d(dtype=float), tol: float,
                  out: wp.array(dtype=wp.uint8)):
    i = wp.tid()
    if _on_skin(points[i], scale, shift, skin, depth, tol):
        out[i] = wp.uint8(1)


def pixel_affine(grid: HairGrid, size: int):
    """``(scale, shift)`` (3,) float64 with ``world_to_pixel(p, size) = p * scale + shift``
    (the grid's image frame is an axis-aligned affine map of the world)."""
    o = np.asarray(grid.world_to_pixel(np.zeros((1, 3)), size), np.float64)[0]
    e = np.asarray(grid.world_to_pixel(np.eye(3), size), np.float64)
    return np.diag(e - o).copy(), o


def _maps(skin, depth, device):
    sk = as_tensor(np.asarray(skin, np.uint8) if not isinstance(skin, torch.Tensor) else skin.to(torch.uint8),
                   device=device, dtype=torch.uint8).contiguous()
    dp = as_tensor(depth, device=device, dtype=torch.float32).contiguous()
    n = sk.shape[0]
    if sk.ndim != 2 or sk.shape != (n, n) or tuple(dp.shape) != (n, n):
        raise ValueError(f"skin and depth must be the same (N, N), got {tuple(sk.shape)} and {tuple(dp.shape)}")
    return sk, dp


def _points(points, device) -> torch.Tensor:
    pts = as_tensor(points, device=device, dtype=torch.float32).contiguous()
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must be (P, 3), got {tuple(pts.shape)}")
    return pts


def on_skin(points, skin, depth, grid: HairGrid = HairGrid.default(), tol: float = 0.0,
            device=None) -> torch.Tensor:
    """(P,) bool: each point on skin (module docstring); arguments as :func:`tip_keep`."""
    if device is None:
        device = points.device if isinstance(points, torch.Tensor) else "cpu"
    dev = warp_device(device)
    pts = _points(points, device)
    sk, dp = _maps(skin, depth, device)
    scale, shift = pixel_affine(grid, sk.shape[0])
    out = torch.zeros(pts.shape[0], dtype=torch.uint8, device=pts.device)
    if out.numel():
        wp.launch(_point_kernel, dim=out.numel(), device=dev,
                  inputs=[to_warp(pts, wp.vec3), wp.vec3(*scale.tolist()), wp.vec3(*shift.tolist()),
                          to_warp(sk, wp.uint8), to_warp(dp, wp.float32), float(tol), to_warp(out, wp.uint8)])
    return out.bool()


def tip_keep(points, offsets, skin, depth, grid: HairGrid = HairGrid.default(), tol: float = 0.0,
             device=None) -> torch.Tensor:
    """(S,) int32 points each strand keeps (module docstring).

    Args:
        points: (P, 3) world points; offsets: (S+1,) CSR offsets (numpy or torch).
        skin: (N, N) bool/uint8, 1 where the photo shows no hair (the grid's image frame).
        depth: (N, N) float occluder front depth ``vz`` (voxel units of ``grid``), large where
            nothing occludes.
        tol: voxels behind ``depth`` a point still counts as seen.
    """
    if device is None:
        device = points.device if isinstance(points, torch.Tensor) else "cpu"
    dev = warp_device(device)
    pts = _points(points, device)
    off = as_tensor(offsets, device=device, dtype=torch.int64).contiguous()
    if off.ndim != 1 or off.numel() < 1 or int(off[0]) != 0 or int(off[-1]) != pts.shape[0]:
        raise ValueError("offsets must be (S+1,) with offsets[0]=0 and offsets[-1]=P")
    sk, dp = _maps(skin, depth, device)
    scale, shift = pixel_affine(grid, sk.shape[0])
    keep = torch.zeros(off.numel() - 1, dtype=torch.int32, device=pts.device)
    if keep.numel():
        wp.launch(_keep_kernel, dim=keep.numel(), device=dev,
                  inputs=[to_warp(pts, wp.vec3), to_warp(off, wp.int64), wp.vec3(*scale.tolist()),
                          wp.vec3(*shift.tolist()), to_warp(sk, wp.uint8), to_warp(dp, wp.float32), float(tol),
                          to_warp(keep, wp.int32)])
    return keep
