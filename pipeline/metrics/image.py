"""Metrics of strands against the photo's 2-D orientation map (docs/CONVENTIONS.md section 5).

- :func:`image_orientation_l1`: the paper's real-image metric: mean L1 distance between the
  unit 2-D projection of each strand point's growth direction and the unit 2-D direction
  of the input orientation map at that point's pixel (sign-free: the smaller of the two
  sign choices), over visible points (front-most layer) whose pixel lies inside the mask.
- :func:`image_angle_error`: HairSale-style mean angle (degrees, in [0, 90]) between the
  rendered front-most strand direction and the image's 2-D orientation, over pixels inside
  both the hair mask and the strands' render.
"""
from __future__ import annotations

import hashlib
import threading
from typing import Tuple

import numpy as np

from kernels.grid import HairGrid
from kernels.strands import Strands

_render_lock = threading.Lock()
_last_render: dict = {}  # key -> StrandRender of the last front render (one entry)


def front_render(strands: Strands, grid: HairGrid, size: int, device="cpu"):
    """:func:`kernels.raster.rasterize_strands` of ``strands`` at its defaults (a 1-px
    splat, no occluder) as a ``StrandRender`` on CPU. The last one is kept, keyed by the
    strands' bytes, grid, size and device: a run's report scores the same strands with
    several metrics (orientation L1, angle error, the fit's measures), each of which used
    to render them again. The z-buffer is deterministic, so a kept render is the one a new
    call would make. Treat it as read-only."""
    from kernels.raster import rasterize_strands

    h = hashlib.blake2b(digest_size=16)
    for a in (strands.points, strands.offsets):
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype}{a.shape}".encode())
        h.update(memoryview(a).cast("B"))
    key = (h.hexdigest(), grid.scale, tuple(grid.shape), float(grid.voxel_size), int(size), str(device))
    with _render_lock:
        hit = _last_render.get(key)
    if hit is not None:
        return hit
    p, o = strands.to_torch(device)
    r = rasterize_strands(p, o, grid, size)
    r = type(r)(*(t.cpu() for t in r))
    with _render_lock:
        _last_render.clear()
        _last_render[key] = r
    return r


def _check_map(theta: np.ndarray, mask: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    theta = np.asarray(theta, dtype=np.float64)
    mask = np.asarray(mask, dtype=bool)
    if theta.ndim != 2 or theta.shape[0] != theta.shape[1] or mask.shape != theta.shape:
        raise ValueError(f"orientation map and mask must be equal square 2-D arrays, got {theta.shape} and {mask.shape}")
    if not np.isfinite(theta[mask]).all():
        raise ValueError("orientation map has non-finite angles inside the mask")
    return theta, mask


def image_orientation_l1(strands: Strands, theta: np.ndarray, mask: np.ndarray,
                         grid: HairGrid = HairGrid.default(), visible_only: bool = True,
                         visible_voxels: float = 0.25) -> float:
    """Mean sign-free L1 distance between projected growth directions and the map.

    Args:
        strands: world-frame strands.
        theta: (N, N) undirected angles in [0, pi), CCW from +x as displayed, in the grid's
            image frame of size N.
        mask: (N, N) hair mask.
        visible_only: count only points the camera sees: within ``visible_voxels`` (voxel
            units of depth) of the front-most strand depth at their pixel (the image only
            shows those; hidden layers run in other directions).
    Returns:
        the mean over strand points that project inside the mask with a non-degenerate
        2-D direction; NaN when there is none.
    """
    theta, mask = _check_map(theta, mask)
    n = theta.shape[0]
    if strands.num_points == 0:
        return float("nan")
    t = strands.tangents().astype(np.float64)
    uv = t[:, :2]  # (world x, world y) = screen right, screen up
    norm = np.linalg.norm(uv, axis=1)
    q = grid.world_to_pixel(strands.points.astype(np.float64), n)
    ix, iy = np.floor(q[:, 0]).astype(np.int64), np.floor(q[:, 1]).astype(np.int64)
    ok = (norm > 1e-6) & (ix >= 0) & (ix < n) & (iy >= 0) & (iy < n)
    ok[ok] &= mask[iy[ok], ix[ok]]
    if visible_only and ok.any():
        front = front_render(strands, grid, n).depth.numpy().astype(np.float64)
        ok[ok] &= q[ok, 2] <= front[iy[ok], ix[ok]] + visible_voxels
    if not ok.any():
        return float("nan")
    u = uv[ok] / norm[ok, None]
    th = theta[iy[ok], ix[ok]]
    m = np.stack([np.cos(th), np.sin(th)], axis=1)
    l1 = np.minimum(np.abs(u - m).sum(1), np.abs(u + m).sum(1))
    return float(l1.mean())


def angle_between_maps(theta_a: np.ndarray, theta_b: np.ndarray, mask: np.ndarray,
                       median: bool = False) -> float:
    """Mean (or ``median``) undirected angle in degrees ([0, 90]) between two angle maps
    over ``mask``; NaN for an empty mask."""
    d = np.abs(np.asarray(theta_a, np.float64) - np.asarray(theta_b, np.float64)) % np.pi
    d = np.minimum(d, np.pi - d)
    mask = np.asarray(mask, bool)
    if not mask.any():
        return float("nan")
    deg = np.degrees(d[mask])
    return float(np.median(deg) if median else deg.mean())


def image_angle_error(strands: Strands, theta: np.ndarray, mask: np.ndarray,
                      grid: HairGrid = HairGrid.default(), device="cpu") -> float:
    """HairSale-style angular error (degrees) of the strands' front-view render vs the map."""
    theta, mask = _check_map(theta, mask)
    n = theta.shape[0]
    if strands.num_points == 0:
        return float("nan")
    r = front_render(strands, grid, n, device)
    d2 = r.dir2d.numpy().astype(np.float64)
    rmask = r.mask.numpy().astype(bool) & mask
    rtheta = np.arctan2(d2[..., 1], d2[..., 0]) % np.pi
    return angle_between_maps(rtheta, theta, rmask)


def mask_overlap(pred: np.ndarray, ref: np.ndarray) -> dict:
    """IoU / precision / recall of a bool mask ``pred`` against ``ref`` (same shape). An
    empty prediction has precision 0 unless ``ref`` is empty too (then 1); likewise recall."""
    pred, ref = np.asarray(pred, bool), np.asarray(ref, bool)
    if pred.shape != ref.shape:
        raise ValueError(f"masks of different shapes {pred.shape} and {ref.shape}")
    tp = int(np.count_nonzero(pred & ref))
    npred, nref = int(np.count_nonzero(pred)), int(np.count_nonzero(ref))
    union = npred + nref - tp
    return {"iou": tp / union if union else 1.0,
            "precision": tp / npred if npred else (1.0 if nref == 0 else 0.0),
            "recall": tp / nref if nref else (1.0 if npred == 0 else 0.0)}


#: splat diameter (px of the 256 frame) of the strands' silhouette
SILHOUETTE_WIDTH_PX = 1.5


def strand_silhouette(strands: Strands, occluder_depth, grid: HairGrid = HairGrid.default(),
                      size: int = 256, width_px: float = SILHOUETTE_WIDTH_PX) -> np.ndarray:
    """(size, size) bool front view of ``strands`` in the grid's image frame, the parts behind
    ``occluder_depth`` ((size, size) vz, e.g. the bust depth of the preprocessing) hidden."""
    from kernels.raster import rasterize_strands

    r = rasterize_strands(strands.points, strands.offsets, grid, size, width_px=width_px,
                          occluder_depth=np.asarray(occluder_depth, np.float32))
    return r.mask.cpu().numpy().astype(bool)
