"""Sampled signed-distance grids (Warp): trilinear distance + gradient lookups and a
push-out collider for many points at once.

A grid is a table ``(nx, ny, nz, 4) float32`` of ``(distance, d/dx, d/dy, d/dz)`` sampled
at ``lo + spacing * (i, j, k)`` (world metres; index order x, y, z). Lookups
(:func:`sdf_grid_query`):

- points outside the sampled box (any voxel coordinate ``v = (p - lo) / spacing`` not in
  ``[0, n - 1)``) read ``margin`` (far) with a zero gradient;
- with a finite ``cutoff`` a point whose *nearest* sample is at least
  ``cutoff + 0.87 * spacing`` away reads that sample's distance and a zero gradient (a
  Lipschitz test: it cannot lie closer than ``cutoff``); the others, and every point
  when ``cutoff`` is infinite, are trilinearly interpolated (all four channels).

:func:`sdf_grid_push` moves every point closer than its ``offset`` out along the
normalised interpolated gradient by ``offset - distance``, up to ``iters`` times, and
leaves a point alone from the first lookup that reads at least ``offset - 1e-5``. Its
lookups use one ``cutoff`` for all points, the largest offset.

One thread per point; CPU and CUDA. ``pipeline.data.synth_ops.SdfGrid`` builds the bust's
table and calls these.
"""
from __future__ import annotations

from typing import Tuple

import numpy as np
import torch
import warp as wp

from .interop import as_tensor, to_warp, warp_device

wp.set_module_options({"enable_backward": False})

_PUSH_TOL = wp.constant(1.0e-5)


