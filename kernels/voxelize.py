"""Strand voxelization (Warp): directed orientation, occupancy and density fields.

Method: exact voxel traversal. One thread per strand segment clips the segment to the
grid box and walks every voxel it crosses (3D DDA, Amanatides-Woo), so no crossed voxel
is skipped regardless of segment length. Each crossed voxel receives the segment's unit
world-frame tangent (root->tip) weighted by the segment's length inside that voxel
(voxel units), accumulated with atomics; a second pass normalises.

Launches: on CUDA, a segment-mask kernel, then one thread per segment with atomics into
one grid. On CPU (a launch runs on one thread; float atomics are plain read-modify-write,
so concurrent launches must not share a voxel), one thread per strand walks its segments
in order, with the segment mask and NaN/inf check fused in; large inputs run
``CPU_THREADS`` such launches at once, launch ``p`` depositing only into the z blocks of
8 voxels ``p, p + n, ...`` of the one grid. Each voxel then sums its deposits in segment
order, so the CPU result is the same bit for bit whatever the thread count.

Outputs (:class:`VoxelFields`):
- ``orientation (D,H,W,3) float32``: unit world-frame tangents, zero where empty (and
  where opposite tangents cancel exactly).
- ``occupancy (D,H,W) uint8``: 1 where any segment has positive length inside the voxel.
- ``density (D,H,W) float32`` (on request): total strand length inside the voxel, in
  voxel units (metres / voxel_size).

Single-point strands (USC-HairSalon "no hair here" markers) have no segment and deposit
nothing; zero-length segments are ignored.
"""
from __future__ import annotations

from typing import NamedTuple, Optional, Tuple

import numpy as np
import torch
import warp as wp

from .field import grid_args, inside_index, world_to_voxel
from .grid import HairGrid
from .interop import as_tensor, run_threads, to_warp, warp_device
from .strands import Strands

wp.set_module_options({"enable_backward": False})


class VoxelFields(NamedTuple):
    orientation: torch.Tensor  # (D,H,W,3) float32
    occupancy: torch.Tensor  # (D,H,W) uint8
    density: Optional[torch.Tensor]  # (D,H,W) float32 or None


def strand_tensors(strands, device=None, check_finite: bool = True) -> Tuple[torch.Tensor, torch.Tensor]:
    """``Strands`` or ``(points (P,3), offsets (S+1,))`` (tensors or numpy) ->
    ``(points float32 (P,3), offsets int64 (S+1,))`` contiguous tensors on ``device``
    (default: the points' device, CPU for numpy). Validates the CSR invariants."""
    if isinstance(strands, Strands):
        pts, off = torch.from_numpy(strands.points), torch.from_numpy(strands.offsets)
    elif isinstance(strands, (tuple, list)) and len(strands) == 2:
        pts, off = strands
        pts = pts if isinstance(pts, torch.Tensor) else torch.as_tensor(np.asarray(pts, np.float32))
        off = off if isinstance(off, torch.Tensor) else torch.as_tensor(np.asarray(off, np.int64))
    else:
        raise ValueError("strands must be a Strands or a (points, offsets) pair")
    dev = torch.device(device) if device is not None else pts.device
    if pts.dim() != 2 or pts.shape[1] != 3:
        raise ValueError(f"strand points must be (P, 3), got {tuple(pts.shape)}")
    if off.dim() != 1 or off.numel() < 1:
        raise ValueError("strand offsets must be a 1-D array with at least one entry")
    if off.dtype.is_floating_point:
        raise ValueError("strand offsets must be integers")
    pts = as_tensor(pts, device=dev, dtype=torch.float32)
    off = as_tensor(off, device=dev, dtype=torch.int64)
    if int(off[0]) != 0 or int(off[-1]) != pts.shape[0]:
        raise ValueError(f"strand offsets must start at 0 and end at the point count {pts.shape[0]}")
    if off.numel() > 1 and bool((off[1:] < off[:-1]).any()):
        raise ValueError("strand offsets must be non-decreasing")
    if check_finite and pts.numel() and not bool(torch.isfinite(pts).all()):
        raise ValueError("strand points contain NaN or infinite coordinates")
    return pts, off


