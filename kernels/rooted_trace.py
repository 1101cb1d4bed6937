"""Scalp-rooted strand tracer with collisions (Warp): one thread per root, root -> tip.

Each strand starts at its root (a point on or just outside the scalp) and marches
outward along the orientation field; the body's signed-distance grid
(:class:`kernels.sdf_grid.SdfGridTable`) is the collider. Per step, from point ``p``
with previous direction ``prev`` (the root's outward normal at the start):

1. direction ``d`` = trilinear orientation at ``p``, normalised: at the strand's first
   field sample as predicted (the field is directed root -> tip), afterwards
   sign-aligned with ``prev`` (a strand never reverses on a noisy sign). Where the
   field is weaker than ``min_field`` (outside the predicted volume):
   before the strand has entered the hair volume ``d`` is the outward SDF gradient
   (the *bridge* from the scalp to the hair layer); after it, the strand stops.
2. turn test (from the second field sample on): ``dot(d, prev) < cos(stop_angle)`` stops.
   ``prev`` is the previous step's heading *before* the collision response (a strand
   deflected by the head turns with the surface, not with the field).
3. collision-aware direction: when ``p`` is within ``offset + step`` of the body and
   ``d`` points into it, the inward normal component of ``d`` is removed (the strand
   slides along the surface); a direction that vanishes becomes the outward gradient.
4. candidate ``q = p + step * d``, then pushed out along the gradient to distance
   ``offset`` if closer (up to ``push_iters`` lookups): no kept point is ever closer
   than ``offset`` to the surface, up to the grid's interpolation error.
5. occupancy test on ``q`` (nearest voxel): after the strand has entered the volume a
   point outside ends the strand *before* it; before entering, at most ``bridge_steps``
   points may lie outside, after which the root is reported as not reaching the hair.

Outputs per root: the point count (root included) and a flag ``entered`` (0: the bridge
never reached the volume; the strand is then only root + bridge points). CPU launches
split the roots into two chunks run by two Python threads (as :mod:`kernels.trace`).
"""
from __future__ import annotations

import math
import sys
from typing import Tuple

import numpy as np
import torch
import warp as wp

from .field import check_growth_fields, check_points, grid_args, nearest_u8, trilinear_vec3, world_to_voxel
from .grid import HairGrid
from .interop import run_threads, to_warp, torch_stream_scope, warp_device
from .sdf_grid import SdfGridTable, _lookup

wp.set_module_options({"enable_backward": False})

#: bytes of per-chunk trace buffer before roots are split into more chunks
CHUNK_BYTES = 64 * 2**20


@wp.func
def _unit_or(v: wp.vec3, fallback: wp.vec3):
    L = wp.length(v)
    if L > 1.0e-8:
        return v / L
    return fallback


@wp.func
def push_out(table: wp.array3d(dtype=wp.vec4), lo: wp.vec3, hs: float, margin: float, p: wp.vec3,
             offset: float, iters: int):
    """p moved out along the interpolated SDF gradient until its distance is >= offset."""
    x = p
    for _it in range(iters):
        q = _lookup(table, lo, hs, margin, 0, 0.0, x)
        if q[0] >= offset - 1.0e-5:
            break
        g = wp.vec3(q[1], q[2], q[3])
        x = x + (offset - q[0]) * (g / wp.max(wp.length(g), 1.0e-12))
    return x


@wp.kernel
def _rooted_kernel(ori: wp.array3d(dtype=wp.vec3), occ: wp.array3d(dtype=wp.uint8),
                   roots: wp.array(dtype=wp.vec3), normals: wp.array(dtype=wp.vec3),
                   table: wp.array3d(dtype=wp.vec4), lo: wp.vec3, hs: float, margin: float,
                   h: float, max_steps: int, cos_stop: float, min_field: float, offset: float,
                   push_iters: int, bridge_steps: int,
                   origin: wp.vec3, inv_s: float, D: int, H: int, W: int,
                   out: wp.array2d(dtype=wp.vec3), count: wp.array(dtype=wp.int32),
                   entered_out: wp.array(dtype=wp.int32)):
    i = wp.tid()
    p = roots[i]
    out[i, 0] = p
    prev = _unit_or(normals[i], wp.vec3(0.0, 1.0, 0.0))
    entered = int(0)
    started = int(0)
    outside = int(0)
    n = int(1)
    for _k in range(max_steps):
        f = trilinear_vec3(ori, world_to_voxel(p, origin, inv_s, H, D), D, H, W)
        s = _lookup(table, lo, hs, margin, 0, 0.0, p)
        g = _unit_or(wp.vec3(s[1], s[2], s[3]), prev)
        d = wp.vec3(0.0, 0.0, 0.0)
        if wp.length(f) >= min_field:
            if started == 0:
                started = 1  # first field sample: its own (root -> tip) direction
            else:
                if wp.dot(f, prev) < 0.0:
                    f = -f
                if wp.dot(wp.normalize(f), prev) < cos_stop:
                    break
            d = wp.normalize(f)
        else:
            if entered != 0:
                break
            d = g
        heading = d
        if s[0] < offset + h:
            dn = wp.dot(d, g)
            if dn < 0.0:
                d = _unit_or(d - dn * g, g)
        q = push_out(table, lo, hs, margin, p + h * d, offset, push_iters)
        inside = nearest_u8(occ, world_to_voxel(q, origin, inv_s, H, D), D, H, W) != 0
        if inside:
            entered = 1
        else:
            if entered != 0:
                break
            outside += 1
            if outside > bridge_steps:
                break
        out[i, n] = q
        n += 1
        prev = heading
        p = q
    count[i] = n
    entered_out[i] = entered


