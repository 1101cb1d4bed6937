"""Direction fit: the visible hair turned to follow the photo's 2-D orientation.

1. In every hair column whose pooled Gabor confidence reaches :data:`MIN_CONFIDENCE`, the
   first :data:`LAYERS` visible occupied voxels get the direction whose projection is the
   photo's, with the predicted depth component kept (clamped to
   :data:`MAX_DEPTH_COMPONENT`) and the sign of the predicted direction
   (:func:`kernels.photo_fit.lift_directions`).
2. The corrections spread into the rest of the volume by :data:`ITERS` screened Jacobi
   sweeps (each keeps :data:`DECAY` of the neighbours' mean;
   :func:`kernels.photo_fit.diffuse_correction`), so hidden hair bends with the visible hair
   next to it and hair far from it keeps the prediction.
"""
from __future__ import annotations

from typing import Dict, Tuple

import cv2
import numpy as np
import torch

from kernels.photo_fit import diffuse_correction, lift_directions

from .columns import PhotoColumns

#: pooled Gabor confidence (0..1) a column needs before its direction is trusted
MIN_CONFIDENCE = 0.15
#: visible voxels per column set to the photo's direction
LAYERS = 2
#: largest depth component kept in the visible hair: where the photo shows a clear
#: orientation the strands run mostly across the view (0.5: at most 30 degrees out of the
#: image plane); IRHairNet's prediction sometimes points them at the camera
MAX_DEPTH_COMPONENT = 0.5
#: depth component of the turned directions: "surface" (the slope of the visible hair's
#: front surface along the photo direction, where that surface is smooth) or "keep" (the
#: prediction's)
DEPTH = "keep"
#: largest front-depth step (voxels per column) still counted as one smooth surface
MAX_SURFACE_SLOPE = 2.0
#: diffusion sweeps and the share a correction keeps per voxel
ITERS = 24
DECAY = 0.9


def surface_depth_component(front: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """(H, W) world-z component of a unit step along the photo direction on the visible
    front surface, NaN where the surface is not smooth.

    ``front`` (H, W) int is the front voxel of each column (-1: none), smoothed over the
    columns that have one (Gaussian, 1.5 columns); a step ``m = (m_x, m_y)`` (world x, y)
    moves ``(m_x, -m_y)`` columns and ``g . (m_x, -m_y)`` voxels deeper (``g`` the depth
    gradient), so the 3-D direction is ``(m_x, m_y, -g . (m_x, -m_y))`` (world z toward the
    camera), normalised."""
    ok = front >= 0
    f = np.where(ok, front, 0).astype(np.float32)
    w = cv2.GaussianBlur(ok.astype(np.float32), (0, 0), 1.5)
    fs = cv2.GaussianBlur(f, (0, 0), 1.5) / np.maximum(w, 1e-6)
    gy, gx = np.gradient(fs)
    mx, my = direction[..., 0], direction[..., 1]
    step = gx * mx - gy * my
    dz = -step / np.sqrt(1.0 + step * step)
    core = cv2.erode(ok.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    smooth = core & (np.hypot(gx, gy) <= MAX_SURFACE_SLOPE)
    return np.where(smooth, dz, np.nan).astype(np.float32)


def fit_direction(orientation: torch.Tensor, occupancy: torch.Tensor, cols: PhotoColumns, *,
                  min_confidence: float = MIN_CONFIDENCE, layers: int = LAYERS, iters: int = ITERS,
                  decay: float = DECAY, max_dz: float = MAX_DEPTH_COMPONENT, depth: str = DEPTH
                  ) -> Tuple[torch.Tensor, Dict]:
    """(D, H, W, 3) float32 orientation fitted to the photo (module docstring) and counts
    (``fixed_voxels``: voxels set from the photo)."""
    dev = occupancy.device
    zlim = torch.from_numpy(cols.zlim).to(dev)
    sdz = None
    if depth == "surface":
        from kernels.photo_fit import visible_span

        front, _ = visible_span(occupancy, zlim)
        sdz = torch.from_numpy(surface_depth_component(front.cpu().numpy(), cols.direction)).to(dev)
    elif depth != "keep":
        raise ValueError(f"depth must be 'surface' or 'keep', got {depth!r}")
    fixed, delta = lift_directions(orientation, occupancy, zlim, torch.from_numpy(cols.direction).to(dev),
                                   torch.from_numpy(cols.confidence).to(dev), min_confidence, layers,
                                   max_dz, surface_dz=sdz)
    out = diffuse_correction(orientation, occupancy, fixed, delta, iters=iters, decay=decay)
    return out, {"fixed_voxels": int(fixed.sum())}