@wp.kernel
def _segment_kernel(points: wp.array(dtype=wp.vec3), offsets: wp.array(dtype=wp.int64),
                    seg_ok: wp.array(dtype=wp.int32), bad: wp.array(dtype=wp.int32)):
    """Per strand: seg_ok[k] = 1 where points k, k+1 are in this strand; flag non-finite."""
    s = wp.tid()
    lo = int(offsets[s])
    hi = int(offsets[s + 1])
    for k in range(lo, hi):
        p = points[k]
        if not (wp.isfinite(p[0]) and wp.isfinite(p[1]) and wp.isfinite(p[2])):
            bad[0] = 1
        if k < seg_ok.shape[0]:
            seg_ok[k] = wp.where(k < hi - 1, 1, 0)


def segment_mask(points: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
    """(P-1,) int32 on the points' device: 1 where points k, k+1 belong to one strand.
    Raises ValueError if any point is NaN/inf."""
    P = points.shape[0]
    seg = torch.empty(max(P - 1, 0), dtype=torch.int32, device=points.device)
    bad = torch.zeros(1, dtype=torch.int32, device=points.device)
    S = offsets.numel() - 1
    if S > 0 and P > 0:
        wp.launch(_segment_kernel, dim=S, inputs=[to_warp(points, wp.vec3), to_warp(offsets)],
                  outputs=[to_warp(seg), to_warp(bad)], device=warp_device(points.device))
        if int(bad[0]):
            raise ValueError("strand points contain NaN or infinite coordinates")
    return seg


_BIG = wp.constant(1.0e30)


@wp.func
def _axis_tmax(i: int, a: float, d: float, inv_d: float):
    """Parameter t at which the segment leaves voxel slab i along one axis."""
    out = float(_BIG)
    if d > 0.0:
        out = (float(i + 1) - a) * inv_d
    elif d < 0.0:
        out = (float(i) - a) * inv_d
    return out


@wp.func
def _clip_axis(a: float, d: float, hi: float, t: wp.vec2):
    """Intersect parameter interval t=(t0,t1) with the slab 0 <= a + s d <= hi."""
    t0 = t[0]
    t1 = t[1]
    if d == 0.0:
        if a < 0.0 or a > hi:
            t1 = -1.0
    else:
        ta = (0.0 - a) / d
        tb = (hi - a) / d
        t0 = wp.max(t0, wp.min(ta, tb))
        t1 = wp.min(t1, wp.max(ta, tb))
    return wp.vec2(t0, t1)


@wp.func
def _in_box(v: wp.vec3, D: int, H: int, W: int):
    return (v[0] >= 0.0 and v[0] <= float(W) and v[1] >= 0.0 and v[1] <= float(H)
            and v[2] >= 0.0 and v[2] <= float(D))


#: CPU partition of the grid among threads: voxel slab ``iz`` belongs to part
#: ``(iz >> _PART_SHIFT) % n_parts`` (z blocks of 8 voxels, dealt round robin).
_PART_SHIFT = wp.constant(3)


@wp.func
def _deposit_segment(p0: wp.vec3, p1: wp.vec3, a: wp.vec3, b: wp.vec3, D: int, H: int, W: int,
                     part: int, n_parts: int,
                     acc: wp.array3d(dtype=wp.vec3), length: wp.array3d(dtype=float)):
    """Walk the voxels segment p0->p1 (world; ``a``, ``b`` its voxel coordinates) crosses
    and deposit into those of partition ``part``: z block
    ``(iz >> _PART_SHIFT) % n_parts == part`` (``n_parts == 1``: every voxel)."""
    tw = p1 - p0
    lw = wp.length(tw)
    if lw == 0.0:
        return
    tangent = tw / lw
    d = b - a
    seg_len = wp.length(d)
    t = wp.vec2(0.0, 1.0)
    # both ends inside the box: clipping would return (0, 1) exactly (rounding is
    # monotone: fl(hi - a) >= fl(b - a) = d, so (hi - a) / d >= 1), so skip it
    if not (_in_box(a, D, H, W) and _in_box(b, D, H, W)):
        t = _clip_axis(a[0], d[0], float(W), t)
        t = _clip_axis(a[1], d[1], float(H), t)
        t = _clip_axis(a[2], d[2], float(D), t)
    if t[0] >= t[1]:
        return
    t_end = t[1]
    tc = t[0]
    # start voxel: the one containing the clipped segment just after its entry point
    tm = tc + 1.0e-6 * (t_end - tc)
    ix = wp.clamp(int(wp.floor(a[0] + d[0] * tm)), 0, W - 1)
    iy = wp.clamp(int(wp.floor(a[1] + d[1] * tm)), 0, H - 1)
    iz = wp.clamp(int(wp.floor(a[2] + d[2] * tm)), 0, D - 1)
    inv_x = wp.where(d[0] != 0.0, 1.0 / d[0], 0.0)
    inv_y = wp.where(d[1] != 0.0, 1.0 / d[1], 0.0)
    inv_z = wp.where(d[2] != 0.0, 1.0 / d[2], 0.0)
    sx = wp.where(d[0] > 0.0, 1, -1)
    sy = wp.where(d[1] > 0.0, 1, -1)
    sz = wp.where(d[2] > 0.0, 1, -1)
    for _k in range(W + H + D + 3):
        tx = _axis_tmax(ix, a[0], d[0], inv_x)
        ty = _axis_tmax(iy, a[1], d[1], inv_y)
        tz = _axis_tmax(iz, a[2], d[2], inv_z)
        tn = wp.min(wp.min(tx, ty), wp.min(tz, t_end))
        dt = tn - tc
        if dt > 0.0 and inside_index(ix, iy, iz, D, H, W):
            if n_parts == 1 or (iz >> _PART_SHIFT) % n_parts == part:
                wl = dt * seg_len
                wp.atomic_add(acc, iz, iy, ix, tangent * wl)
                wp.atomic_add(length, iz, iy, ix, wl)
        if tn >= t_end:
            break
        if tx <= ty and tx <= tz:
            ix += sx
        elif ty <= tz:
            iy += sy
        else:
            iz += sz
        tc = wp.max(tc, tn)
        if not inside_index(ix, iy, iz, D, H, W):
            break


@wp.kernel
def _deposit_kernel(points: wp.array(dtype=wp.vec3), seg_ok: wp.array(dtype=wp.int32),
                    origin: wp.vec3, inv_s: float, D: int, H: int, W: int,
                    acc: wp.array3d(dtype=wp.vec3), length: wp.array3d(dtype=float)):
    """One thread per segment (points i, i+1 where ``seg_ok[i]``); atomics (CUDA path)."""
    i = wp.tid()
    if seg_ok[i] == 0:
        return
    p0 = points[i]
    p1 = points[i + 1]
    _deposit_segment(p0, p1, world_to_voxel(p0, origin, inv_s, H, D), world_to_voxel(p1, origin, inv_s, H, D),
                     D, H, W, 0, 1, acc, length)


@wp.kernel
def _deposit_strands_kernel(points: wp.array(dtype=wp.vec3), offsets: wp.array(dtype=wp.int64),
                            origin: wp.vec3, inv_s: float, D: int, H: int, W: int,
                            part: int, n_parts: int,
                            acc: wp.array3d(dtype=wp.vec3), length: wp.array3d(dtype=float),
                            bad: wp.array(dtype=wp.int32)):
    """One thread per strand walking its segments in order (CPU path): the segment mask
    and the NaN/inf check fused in. A non-finite point flags ``bad`` and its segments
    deposit nothing. Deposits only into voxels of partition ``part`` (see
    :func:`_deposit_segment`), so ``n_parts`` concurrent launches never touch one voxel."""
    s = wp.tid()
    lo = int(offsets[s])
    hi = int(offsets[s + 1])
    p0 = wp.vec3(0.0, 0.0, 0.0)
    a = wp.vec3(0.0, 0.0, 0.0)
    ok0 = bool(False)
    blo0 = int(0)
    bhi0 = int(0)
    for k in range(lo, hi):
        p1 = points[k]
        ok1 = wp.isfinite(p1[0]) and wp.isfinite(p1[1]) and wp.isfinite(p1[2])
        if not ok1:
            bad[0] = 1
        b = world_to_voxel(p1, origin, inv_s, H, D)
        # z blocks this point's voxel could fall in; the walk's z index stays within the
        # segment ends' range up to rounding, which the 0.01-voxel margin covers
        # (clamped before the int conversion: no overflow, and int() = floor() there)
        blo1 = int(wp.clamp(b[2] - 0.01, 0.0, float(D - 1))) >> _PART_SHIFT
        bhi1 = int(wp.clamp(b[2] + 0.01, 0.0, float(D - 1))) >> _PART_SHIFT
        if k > lo and ok0 and ok1:
            # skip a segment whose voxels all lie in one z block of another part
            one = blo0 == bhi0 and blo1 == bhi1 and blo0 == blo1
            if n_parts == 1 or not one or blo0 % n_parts == part:
                _deposit_segment(p0, p1, a, b, D, H, W, part, n_parts, acc, length)
        p0 = p1
        a = b
        ok0 = ok1
        blo0 = blo1
        bhi0 = bhi1


@wp.func
def _normalize_voxel(acc: wp.array3d(dtype=wp.vec3), length: wp.array3d(dtype=float),
                     orientation: wp.array3d(dtype=wp.vec3), occupancy: wp.array3d(dtype=wp.uint8),
                     z: int, y: int, x: int):
    """Only voxels a strand crossed are written: ``orientation`` may alias ``acc`` (the
    voxel is read before it is written; ``acc`` is zero elsewhere) and ``occupancy`` is
    zero-initialised. (Untouched voxels stay untouched: on CPU their zero pages are
    never faulted in.)"""
    L = length[z, y, x]
    if L > 0.0:
        v = acc[z, y, x]
        n = wp.length(v)
        o = wp.vec3(0.0, 0.0, 0.0)
        if n > 1.0e-7 * L:
            o = v / n
        orientation[z, y, x] = o
        occupancy[z, y, x] = wp.uint8(1)


@wp.kernel
def _normalize_kernel(acc: wp.array3d(dtype=wp.vec3), length: wp.array3d(dtype=float),
                      orientation: wp.array3d(dtype=wp.vec3), occupancy: wp.array3d(dtype=wp.uint8)):
    """One thread per voxel (CUDA)."""
    z, y, x = wp.tid()
    _normalize_voxel(acc, length, orientation, occupancy, z, y, x)


@wp.kernel
def _normalize_rows_kernel(acc: wp.array3d(dtype=wp.vec3), length: wp.array3d(dtype=float),
                           orientation: wp.array3d(dtype=wp.vec3), occupancy: wp.array3d(dtype=wp.uint8)):
    """One thread per voxel row (z, y) (CPU: less per-thread overhead)."""
    z, y = wp.tid()
    for x in range(length.shape[2]):
        _normalize_voxel(acc, length, orientation, occupancy, z, y, x)


#: On CPU, inputs with at least this many segments are deposited on ``CPU_THREADS``
#: threads (each owns its own z blocks of the grid); smaller ones in one launch.
CPU_SPLIT_MIN_SEGMENTS = 20000
#: Threads of the CPU path (deposit and normalise).
CPU_THREADS = 2


def _deposit_cpu(pts, off, grid: HairGrid, acc, length) -> None:
    """CPU deposit: per-strand launches (segment mask and NaN check fused). With
    ``n`` threads, thread ``p`` deposits every segment's length only into the voxels of z
    blocks ``p, p+n, ...``: the threads never write one voxel, so there is one grid and
    each voxel sums its deposits in segment order, exactly as a single launch does."""
    P, S = pts.shape[0], off.numel() - 1
    if S <= 0 or P < 1:
        return
    D, H, W = grid.shape
    origin, inv_s, _, _, _ = grid_args(grid)
    n_parts = max(1, int(CPU_THREADS)) if P - S >= CPU_SPLIT_MIN_SEGMENTS else 1
    bad = torch.zeros(1, dtype=torch.int32)
    w_pts, w_off, w_acc, w_len, w_bad = to_warp(pts, wp.vec3), to_warp(off), to_warp(acc, wp.vec3), \
        to_warp(length), to_warp(bad)

    def part(p):
        return lambda: wp.launch(_deposit_strands_kernel, dim=S,
                                 inputs=[w_pts, w_off, origin, inv_s, D, H, W, p, n_parts],
                                 outputs=[w_acc, w_len, w_bad], device="cpu")

    run_threads([part(p) for p in range(n_parts)])
    if int(bad[0]):
        raise ValueError("strand points contain NaN or infinite coordinates")


def _deposit_segments(pts, off, grid: HairGrid, acc, length, wdev: str) -> None:
    """Device deposit (CUDA): segment mask, then one launch, one thread per segment,
    atomics into one grid."""
    seg = segment_mask(pts, off)  # raises on NaN/inf
    if seg.numel():
        D, H, W = grid.shape
        origin, inv_s, _, _, _ = grid_args(grid)
        wp.launch(_deposit_kernel, dim=seg.numel(),
                  inputs=[to_warp(pts, wp.vec3), to_warp(seg), origin, inv_s, D, H, W],
                  outputs=[to_warp(acc, wp.vec3), to_warp(length)], device=wdev)


def _zeros(shape, dev, dtype=torch.float32) -> torch.Tensor:
    """Zeros. On CPU through numpy, whose large zero arrays come from calloc: the OS hands
    out zero pages lazily, so the grid's empty part (most of it) is never written
    (``torch.zeros`` writes every byte: ~40 ms for the float32 grids at x2)."""
    if dev.type == "cpu":
        np_dtype = {torch.float32: np.float32, torch.uint8: np.uint8}[dtype]
        return torch.from_numpy(np.zeros(shape, np_dtype))
    return torch.zeros(shape, dtype=dtype, device=dev)


#: Test hook: run the CUDA plan (per-segment deposit, per-voxel normalise) on CPU.
_CPU_USE_CUDA_PLAN = False


def voxelize(strands, grid: HairGrid, density: bool = False, device=None) -> VoxelFields:
    """Voxelize strands (world metres, root first) into ``grid``.

    ``strands``: :class:`Strands` or ``(points (P,3), offsets (S+1,))`` tensors (CPU or
    CUDA). Fields are produced on ``device`` (default: the strands' device).
    Returns :class:`VoxelFields` (orientation (D,H,W,3), occupancy (D,H,W) uint8,
    density (D,H,W) float32 in voxel-length units or None)."""
    pts, off = strand_tensors(strands, device, check_finite=False)  # checked by the deposit
    dev = pts.device
    wdev = warp_device(dev)
    D, H, W = grid.shape
    acc = _zeros((D, H, W, 3), dev)
    length = _zeros((D, H, W), dev)
    cpu = wdev == "cpu" and not _CPU_USE_CUDA_PLAN
    if cpu:
        _deposit_cpu(pts, off, grid, acc, length)
    else:
        _deposit_segments(pts, off, grid, acc, length, wdev)
    orientation = acc  # normalised in place
    occupancy = _zeros((D, H, W), dev, torch.uint8)

    def normalize(z0, z1):
        return lambda: wp.launch(_normalize_rows_kernel if cpu else _normalize_kernel,
                                 dim=(z1 - z0, H) if cpu else (z1 - z0, H, W),
                                 inputs=[to_warp(acc[z0:z1], wp.vec3), to_warp(length[z0:z1])],
                                 outputs=[to_warp(acc[z0:z1], wp.vec3), to_warp(occupancy[z0:z1], wp.uint8)],
                                 device=wdev)

    n = max(1, min(int(CPU_THREADS), D)) if cpu else 1
    # disjoint contiguous z slabs: safe on concurrent threads
    run_threads([normalize(D * k // n, D * (k + 1) // n) for k in range(n)])
    return VoxelFields(orientation, occupancy, length if density else None)