def trace_from_roots(orientation, occupancy, roots, normals, grid: HairGrid, collider: SdfGridTable, *,
                     step: float = 0.5, max_steps: int = 400, stop_angle: float = 60.0,
                     min_field: float = 0.3, offset: float = 0.001, push_iters: int = 8,
                     bridge_steps: int = 12) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Trace one strand per root (rules in the module docstring).

    Args:
        orientation: (D,H,W,3) float32 world-frame field; occupancy (D,H,W) (nonzero = hair),
            tensors on CPU or CUDA of ``grid.shape``.
        roots, normals: (K,3) world points (metres) and outward unit normals.
        collider: the body's SDF grid (moved to the field device if needed).
        step: step length in voxels of ``grid``; max_steps: steps per strand.
        stop_angle: degrees; min_field: field magnitude below which a point is "empty".
        offset: metres every traced point keeps from the surface; bridge_steps: steps a
            root may take outside the volume before it reaches it.
    Returns:
        ``(points (P,3) float32, counts (K,) int64, entered (K,) bool)`` on the field
        device: strand k is ``points[cumsum(counts)[k-1]:cumsum(counts)[k]]``, root first.
    """
    ori, occ = check_growth_fields(orientation, occupancy, grid)
    dev = ori.device
    r = check_points(roots, dev, "roots")
    nr = check_points(normals, dev, "normals")
    if nr.shape != r.shape:
        raise ValueError(f"normals must match roots {tuple(r.shape)}, got {tuple(nr.shape)}")
    h = float(step) * grid.voxel_size
    if not (math.isfinite(h) and h > 0):
        raise ValueError(f"step must be a positive number of voxels, got {step}")
    M = int(max_steps)
    if not 0 <= M <= 100000:
        raise ValueError(f"max_steps must be in [0, 100000], got {M}")
    if not (math.isfinite(offset) and 0 <= offset < collider.margin):
        raise ValueError(f"offset must be in [0, collider margin {collider.margin}), got {offset}")
    if collider.device != dev:
        lo = np.array([float(collider._lo[0]), float(collider._lo[1]), float(collider._lo[2])])
        collider = SdfGridTable(collider.tab, lo, collider.spacing, collider.margin, dev)
    K = r.shape[0]
    wdev = warp_device(dev)
    origin, inv_s, D, H, W = grid_args(grid)
    scalars = [collider._w_tab, collider._lo, collider.spacing, collider.margin, h, M,
               float(math.cos(math.radians(stop_angle))), float(min_field), float(offset), int(push_iters),
               int(bridge_steps), origin, inv_s, D, H, W]
    w_ori, w_occ = to_warp(ori, wp.vec3), to_warp(occ, wp.uint8)

    def run_chunk(a: int, b: int):
        n = b - a
        buf = torch.empty((n, M + 1, 3), dtype=torch.float32, device=dev)
        cnt = torch.empty(n, dtype=torch.int32, device=dev)
        ent = torch.empty(n, dtype=torch.int32, device=dev)
        with torch_stream_scope(dev):
            wp.launch(_rooted_kernel, dim=n,
                      inputs=[w_ori, w_occ, to_warp(r[a:b], wp.vec3), to_warp(nr[a:b], wp.vec3)] + scalars,
                      outputs=[to_warp(buf, wp.vec3), to_warp(cnt), to_warp(ent)], device=wdev)
        cnt = cnt.to(torch.int64)
        keep = torch.arange(M + 1, device=dev)[None, :] < cnt[:, None]
        return buf[keep], cnt, ent != 0

    if K == 0:
        return (torch.zeros((0, 3), dtype=torch.float32, device=dev), torch.zeros(0, dtype=torch.int64, device=dev),
                torch.zeros(0, dtype=torch.bool, device=dev))
    n_chunks = max(1, -(-K // max(1, CHUNK_BYTES // ((M + 1) * 12))))
    if dev.type == "cpu" and K >= 64:
        n_chunks = max(2, n_chunks + n_chunks % 2)
    bounds = np.linspace(0, K, n_chunks + 1).round().astype(np.int64)
    jobs = [lambda a=int(a), b=int(b): run_chunk(a, b) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]
    if dev.type == "cpu" and len(jobs) > 1:
        wp.load_module(sys.modules[__name__], device=wdev)  # compile once before threading
        parts = run_threads(jobs, max_workers=2)
    else:
        parts = [job() for job in jobs]
    return (torch.cat([p[0] for p in parts]), torch.cat([p[1] for p in parts]), torch.cat([p[2] for p in parts]))
