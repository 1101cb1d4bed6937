"""Outline fit: the hair volume's front projection made to match the hair mask.

1. Visible hair per column (:func:`kernels.photo_fit.visible_span`): the first and last
   occupied voxel in front of the bust.
2. Columns that are hair in the photo but show no hair get a depth range:
   - the front depth and the thickness of the nearest visible hair, spread by normalised
     Gaussian inpainting over widening radii (:func:`inpaint`); where no hair is near, the
     front of the bust's layer or the grid's middle and :data:`PRIOR_THICKNESS`;
   - the range starts at the inpainted front and is the inpainted thickness deep (within
     [:data:`MIN_THICKNESS`, :data:`MAX_THICKNESS`]); where the bust is behind the column
     the range stays in front of its surface, and reaches back to it when the surface lies
     within :data:`MAX_THICKNESS` voxels of the front (hair rests on the body).
   Voxels inside the body never receive hair.
3. Columns outside the (slightly dilated) mask lose their visible voxels; voxels behind the
   bust stay (the head, face or body may hide hair there).
4. Added voxels take their direction from the predicted field next to them
   (:func:`kernels.photo_fit.extend_orientation`); those the field never reaches within
   :data:`EXTEND_REACH` voxels are dropped (no strand could grow into them).

Thicknesses are voxels of the base (x1) grid, scaled with the grid's resolution.
"""
from __future__ import annotations

from typing import Dict, Tuple

import cv2
import numpy as np
import torch

from kernels.grid import HairGrid
from kernels.photo_fit import edit_outline, extend_orientation, visible_span

from .columns import PhotoColumns

#: voxels (x1 grid) an added column is at least / at most deep
MIN_THICKNESS = 2
MAX_THICKNESS = 8
#: depth (voxels, x1) of added hair with no hair nearby to copy from
PRIOR_THICKNESS = 4
#: voxels the predicted directions are carried into added volume at most
EXTEND_REACH = 48
#: inpainting radii (columns, x1 grid)
INPAINT_SIGMAS = (1.5, 3.0, 6.0, 12.0, 24.0)


def inpaint(values: np.ndarray, known: np.ndarray, sigmas=INPAINT_SIGMAS) -> Tuple[np.ndarray, np.ndarray]:
    """Normalised-convolution inpainting of a (H, W) map from its ``known`` pixels.

    Each radius in ``sigmas`` (pixels, smallest first) fills the pixels not yet filled whose
    Gaussian-weighted share of known pixels is at least 1e-3; the value is the weighted mean
    of the known values. Returns ``(filled values float32, filled bool)``; known pixels keep
    their value."""
    v = np.asarray(values, np.float32)
    k = np.asarray(known, bool)
    out = np.where(k, v, 0).astype(np.float32)
    done = k.copy()
    w = k.astype(np.float32)
    vw = out * w
    for s in sigmas:
        if done.all():
            break
        ws = cv2.GaussianBlur(w, (0, 0), s, borderType=cv2.BORDER_CONSTANT)
        vs = cv2.GaussianBlur(vw, (0, 0), s, borderType=cv2.BORDER_CONSTANT)
        ok = (~done) & (ws > 1e-3)
        out[ok] = vs[ok] / ws[ok]
        done |= ok
    return out, done


