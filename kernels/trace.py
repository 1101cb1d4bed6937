"""Traditional strand tracer (baseline): one Warp thread per seed and direction.

From each seed the tracer marches backward (following ``-orientation``) and forward
(following ``+orientation``) with a fixed step, then joins both halves at the seed into
one root->tip strand: the backward end is the root. Per step:

1. direction = trilinear orientation at the current point (``rk2``: at the midpoint of an
   Euler half step), sign-aligned with the previous step direction when ``align_sign``
   (undirected fields; a strand never reverses), then normalised. A vanishing field stops.
2. turn test on ``c = dot(direction, previous direction)``: ``c < cos(stop_angle)``
   stops; ``c < cos(blend_angle)`` replaces the direction by the normalised mean of the
   previous and the current one (DeepSketchHair smoothing).
3. the candidate point ``p + step * direction`` is kept only if it is inside the hair
   volume; otherwise the half stops *before* it (so every output point is inside).
   ``occupancy_test="nearest"``: the voxel containing the point is occupied;
   ``"trilinear"``: trilinearly interpolated occupancy >= 0.5.

A seed outside the hair volume gives no strand. Strands with fewer than ``min_points``
points are dropped, and ``min_length_ratio`` drops strands shorter than that fraction of
the mean length of the remaining ones. Output order follows seed order.

Rules (explicit keyword arguments override them):

=============== ============= ========= ========== =========== ========== ==========
rule            step          max_steps stop_angle blend_angle align_sign min_points
=============== ============= ========= ========== =========== ========== ==========
default         0.5 voxel     100       60 deg     none        yes        2
deepsketchhair  0.006 m       100       150 deg    60 deg      no         2 (+0.3 x mean length)
monohair        1 voxel       256       36.87 deg  none        yes        5
=============== ============= ========= ========== =========== ========== ==========

(MonoHair's stop rule is ``dot < 0.8``; DeepSketchHair treats the field as directed so
a reversal can be detected.) ``max_steps`` counts steps in each direction.

Each seed is traced by two Warp threads, one per direction (half the dependent chain of
lookups per thread, which is what bounds the GPU time). On CPU the seeds are split into
chunks traced by two Python threads (a Warp CPU launch runs on one OS thread and releases
the GIL; each chunk writes its own buffers).
"""
from __future__ import annotations

import math
import sys
from typing import Optional

import numpy as np
import torch
import warp as wp

from .field import (
    check_growth_fields,
    check_points,
    grid_args,
    nearest_u8,
    trilinear_u8,
    trilinear_vec3,
    world_to_voxel,
)
from .grid import HairGrid
from .interop import run_threads, to_warp, torch_stream_scope, warp_device
from .strands import Strands

wp.set_module_options({"enable_backward": False})

RULES = {
    "default": dict(step=0.5, step_m=None, max_steps=100, stop_angle=60.0, blend_angle=None,
                    align_sign=True, min_points=2, min_length_ratio=0.0),
    "deepsketchhair": dict(step=None, step_m=0.006, max_steps=100, stop_angle=150.0, blend_angle=60.0,
                           align_sign=False, min_points=2, min_length_ratio=0.3),
    "monohair": dict(step=1.0, step_m=None, max_steps=256, stop_angle=math.degrees(math.acos(0.8)),
                     blend_angle=None, align_sign=True, min_points=5, min_length_ratio=0.0),
}

#: bytes of per-chunk trace buffer before seeds are split into more chunks
CHUNK_BYTES = 32 * 2**20


@wp.func
def _field_dir(ori: wp.array3d(dtype=wp.vec3), p: wp.vec3, ref: wp.vec3, sign: float, align: int,
               origin: wp.vec3, inv_s: float, D: int, H: int, W: int):
    d = sign * trilinear_vec3(ori, world_to_voxel(p, origin, inv_s, H, D), D, H, W)
    if align != 0 and wp.dot(d, ref) < 0.0:
        d = -d
    L = wp.length(d)
    out = wp.vec3(0.0, 0.0, 0.0)
    if L > 1.0e-6:
        out = d / L
    return out


