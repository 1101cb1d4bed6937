"""Field lookups at world points: trilinear and nearest-voxel sampling (Warp).

Values live at voxel centres (voxel ``i`` has its centre at continuous coordinate
``i + 0.5``, see :mod:`kernels.grid`). Trilinear sampling is zero-padded outside the grid,
i.e. identical to ``F.grid_sample(field, grid.world_to_normalized(p), mode="bilinear",
align_corners=False, padding_mode="zeros")``. Nearest sampling reads the voxel that
contains the point (``floor`` of the voxel coordinate), zero outside the grid.

The ``wp.func`` helpers here (``world_to_voxel``, ``trilinear_vec3``, ``trilinear_u8``,
``nearest_u8``, ...) are shared by the other kernel modules; grid scalars are passed in
from :class:`kernels.grid.HairGrid` (:func:`grid_args`), never re-derived.
"""
from __future__ import annotations

from typing import Tuple

import numpy as np
import torch
import warp as wp

from .grid import HairGrid
from .interop import as_tensor, to_warp, warp_device

wp.set_module_options({"enable_backward": False})


# ----------------------------------------------------------------------------- helpers
def grid_args(grid: HairGrid) -> Tuple[wp.vec3, float, int, int, int]:
    """HairGrid -> kernel scalars ``(origin vec3, inv_voxel_size, D, H, W)``."""
    o = grid.origin
    return (wp.vec3(float(o[0]), float(o[1]), float(o[2])), float(1.0 / grid.voxel_size),
            int(grid.D), int(grid.H), int(grid.W))


@wp.func
def world_to_voxel(p: wp.vec3, origin: wp.vec3, inv_s: float, H: int, D: int):
    """World point (m) -> continuous voxel coordinates (vx, vy, vz) (HairGrid frame)."""
    return wp.vec3((p[0] - origin[0]) * inv_s,
                   (origin[1] - p[1]) * inv_s + float(H),
                   (origin[2] - p[2]) * inv_s + float(D))


@wp.func
def voxel_to_world(v: wp.vec3, origin: wp.vec3, s: float, H: int, D: int):
    """Continuous voxel coordinates -> world point (m)."""
    return wp.vec3(v[0] * s + origin[0],
                   origin[1] - (v[1] - float(H)) * s,
                   origin[2] - (v[2] - float(D)) * s)


@wp.func
def inside_index(ix: int, iy: int, iz: int, D: int, H: int, W: int):
    return ix >= 0 and ix < W and iy >= 0 and iy < H and iz >= 0 and iz < D


@wp.func
def trilinear_vec3(f: wp.array3d(dtype=wp.vec3), v: wp.vec3, D: int, H: int, W: int):
    """Trilinear sample of a (D,H,W) vec3 field at voxel coordinates v (zero padded)."""
    cx = v[0] - 0.5
    cy = v[1] - 0.5
    cz = v[2] - 0.5
    x0 = int(wp.floor(cx))
    y0 = int(wp.floor(cy))
    z0 = int(wp.floor(cz))
    fx = cx - float(x0)
    fy = cy - float(y0)
    fz = cz - float(z0)
    acc = wp.vec3(0.0, 0.0, 0.0)
    for k in range(8):
        dx = k & 1
        dy = (k >> 1) & 1
        dz = (k >> 2) & 1
        ix = x0 + dx
        iy = y0 + dy
        iz = z0 + dz
        if inside_index(ix, iy, iz, D, H, W):
            wx = wp.where(dx == 1, fx, 1.0 - fx)
            wy = wp.where(dy == 1, fy, 1.0 - fy)
            wz = wp.where(dz == 1, fz, 1.0 - fz)
            acc = acc + (wx * wy * wz) * f[iz, iy, ix]
    return acc


@wp.func
def trilinear_u8(f: wp.array3d(dtype=wp.uint8), v: wp.vec3, D: int, H: int, W: int):
    """Trilinear sample of a (D,H,W) uint8 (0/1) field at voxel coordinates v (zero padded)."""
    cx = v[0] - 0.5
    cy = v[1] - 0.5
    cz = v[2] - 0.5
    x0 = int(wp.floor(cx))
    y0 = int(wp.floor(cy))
    z0 = int(wp.floor(cz))
    fx = cx - float(x0)
    fy = cy - float(y0)
    fz = cz - float(z0)
    acc = float(0.0)
    for k in range(8):
        dx = k & 1
        dy = (k >> 1) & 1
        dz = (k >> 2) & 1
        ix = x0 + dx
        iy = y0 + dy
        iz = z0 + dz
        if inside_index(ix, iy, iz, D, H, W):
            wx = wp.where(dx == 1, fx, 1.0 - fx)
            wy = wp.where(dy == 1, fy, 1.0 - fy)
            wz = wp.where(dz == 1, fz, 1.0 - fz)
            acc = acc + (wx * wy * wz) * float(f[iz, iy, ix])
    return acc


@wp.func
def nearest_u8(f: wp.array3d(dtype=wp.uint8), v: wp.vec3, D: int, H: int, W: int):
    """Value of the voxel containing voxel coordinate v (0 outside the grid)."""
    ix = int(wp.floor(v[0]))
    iy = int(wp.floor(v[1]))
    iz = int(wp.floor(v[2]))
    out = int(0)
    if inside_index(ix, iy, iz, D, H, W):
        out = int(f[iz, iy, ix])
    return out


