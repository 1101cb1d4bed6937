"""Occupancy pruning of implicit-decoder queries (Warp): which voxels a field decoder
needs to be asked about.

A voxel grid ``(D, H, W)`` is cut into blocks of ``stride^3`` voxels; block ``b`` covers
voxels ``b * stride .. b * stride + stride - 1`` along each axis (the last block of an axis
may be partial) and is represented by its *sample voxel*
``min(b * stride + stride // 2, n - 1)`` (:func:`block_samples`).

1. :func:`visual_hull`, one thread per voxel: the voxel is in the hull when its column
   ``(iy, ix)`` is a hair column (the 2-D mask seen along the grid's depth axis; hair
   projects inside its mask) and, when given, the voxel is in ``voxel_mask`` (e.g. the prior
   shell around the bust).
2. :func:`active_blocks`, one thread per block: the block holds at least one hull voxel.
3. the decoder is queried at the sample voxel of every active block (a low-resolution pass).
4. :func:`refine_band`, one thread per voxel: a hull voxel is queried at full resolution
   when a block within ``radius`` blocks of its own (Chebyshev distance, the 3^3 window for
   ``radius=1``) has a sample probability ``>= threshold``; every other voxel is empty.
   With a threshold below the decision threshold and one block of margin this keeps the
   voxels near the occupancy boundary and inside it, and drops the empty space that makes
   most of the hull.
"""
from __future__ import annotations

from typing import Optional

import torch
import warp as wp

from .interop import to_warp, torch_stream_scope, warp_device

wp.set_module_options({"enable_backward": False})


@wp.kernel
def _hull_kernel(cols: wp.array2d(dtype=wp.uint8), vox: wp.array3d(dtype=wp.uint8), use_vox: int,
                 out: wp.array3d(dtype=wp.uint8)):
    z, y, x = wp.tid()
    inside = cols[y, x] != wp.uint8(0)
    if use_vox != 0:
        inside = inside and vox[z, y, x] != wp.uint8(0)
    out[z, y, x] = wp.uint8(wp.where(inside, 1, 0))