def column_ranges(front: np.ndarray, back: np.ndarray, cols: PhotoColumns, grid: HairGrid
                  ) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Depth ranges ``(lo, hi)`` (H, W) int32 to add (``lo > hi``: none) and the (H, W) bool
    columns that need hair, from the visible span ``front`` / ``back`` of the predicted
    volume (rule 2 of the module docstring)."""
    s = grid.scale
    has = front >= 0
    need = cols.hair & ~has
    lo = np.ones(front.shape, np.int32)
    hi = np.zeros(front.shape, np.int32)
    if not need.any():
        return lo, hi, need
    zf, ok_f = inpaint(front.astype(np.float32), has)
    th, _ = inpaint((back - front + 1).astype(np.float32), has)
    bust = cols.zlim < grid.D
    # last visible voxel index: z + 0.5 < zlim
    zmax = np.ceil(cols.zlim - 0.5).astype(np.int64) - 1
    zmax = np.minimum(zmax, grid.D - 1)
    t_min, t_max, t_prior = MIN_THICKNESS * s, MAX_THICKNESS * s, PRIOR_THICKNESS * s
    thick = np.where(ok_f, np.clip(np.rint(th), t_min, t_max), t_prior).astype(np.int64)
    front_i = np.where(ok_f, np.rint(zf), np.where(bust, zmax - t_prior + 1, grid.D // 2 - t_prior // 2))
    front_i = front_i.astype(np.int64)
    # bust behind: from the inpainted front (kept in front of the body), back to the body
    # where it lies within t_max, else the inpainted thickness
    lo_b = np.clip(front_i, 0, np.maximum(zmax - t_min + 1, 0))
    hi_b = np.where(zmax - lo_b + 1 <= t_max, zmax, np.minimum(lo_b + thick - 1, zmax))
    lo_f = np.clip(front_i, 0, grid.D - 1)
    hi_f = np.minimum(lo_f + thick - 1, grid.D - 1)
    lo = np.where(need, np.where(bust, lo_b, lo_f), 1).astype(np.int32)
    hi = np.where(need, np.where(bust, hi_b, hi_f), 0).astype(np.int32)
    return lo, hi, need


def growth_block(cols: PhotoColumns, grid: HairGrid) -> np.ndarray:
    """(D, H, W) bool voxels growth must not enter: the visible voxels of the columns outside
    the (dilated) mask. Growth widens the occupancy by a voxel so strands can follow a thin
    layer; without this block that margin puts strands in front of the face and beside the
    hair where the photo shows none (measured on nine photos: silhouette IoU against the
    ground truth 0.654 -> 0.673, every photo up)."""
    z = np.arange(grid.D, dtype=np.float32)[:, None, None] + 0.5
    return (z < cols.zlim[None]) & ~cols.near_hair[None]


def fit_outline(occupancy: torch.Tensor, orientation: torch.Tensor, cols: PhotoColumns, body: torch.Tensor,
                grid: HairGrid, carve: bool = True, add: bool = True
                ) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor, Dict]:
    """Add and carve volume so the front projection follows the mask (module docstring).

    Args:
        occupancy: (D, H, W) uint8 predicted occupancy.
        orientation: (D, H, W, 3) float32 predicted directions (zero where empty).
        cols: the photo's :class:`PhotoColumns` for ``grid``.
        body: (D, H, W) bool voxels inside the bust.
        carve / add: the two halves (both on by default).
    Returns:
        ``(occupancy uint8, orientation float32, added bool, counts)`` on the input's device;
        ``counts`` holds ``added_voxels``, ``carved_voxels``, ``columns_needing_hair``.
    """
    dev = occupancy.device
    occ = (occupancy != 0).to(torch.uint8).contiguous()
    zlim = torch.from_numpy(cols.zlim).to(dev)
    front, back = visible_span(occ, zlim)
    f, b = front.cpu().numpy(), back.cpu().numpy()
    if add:
        lo, hi, need = column_ranges(f, b, cols, grid)
    else:
        lo, hi, need = np.ones(f.shape, np.int32), np.zeros(f.shape, np.int32), np.zeros(f.shape, bool)
    carve_cols = ~cols.near_hair if carve else np.zeros(f.shape, bool)
    out, added = edit_outline(occ, torch.from_numpy(carve_cols).to(dev), zlim, torch.from_numpy(lo).to(dev),
                              torch.from_numpy(hi).to(dev), body.to(dev))
    added = added.bool()
    kept = (out != 0) & ~added
    ori = torch.where(kept[..., None], orientation.to(dev, torch.float32), torch.zeros((), device=dev))
    reached = torch.zeros_like(added)
    if bool(added.any()):
        ori, reached = extend_orientation(ori, kept, added, max_iters=EXTEND_REACH * grid.scale)
        drop = added & ~reached
        out = out.masked_fill(drop, 0)
        ori = ori.masked_fill(drop[..., None], 0.0)
    counts = {"added_voxels": int(reached.sum()),
              "carved_voxels": int(((occ != 0) & (out == 0) & ~added).sum()),
              "columns_needing_hair": int(need.sum())}
    return out.contiguous(), ori.contiguous(), reached, counts