# ----------------------------------------------------------------------------- kernels
@wp.kernel
def _trilinear_kernel(field: wp.array4d(dtype=float), points: wp.array(dtype=wp.vec3),
                      origin: wp.vec3, inv_s: float, D: int, H: int, W: int,
                      out: wp.array2d(dtype=float)):
    tid = wp.tid()
    v = world_to_voxel(points[tid], origin, inv_s, H, D)
    cx = v[0] - 0.5
    cy = v[1] - 0.5
    cz = v[2] - 0.5
    x0 = int(wp.floor(cx))
    y0 = int(wp.floor(cy))
    z0 = int(wp.floor(cz))
    fx = cx - float(x0)
    fy = cy - float(y0)
    fz = cz - float(z0)
    C = out.shape[1]
    for c in range(C):
        out[tid, c] = 0.0
    for k in range(8):
        dx = k & 1
        dy = (k >> 1) & 1
        dz = (k >> 2) & 1
        ix = x0 + dx
        iy = y0 + dy
        iz = z0 + dz
        if inside_index(ix, iy, iz, D, H, W):
            w = wp.where(dx == 1, fx, 1.0 - fx) * wp.where(dy == 1, fy, 1.0 - fy) \
                * wp.where(dz == 1, fz, 1.0 - fz)
            for c in range(C):
                out[tid, c] = out[tid, c] + w * field[iz, iy, ix, c]


@wp.kernel
def _nearest_kernel(field: wp.array4d(dtype=float), points: wp.array(dtype=wp.vec3),
                    origin: wp.vec3, inv_s: float, D: int, H: int, W: int,
                    out: wp.array2d(dtype=float)):
    tid = wp.tid()
    v = world_to_voxel(points[tid], origin, inv_s, H, D)
    ix = int(wp.floor(v[0]))
    iy = int(wp.floor(v[1]))
    iz = int(wp.floor(v[2]))
    C = out.shape[1]
    inside = inside_index(ix, iy, iz, D, H, W)
    for c in range(C):
        val = float(0.0)
        if inside:
            val = field[iz, iy, ix, c]
        out[tid, c] = val


# ----------------------------------------------------------------------------- wrappers
def check_field(field, grid: HairGrid, name: str = "field") -> torch.Tensor:
    """Validate a (D,H,W) or (D,H,W,C) field against the grid's shape."""
    if not isinstance(field, torch.Tensor):
        field = torch.as_tensor(np.asarray(field))
    if field.dim() not in (3, 4) or tuple(field.shape[:3]) != tuple(grid.shape):
        raise ValueError(f"{name} must be (D,H,W) or (D,H,W,C) with (D,H,W)={grid.shape}, "
                         f"got {tuple(field.shape)}")
    return field


def check_growth_fields(orientation, occupancy, grid: HairGrid) -> Tuple[torch.Tensor, torch.Tensor]:
    """The fields a tracer reads, validated against ``grid``: ``(orientation (D,H,W,3)
    float32, occupancy (D,H,W) uint8 0/1)``, contiguous, both on the orientation's device."""
    ori = check_field(orientation, grid, "orientation")
    occ = check_field(occupancy, grid, "occupancy")
    if ori.dim() != 4 or ori.shape[3] != 3 or occ.dim() != 3:
        raise ValueError("orientation must be (D,H,W,3) and occupancy (D,H,W)")
    dev = ori.device
    return ori.to(dev, torch.float32).contiguous(), (occ.to(dev) != 0).to(torch.uint8).contiguous()


def check_points(points, device, name: str = "points") -> torch.Tensor:
    """(N,3) float32 contiguous tensor on ``device``; raises on bad shape / non-finite."""
    if isinstance(points, torch.Tensor):
        t = points
    else:
        t = torch.as_tensor(np.asarray(points, dtype=np.float32))
    if t.dim() != 2 or t.shape[1] != 3:
        raise ValueError(f"{name} must be (N, 3), got {tuple(t.shape)}")
    t = as_tensor(t, device=device, dtype=torch.float32)
    if t.numel() and not bool(torch.isfinite(t).all()):
        raise ValueError(f"{name} contain NaN or infinite coordinates")
    return t


def _lookup(kernel, field, points, grid: HairGrid) -> torch.Tensor:
    field = check_field(field, grid)
    dev = field.device
    scalar = field.dim() == 3
    f4 = as_tensor(field, device=dev, dtype=torch.float32)
    f4 = f4.unsqueeze(-1) if scalar else f4
    pts = check_points(points, dev)
    out = torch.empty((pts.shape[0], f4.shape[3]), dtype=torch.float32, device=dev)
    if pts.shape[0]:
        origin, inv_s, D, H, W = grid_args(grid)
        wp.launch(kernel, dim=pts.shape[0],
                  inputs=[to_warp(f4), to_warp(pts, wp.vec3), origin, inv_s, D, H, W],
                  outputs=[to_warp(out)], device=warp_device(dev))
    return out[:, 0] if scalar else out


def sample_field(field, points, grid: HairGrid) -> torch.Tensor:
    """Trilinear sample of ``field`` (D,H,W) or (D,H,W,C) at world points (N,3) [m].

    Values at voxel centres, zero outside the grid (== grid_sample, align_corners=False,
    zeros padding). Returns (N,) or (N,C) float32 on the field's device."""
    return _lookup(_trilinear_kernel, field, points, grid)


def nearest_field(field, points, grid: HairGrid) -> torch.Tensor:
    """Value of the voxel containing each world point (N,3) [m]; zero outside the grid.

    Returns (N,) or (N,C) float32 on the field's device."""
    return _lookup(_nearest_kernel, field, points, grid)