@wp.func
def _lookup(table: wp.array3d(dtype=wp.vec4), lo: wp.vec3, h: float, margin: float, use_cutoff: int,
            cutoff: float, p: wp.vec3):
    nx = table.shape[0]
    ny = table.shape[1]
    nz = table.shape[2]
    vx = (p[0] - lo[0]) / h
    vy = (p[1] - lo[1]) / h
    vz = (p[2] - lo[2]) / h
    out = wp.vec4(margin, 0.0, 0.0, 0.0)
    if not (vx >= 0.0 and vx < float(nx - 1) and vy >= 0.0 and vy < float(ny - 1)
            and vz >= 0.0 and vz < float(nz - 1)):
        return out
    if use_cutoff != 0:
        dn = table[int(wp.rint(vx)), int(wp.rint(vy)), int(wp.rint(vz))][0]
        if dn >= cutoff + 0.87 * h:
            return wp.vec4(dn, 0.0, 0.0, 0.0)
    ix = int(wp.floor(vx))
    iy = int(wp.floor(vy))
    iz = int(wp.floor(vz))
    fx = vx - float(ix)
    fy = vy - float(iy)
    fz = vz - float(iz)
    acc = wp.vec4(0.0, 0.0, 0.0, 0.0)
    for k in range(8):
        dx = k // 4
        dy = (k // 2) % 2
        dz = k % 2
        wx = wp.where(dx == 1, fx, 1.0 - fx)
        wy = wp.where(dy == 1, fy, 1.0 - fy)
        wz = wp.where(dz == 1, fz, 1.0 - fz)
        acc = acc + (wx * wy * wz) * table[ix + dx, iy + dy, iz + dz]
    return acc


@wp.kernel
def _query_kernel(table: wp.array3d(dtype=wp.vec4), lo: wp.vec3, h: float, margin: float, use_cutoff: int,
                  cutoff: float, points: wp.array(dtype=wp.vec3), out: wp.array(dtype=wp.vec4)):
    i = wp.tid()
    out[i] = _lookup(table, lo, h, margin, use_cutoff, cutoff, points[i])


@wp.kernel
def _push_kernel(table: wp.array3d(dtype=wp.vec4), lo: wp.vec3, h: float, margin: float, cutoff: float,
                 points: wp.array(dtype=wp.vec3), offset: wp.array(dtype=float), iters: int,
                 out: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    p = points[i]
    off = offset[i]
    for _it in range(iters):
        q = _lookup(table, lo, h, margin, 1, cutoff, p)
        if q[0] >= off - _PUSH_TOL:
            break
        g = wp.vec3(q[1], q[2], q[3])
        p = p + (off - q[0]) * (g / wp.max(wp.length(g), 1.0e-12))
    out[i] = p


class SdfGridTable:
    """A grid table validated and viewed for Warp once, for many cheap lookups (the
    generator calls the collider hundreds of times per hairstyle on a few hundred
    points). Points and offsets: numpy or torch, moved to the table's device."""

    def __init__(self, table, lo, spacing: float, margin: float, device=None):
        if device is None:
            device = table.device if isinstance(table, torch.Tensor) else "cpu"
        self.tab = as_tensor(table, device=device, dtype=torch.float32)
        if self.tab.ndim != 4 or self.tab.shape[-1] != 4 or min(self.tab.shape[:3]) < 2:
            raise ValueError(f"sdf grid table must be (nx, ny, nz, 4) with n >= 2, got {tuple(self.tab.shape)}")
        lo = np.asarray(lo, np.float64).reshape(-1)
        if lo.shape != (3,) or not np.all(np.isfinite(lo)):
            raise ValueError(f"lo must be a finite 3-vector, got {lo!r}")
        if not (np.isfinite(spacing) and spacing > 0):
            raise ValueError(f"spacing must be > 0, got {spacing}")
        self.device = self.tab.device
        self._wdev = warp_device(self.device)
        self._w_tab = to_warp(self.tab, wp.vec4)
        self._lo = wp.vec3(*(float(x) for x in lo))
        self.spacing, self.margin = float(spacing), float(margin)

    def _points(self, points) -> torch.Tensor:
        pts = as_tensor(points, device=self.device, dtype=torch.float32)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError(f"points must be (N, 3), got {tuple(pts.shape)}")
        return pts

    def query(self, points, cutoff: float = float("inf")) -> Tuple[torch.Tensor, torch.Tensor]:
        pts = self._points(points)
        out = torch.empty((pts.shape[0], 4), dtype=torch.float32, device=self.device)
        if pts.shape[0]:
            finite = bool(np.isfinite(cutoff))
            wp.launch(_query_kernel, dim=pts.shape[0],
                      inputs=[self._w_tab, self._lo, self.spacing, self.margin, int(finite),
                              float(cutoff) if finite else 0.0, to_warp(pts, wp.vec3)],
                      outputs=[to_warp(out, wp.vec4)], device=self._wdev)
        return out[:, 0], out[:, 1:]

    def push(self, points, offset, iters: int = 6) -> torch.Tensor:
        pts = self._points(points)
        n = pts.shape[0]
        if isinstance(offset, (int, float)):
            cutoff = float(offset)
            off = torch.full((n,), cutoff, dtype=torch.float32, device=self.device)
        else:
            off = as_tensor(offset, device=self.device, dtype=torch.float32).reshape(-1)
            if off.numel() == 1:
                off = off.expand(n).contiguous()
            if off.numel() != n:
                raise ValueError(f"offset must be a scalar or ({n},), got {off.numel()} values")
            cutoff = float(off.max()) if n else 0.0
        out = torch.empty_like(pts)
        if n:
            wp.launch(_push_kernel, dim=n,
                      inputs=[self._w_tab, self._lo, self.spacing, self.margin, cutoff,
                              to_warp(pts, wp.vec3), to_warp(off), int(iters)],
                      outputs=[to_warp(out, wp.vec3)], device=self._wdev)
        return out


def _device_of(points, device):
    if device is not None:
        return device
    return points.device if isinstance(points, torch.Tensor) else "cpu"


def sdf_grid_query(table, lo, spacing: float, margin: float, points, cutoff: float = float("inf"),
                   device=None) -> Tuple[torch.Tensor, torch.Tensor]:
    """``(distance (N,), gradient (N, 3))`` float32 tensors of points (N, 3) looked up in
    the grid (rules in the module docstring), on ``device`` (default: the points')."""
    return SdfGridTable(table, lo, spacing, margin, _device_of(points, device)).query(points, cutoff)


def sdf_grid_push(table, lo, spacing: float, margin: float, points, offset, iters: int = 6,
                  device=None) -> torch.Tensor:
    """Points (N, 3) pushed out of the grid's surface to distance ``offset`` (scalar or
    (N,), metres); a new (N, 3) float32 tensor (rules in the module docstring)."""
    return SdfGridTable(table, lo, spacing, margin, _device_of(points, device)).push(points, offset, iters)