@wp.kernel
def _blocks_kernel(hull: wp.array3d(dtype=wp.uint8), stride: int, out: wp.array3d(dtype=wp.uint8)):
    bz, by, bx = wp.tid()
    D = hull.shape[0]
    H = hull.shape[1]
    W = hull.shape[2]
    any_in = int(0)
    for k in range(stride * stride * stride):
        z = bz * stride + k // (stride * stride)
        y = by * stride + (k // stride) % stride
        x = bx * stride + k % stride
        if z < D and y < H and x < W:
            if hull[z, y, x] != wp.uint8(0):
                any_in = 1
    out[bz, by, bx] = wp.uint8(any_in)


@wp.kernel
def _band_kernel(prob: wp.array3d(dtype=wp.float32), hull: wp.array3d(dtype=wp.uint8), stride: int,
                 threshold: float, radius: int, out: wp.array3d(dtype=wp.uint8)):
    z, y, x = wp.tid()
    keep = int(0)
    if hull[z, y, x] != wp.uint8(0):
        Bz = prob.shape[0]
        By = prob.shape[1]
        Bx = prob.shape[2]
        bz = z // stride
        by = y // stride
        bx = x // stride
        n = 2 * radius + 1
        for k in range(n * n * n):
            cz = bz + k // (n * n) - radius
            cy = by + (k // n) % n - radius
            cx = bx + k % n - radius
            if cz >= 0 and cz < Bz and cy >= 0 and cy < By and cx >= 0 and cx < Bx:
                if prob[cz, cy, cx] >= threshold:
                    keep = 1
    out[z, y, x] = wp.uint8(keep)


def _u8(t: torch.Tensor, device) -> torch.Tensor:
    return (torch.as_tensor(t, device=device) != 0).to(torch.uint8).contiguous()


def blocks_shape(shape, stride: int):
    """Block counts ``(Bz, By, Bx)`` of a ``(D, H, W)`` grid (ceil division)."""
    return tuple(-(-int(n) // int(stride)) for n in shape)


def visual_hull(column_mask, depth: int, voxel_mask: Optional[torch.Tensor] = None) -> torch.Tensor:
    """(D, H, W) uint8: voxels whose column is set in ``column_mask`` (H, W) and, when
    given, that are set in ``voxel_mask`` (D, H, W); on ``column_mask``'s device."""
    cols = _u8(column_mask, getattr(column_mask, "device", "cpu"))
    if cols.dim() != 2:
        raise ValueError(f"column_mask must be (H, W), got {tuple(cols.shape)}")
    dev = cols.device
    H, W = cols.shape
    shape = (int(depth), int(H), int(W))
    vox = _u8(voxel_mask, dev) if voxel_mask is not None else torch.zeros((1, 1, 1), dtype=torch.uint8, device=dev)
    if voxel_mask is not None and tuple(vox.shape) != shape:
        raise ValueError(f"voxel_mask must be {shape}, got {tuple(vox.shape)}")
    out = torch.empty(shape, dtype=torch.uint8, device=dev)
    with torch_stream_scope(dev):
        wp.launch(_hull_kernel, dim=shape, inputs=[to_warp(cols, wp.uint8), to_warp(vox, wp.uint8),
                                                   int(voxel_mask is not None)],
                  outputs=[to_warp(out, wp.uint8)], device=warp_device(dev))
    return out


def active_blocks(hull: torch.Tensor, stride: int) -> torch.Tensor:
    """(Bz, By, Bx) uint8: blocks of ``stride^3`` voxels holding at least one voxel of
    ``hull`` (D, H, W)."""
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    h = _u8(hull, hull.device)
    if h.dim() != 3:
        raise ValueError(f"hull must be (D, H, W), got {tuple(h.shape)}")
    out = torch.empty(blocks_shape(h.shape, stride), dtype=torch.uint8, device=h.device)
    with torch_stream_scope(h.device):
        wp.launch(_blocks_kernel, dim=tuple(out.shape), inputs=[to_warp(h, wp.uint8), int(stride)],
                  outputs=[to_warp(out, wp.uint8)], device=warp_device(h.device))
    return out


def block_samples(blocks: torch.Tensor, stride: int, shape) -> torch.Tensor:
    """(K, 3) int64 ``(iz, iy, ix)`` sample voxels of the set blocks of ``blocks``
    (Bz, By, Bx), in flat block order; ``shape`` is the voxel grid's (D, H, W)."""
    b = torch.nonzero(blocks != 0)
    lim = torch.as_tensor([int(n) - 1 for n in shape], device=b.device)
    return torch.minimum(b * int(stride) + int(stride) // 2, lim)


def refine_band(block_prob: torch.Tensor, hull: torch.Tensor, stride: int, threshold: float,
                radius: int = 1) -> torch.Tensor:
    """(D, H, W) uint8: voxels of ``hull`` whose block has a block within ``radius`` blocks
    (Chebyshev) with ``block_prob >= threshold``. ``block_prob`` (Bz, By, Bx) float32: the
    decoder's occupancy probability at each block's sample voxel (0 for inactive blocks)."""
    h = _u8(hull, hull.device)
    p = torch.as_tensor(block_prob, device=h.device).float().contiguous()
    if tuple(p.shape) != blocks_shape(h.shape, stride):
        raise ValueError(f"block_prob must be {blocks_shape(h.shape, stride)} for stride {stride}, "
                         f"got {tuple(p.shape)}")
    if radius < 0:
        raise ValueError(f"radius must be >= 0, got {radius}")
    out = torch.empty(h.shape, dtype=torch.uint8, device=h.device)
    with torch_stream_scope(h.device):
        wp.launch(_band_kernel, dim=tuple(h.shape),
                  inputs=[to_warp(p, wp.float32), to_warp(h, wp.uint8), int(stride), float(threshold), int(radius)],
                  outputs=[to_warp(out, wp.uint8)], device=warp_device(h.device))
    return out