@wp.func
def _inside(occ: wp.array3d(dtype=wp.uint8), p: wp.vec3, mode: int,
            origin: wp.vec3, inv_s: float, D: int, H: int, W: int):
    v = world_to_voxel(p, origin, inv_s, H, D)
    ok = False
    if mode == 0:
        ok = nearest_u8(occ, v, D, H, W) != 0
    else:
        ok = trilinear_u8(occ, v, D, H, W) >= 0.5
    return ok


@wp.func
def _march(ori: wp.array3d(dtype=wp.vec3), occ: wp.array3d(dtype=wp.uint8),
           seed: wp.vec3, d0: wp.vec3, sign: float, h: float, max_steps: int,
           cos_stop: float, cos_blend: float, align: int, rk2: int, occ_mode: int,
           origin: wp.vec3, inv_s: float, D: int, H: int, W: int,
           out: wp.array2d(dtype=wp.vec3), row: int, base: int, stride: int):
    """March from seed; writes points at out[row, base + stride*(k+1)]; returns the count."""
    p = seed
    prev = sign * d0
    n = int(0)
    for k in range(max_steps):
        d = _field_dir(ori, p, prev, sign, align, origin, inv_s, D, H, W)
        if wp.length(d) == 0.0:
            break
        if rk2 != 0:
            pm = p + (0.5 * h) * d
            d2 = _field_dir(ori, pm, d, sign, align, origin, inv_s, D, H, W)
            if wp.length(d2) == 0.0:
                break
            d = d2
        c = wp.dot(d, prev)
        if c < cos_stop:
            break
        if c < cos_blend:
            m = d + prev
            Lm = wp.length(m)
            if Lm < 1.0e-6:
                break
            d = m / Lm
        q = p + h * d
        if not _inside(occ, q, occ_mode, origin, inv_s, D, H, W):
            break
        n += 1
        out[row, base + stride * n] = q
        p = q
        prev = d
    return n


@wp.kernel
def _trace_kernel(ori: wp.array3d(dtype=wp.vec3), occ: wp.array3d(dtype=wp.uint8),
                  seeds: wp.array(dtype=wp.vec3), h: float, max_steps: int,
                  cos_stop: float, cos_blend: float, align: int, rk2: int, occ_mode: int,
                  origin: wp.vec3, inv_s: float, D: int, H: int, W: int,
                  out: wp.array2d(dtype=wp.vec3), half: wp.array(dtype=wp.int32)):
    """Thread i < K marches seed i backward, thread K + i marches it forward.

    Row i of ``out`` holds seed i's strand with the seed at column M; ``half[i]`` /
    ``half[K + i]`` get the backward / forward point counts, -1 for a seed outside the
    volume. Two threads per seed halve the dependent chain of lookups (GPU latency).
    """
    t = wp.tid()
    K = seeds.shape[0]
    i = t
    sign = -1.0
    if t >= K:
        i = t - K
        sign = 1.0
    s = seeds[i]
    M = max_steps
    half[t] = -1
    if not _inside(occ, s, occ_mode, origin, inv_s, D, H, W):
        return
    half[t] = 0
    if sign > 0.0:
        out[i, M] = s
    d0 = _field_dir(ori, s, wp.vec3(0.0, 0.0, 0.0), 1.0, 0, origin, inv_s, D, H, W)
    if wp.length(d0) == 0.0:
        return
    half[t] = _march(ori, occ, s, d0, sign, h, M, cos_stop, cos_blend, align, rk2, occ_mode,
                     origin, inv_s, D, H, W, out, i, M, int(sign))


