"""Parallel occupancy pruning of strands (Warp).

1. keep mask, one thread per point: the voxel containing the point is occupied (nearest
   voxel; points outside the grid are outside).
2. one thread per strand counts its output pieces and points:
   - ``mode="cut"``: the strand's prefix up to (excluding) its first outside point;
   - ``mode="split"``: every maximal run of consecutive inside points becomes a strand
     (a strand that leaves the volume and re-enters yields several pieces).
   Pieces with fewer than ``min_points`` points are dropped.
3. exclusive prefix sums (``torch.cumsum``) of the counts give every strand's output
   slots; a second per-strand pass writes the pieces. Order is preserved: pieces appear in
   strand order, and within a strand root to tip.
"""
from __future__ import annotations

import torch
import warp as wp

from .field import check_field, grid_args, nearest_u8, world_to_voxel
from .grid import HairGrid
from .interop import to_warp, torch_stream_scope, warp_device
from .strands import Strands
from .voxelize import strand_tensors

wp.set_module_options({"enable_backward": False})


@wp.kernel
def _keep_kernel(points: wp.array(dtype=wp.vec3), occ: wp.array3d(dtype=wp.uint8),
                 origin: wp.vec3, inv_s: float, D: int, H: int, W: int,
                 keep: wp.array(dtype=wp.uint8)):
    i = wp.tid()
    v = world_to_voxel(points[i], origin, inv_s, H, D)
    keep[i] = wp.uint8(wp.where(nearest_u8(occ, v, D, H, W) != 0, 1, 0))


@wp.kernel
def _count_kernel(offsets: wp.array(dtype=wp.int64), keep: wp.array(dtype=wp.uint8),
                  cut: int, min_points: int,
                  n_pieces: wp.array(dtype=wp.int64), n_points: wp.array(dtype=wp.int64)):
    s = wp.tid()
    lo = int(offsets[s])
    hi = int(offsets[s + 1])
    pieces = int(0)
    total = int(0)
    run = int(0)
    done = int(0)
    for k in range(lo, hi + 1):
        if done == 0:
            inside = False
            if k < hi:
                inside = keep[k] != wp.uint8(0)
            if inside:
                run += 1
            else:
                if run >= min_points and run > 0:
                    pieces += 1
                    total += run
                run = 0
                if cut != 0:
                    done = 1
    n_pieces[s] = wp.int64(pieces)
    n_points[s] = wp.int64(total)


@wp.kernel
def _write_kernel(points: wp.array(dtype=wp.vec3), offsets: wp.array(dtype=wp.int64),
                  keep: wp.array(dtype=wp.uint8), cut: int, min_points: int,
                  piece_base: wp.array(dtype=wp.int64), point_base: wp.array(dtype=wp.int64),
                  out_points: wp.array(dtype=wp.vec3), out_counts: wp.array(dtype=wp.int64)):
    s = wp.tid()
    lo = int(offsets[s])
    hi = int(offsets[s + 1])
    pc = piece_base[s]
    pt = point_base[s]
    run = int(0)
    done = int(0)
    for k in range(lo, hi + 1):
        if done == 0:
            inside = False
            if k < hi:
                inside = keep[k] != wp.uint8(0)
            if inside:
                run += 1
            else:
                if run >= min_points and run > 0:
                    for j in range(run):
                        out_points[pt + wp.int64(j)] = points[k - run + j]
                    out_counts[pc] = wp.int64(run)
                    pc += wp.int64(1)
                    pt += wp.int64(run)
                run = 0
                if cut != 0:
                    done = 1


def _exclusive(x: torch.Tensor) -> torch.Tensor:
    out = torch.zeros_like(x)
    if x.numel() > 1:
        out[1:] = torch.cumsum(x[:-1], 0)
    return out


def prune_strands(strands, occupancy, grid: HairGrid, min_points: int = 2, mode: str = "split",
                  return_tensors: bool = False):
    """Remove strand points outside ``occupancy`` (D,H,W) (see the module docstring).

    ``strands``: :class:`Strands` or ``(points, offsets)`` tensors; runs on the occupancy's
    device. Returns :class:`Strands`, or ``(points (P',3), offsets (S'+1,))`` tensors on that
    device if ``return_tensors``."""
    if mode not in ("split", "cut"):
        raise ValueError(f"mode must be 'split' or 'cut', got {mode!r}")
    min_points = int(min_points)
    if min_points < 1:
        raise ValueError(f"min_points must be >= 1, got {min_points}")
    occ = check_field(occupancy, grid, "occupancy")
    if occ.dim() != 3:
        raise ValueError(f"occupancy must be (D,H,W), got {tuple(occ.shape)}")
    dev = occ.device
    occ = (occ != 0).to(torch.uint8).contiguous()
    pts, off = strand_tensors(strands, dev)
    wdev = warp_device(dev)
    S, P = off.numel() - 1, pts.shape[0]
    cut = int(mode == "cut")
    keep = torch.empty(P, dtype=torch.uint8, device=dev)
    n_pieces = torch.zeros(S, dtype=torch.int64, device=dev)
    n_points = torch.zeros(S, dtype=torch.int64, device=dev)
    origin, inv_s, D, H, W = grid_args(grid)
    w_pts, w_off = to_warp(pts, wp.vec3), to_warp(off)
    with torch_stream_scope(dev):
        if P:
            wp.launch(_keep_kernel, dim=P, inputs=[w_pts, to_warp(occ, wp.uint8), origin, inv_s, D, H, W],
                      outputs=[to_warp(keep, wp.uint8)], device=wdev)
        if S:
            wp.launch(_count_kernel, dim=S, inputs=[w_off, to_warp(keep, wp.uint8), cut, min_points],
                      outputs=[to_warp(n_pieces), to_warp(n_points)], device=wdev)
    piece_base, point_base = _exclusive(n_pieces), _exclusive(n_points)
    total_pieces = int(n_pieces.sum()) if S else 0
    total_points = int(n_points.sum()) if S else 0
    out_points = torch.empty((total_points, 3), dtype=torch.float32, device=dev)
    out_counts = torch.empty(total_pieces, dtype=torch.int64, device=dev)
    if total_pieces:
        with torch_stream_scope(dev):
            wp.launch(_write_kernel, dim=S,
                      inputs=[w_pts, w_off, to_warp(keep, wp.uint8), cut, min_points,
                              to_warp(piece_base), to_warp(point_base)],
                      outputs=[to_warp(out_points, wp.vec3), to_warp(out_counts)], device=wdev)
    offsets = torch.zeros(total_pieces + 1, dtype=torch.int64, device=dev)
    if total_pieces:
        offsets[1:] = torch.cumsum(out_counts, 0)
    if return_tensors:
        return out_points, offsets
    return Strands(out_points.cpu().numpy(), offsets.cpu().numpy())