@wp.kernel
def _gather_kernel(buf: wp.array2d(dtype=wp.vec3), start: wp.array(dtype=wp.int32),
                   count: wp.array(dtype=wp.int32), dst: wp.array(dtype=wp.int64),
                   out: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    o = dst[i]
    if o < wp.int64(0):
        return
    s = start[i]
    for j in range(count[i]):
        out[o + wp.int64(j)] = buf[i, s + j]


def _resolve(rule, **over):
    if rule not in RULES:
        raise ValueError(f"unknown tracing rule {rule!r}; choose from {sorted(RULES)}")
    cfg = dict(RULES[rule])
    for k, v in over.items():
        if v is not None:
            cfg[k] = v
    return cfg


def trace_strands(orientation, occupancy, seeds, grid: HairGrid, step: Optional[float] = None,
                  max_steps: Optional[int] = None, rule: str = "default", integrator: str = "euler",
                  min_points: Optional[int] = None, stop_angle: Optional[float] = None,
                  blend_angle: Optional[float] = None, align_sign: Optional[bool] = None,
                  min_length_ratio: Optional[float] = None, occupancy_test: str = "nearest",
                  return_tensors: bool = False):
    """Trace strands from ``seeds`` (K,3) world points through the fields.

    Args:
        orientation: (D,H,W,3) float32 world-frame field; occupancy: (D,H,W) (nonzero =
            hair). Tensors on CPU or CUDA (numpy accepted); seeds are moved to their device.
        step: step length in voxel units (default per ``rule``; DeepSketchHair 0.006 m).
        max_steps: steps in each direction; angles in degrees; see the module docstring.
        integrator: ``"euler"`` or ``"rk2"`` (midpoint).
    Returns:
        :class:`Strands` (world metres, root first, seed order), or ``(points (P,3),
        offsets (S+1,), seed_index (S,))`` tensors on the field device if ``return_tensors``.
    """
    if integrator not in ("euler", "rk2"):
        raise ValueError(f"integrator must be 'euler' or 'rk2', got {integrator!r}")
    if occupancy_test not in ("nearest", "trilinear"):
        raise ValueError(f"occupancy_test must be 'nearest' or 'trilinear', got {occupancy_test!r}")
    cfg = _resolve(rule, step=step, max_steps=max_steps, min_points=min_points, stop_angle=stop_angle,
                   blend_angle=blend_angle, align_sign=align_sign, min_length_ratio=min_length_ratio)
    if step is not None:
        cfg["step_m"] = None
    step_m = cfg["step_m"] if cfg["step_m"] is not None else float(cfg["step"]) * grid.voxel_size
    if not (np.isfinite(step_m) and step_m > 0):
        raise ValueError(f"step must be a positive number, got {step}")
    max_steps = int(cfg["max_steps"])
    if not 0 <= max_steps <= 100000:
        raise ValueError(f"max_steps must be in [0, 100000], got {max_steps}")
    cos_stop = math.cos(math.radians(float(cfg["stop_angle"])))
    cos_blend = -2.0 if cfg["blend_angle"] is None else math.cos(math.radians(float(cfg["blend_angle"])))

    ori, occ = check_growth_fields(orientation, occupancy, grid)
    dev = ori.device
    seed_pts = check_points(seeds, dev, "seeds")
    origin, inv_s, D, H, W = grid_args(grid)
    scalars = [float(step_m), max_steps, float(cos_stop), float(cos_blend), int(bool(cfg["align_sign"])),
               int(integrator == "rk2"), int(occupancy_test == "trilinear"), origin, inv_s, D, H, W]
    fields = (to_warp(ori, wp.vec3), to_warp(occ, wp.uint8))
    min_pts = max(int(cfg["min_points"]), 1)

    chunks = _seed_chunks(seed_pts.shape[0], 2 * max_steps + 1, dev)
    if dev.type == "cpu" and len(chunks) > 1:
        wp.load_module(sys.modules[__name__], device=warp_device(dev))  # compile once before threading
        results = run_threads([lambda ab=ab: _trace_chunk(fields, seed_pts, *ab, scalars, max_steps, min_pts)
                               for ab in chunks], max_workers=2)
    else:
        results = [_trace_chunk(fields, seed_pts, a, b, scalars, max_steps, min_pts) for a, b in chunks]
    if results:
        pts = torch.cat([r[0] for r in results])
        counts = torch.cat([r[1] for r in results])
        seed_idx = torch.cat([r[2] for r in results])
    else:
        pts = torch.zeros((0, 3), dtype=torch.float32, device=dev)
        counts = torch.zeros(0, dtype=torch.int64, device=dev)
        seed_idx = torch.zeros(0, dtype=torch.int64, device=dev)
    pts, counts, seed_idx = _drop_short(pts, counts, seed_idx, float(cfg["min_length_ratio"]), step_m)
    offsets = torch.zeros(counts.numel() + 1, dtype=torch.int64, device=dev)
    if counts.numel():
        offsets[1:] = torch.cumsum(counts, 0)
    if return_tensors:
        return pts, offsets, seed_idx
    return Strands(pts.cpu().numpy(), offsets.cpu().numpy())


def _seed_chunks(n_seeds: int, length: int, dev: torch.device):
    """Seed ranges ``[(a, b), ...]`` traced one launch each: at most ``CHUNK_BYTES`` of
    ``(seeds, length, 3)`` float32 buffer per launch; on CPU an even number of chunks (at
    least two from 64 seeds) for the two-core split."""
    per_chunk = max(1, CHUNK_BYTES // (length * 12))
    n_chunks = max(1, -(-n_seeds // per_chunk))
    if dev.type == "cpu" and n_seeds >= 64:
        n_chunks = max(n_chunks, 2)
        n_chunks += n_chunks % 2
    bounds = np.linspace(0, n_seeds, n_chunks + 1).round().astype(np.int64)
    return [(int(bounds[c]), int(bounds[c + 1])) for c in range(n_chunks) if bounds[c + 1] > bounds[c]]


def _trace_chunk(fields, seed_pts: torch.Tensor, a: int, b: int, scalars, max_steps: int, min_pts: int):
    """Trace seeds ``a:b`` both ways (one thread per seed and direction into a
    ``(n, 2 max_steps + 1, 3)`` buffer), then gather the strands of at least ``min_pts``
    points -> ``(points (P, 3), counts (S,) int64, seed index (S,))`` on the seeds' device."""
    dev, wdev = seed_pts.device, warp_device(seed_pts.device)
    n, L = int(b - a), 2 * max_steps + 1
    buf = torch.empty((n, L, 3), dtype=torch.float32, device=dev)
    half = torch.empty(2 * n, dtype=torch.int32, device=dev)
    with torch_stream_scope(dev):
        wp.launch(_trace_kernel, dim=2 * n, inputs=list(fields) + [to_warp(seed_pts[a:b], wp.vec3)] + scalars,
                  outputs=[to_warp(buf, wp.vec3), to_warp(half)], device=wdev)
    nb, nf = half[:n], half[n:]
    start = (max_steps - nb).to(torch.int32)
    count = torch.where(nb >= 0, nb + 1 + nf, torch.zeros_like(nb))
    keep = count >= min_pts
    cnt = torch.where(keep, count.to(torch.int64), torch.zeros_like(count, dtype=torch.int64))
    ends = torch.cumsum(cnt, 0)
    dst = torch.where(keep, ends - cnt, torch.full_like(cnt, -1))
    total = int(ends[-1]) if n else 0
    pts = torch.empty((total, 3), dtype=torch.float32, device=dev)
    if total:
        with torch_stream_scope(dev):
            wp.launch(_gather_kernel, dim=n, inputs=[to_warp(buf, wp.vec3), to_warp(start), to_warp(count),
                                                     to_warp(dst)],
                      outputs=[to_warp(pts, wp.vec3)], device=wdev)
    idx = torch.nonzero(keep).reshape(-1) + int(a)
    return pts, cnt[keep], idx


def _drop_short(pts, counts, seed_idx, ratio: float, step_m: float):
    """Strands shorter than ``ratio`` x the mean length dropped (fixed step: a strand's
    length is ``(count - 1) * step_m``, exact) -> ``(pts, counts, seed_idx)``."""
    if not (ratio > 0 and counts.numel()):
        return pts, counts, seed_idx
    lengths = (counts - 1).to(torch.float64) * step_m
    keep = lengths >= ratio * lengths.mean()
    if bool(keep.all()):
        return pts, counts, seed_idx
    point_keep = torch.repeat_interleave(keep, counts)
    return pts[point_keep], counts[keep], seed_idx[keep]
