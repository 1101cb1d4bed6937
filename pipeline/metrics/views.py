"""What the input camera sees, and how the hair looks from other sides (HairBench-3D's
hidden-hair F and silhouette IoU).

Frames: the front camera of :class:`kernels.grid.HairGrid` (orthographic along -z, image
over the grid's x-y extent, depth ``vz`` in voxel units). Other views turn the strands by
a yaw (degrees, about the vertical axis through ``pipeline.data.bust.head_center``, as the
previews of ``pipeline.job.preview`` do) and look from the front again.

- :func:`front_surface_depth`: (S, S) depth of the first surface the input view meets:
  the ground-truth strands rasterized at ``S`` (``kernels.raster.rasterize_strands``) and
  the bust (``pipeline.data.bust.bust_depth_map``), whichever is nearer.
- :func:`hidden_points`: a point is hidden when it lies more than ``tol_voxels`` behind
  that surface at its pixel (points outside every silhouette are visible).
- :func:`invisible_f_score`: :func:`pipeline.metrics.strands.strand_f_score` counting
  only hidden points on both sides (ground-truth points the network never saw; predicted
  points in the region the input view cannot see), matched against the whole other set.
- :func:`silhouette_iou`: IoU of the strand masks (no bust) of prediction and ground truth
  after the yaws of :data:`SILHOUETTE_VIEWS` (side from both sides, back), and their mean.
  The camera is orthographic, so opposite views give mirrored masks: the two side IoUs
  are equal (the mean weights side 2 : back 1), and the back mask is the mirrored front
  mask (the input's silhouette, seen on the grown 3-D strands).
"""
from __future__ import annotations

from typing import Dict, Optional, Sequence, Tuple

import numpy as np

from kernels.grid import HairGrid
from kernels.strands import Strands

#: view name -> yaw in degrees (the front view is the input's: not a silhouette metric)
SILHOUETTE_VIEWS = (("side_left", 90.0), ("side_right", -90.0), ("back", 180.0))
#: image size of the hidden-point test (the network's input resolution) and of silhouettes
VIEW_SIZE = 256
#: splat diameter of the silhouette renders in pixels (2.8 mm pixels at 256)
SILHOUETTE_WIDTH_PX = 1.0
#: a point up to this many voxels behind the front surface still counts as visible
HIDDEN_TOL_VOXELS = 1.0


def yaw_matrix(deg: float, center) -> np.ndarray:
    """4x4 rotation by ``deg`` degrees about the vertical axis through ``center`` (3,)."""
    c = np.asarray(center, np.float64)
    a = np.radians(deg)
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    m = np.eye(4)
    m[:3, :3] = R
    m[:3, 3] = c - R @ c
    return m


def _np(t) -> np.ndarray:
    return t.cpu().numpy() if hasattr(t, "cpu") else np.asarray(t)


def front_surface_depth(gt: Strands, grid: Optional[HairGrid] = None, size: int = VIEW_SIZE,
                        bust: bool = True) -> np.ndarray:
    """(size, size) float32 depth (vz voxel units; ``grid.D`` where nothing) of the nearer
    of the ground-truth strands and (with ``bust``) the reference bust in the input view."""
    from kernels.raster import rasterize_strands

    grid = grid or HairGrid.default()
    depth = np.full((size, size), float(grid.D), np.float32)
    if bust:
        from pipeline.data.bust import bust_depth_map

        depth = np.minimum(depth, np.asarray(bust_depth_map(size, grid)[0], np.float32))
    if gt.num_points >= 2:
        r = rasterize_strands(gt.points, gt.offsets, grid, size)
        depth = np.minimum(depth, _np(r.depth).astype(np.float32))
    return depth


def hidden_points(points: np.ndarray, surface_depth: np.ndarray, grid: Optional[HairGrid] = None,
                  tol_voxels: float = HIDDEN_TOL_VOXELS) -> np.ndarray:
    """(N,) bool: world points (N, 3) more than ``tol_voxels`` behind ``surface_depth``
    ((S, S) vz, :func:`front_surface_depth`) at their pixel; points outside the image are
    visible."""
    grid = grid or HairGrid.default()
    size = surface_depth.shape[0]
    q = np.asarray(grid.world_to_pixel(np.asarray(points, np.float64), size))
    ix, iy = np.floor(q[:, 0]).astype(np.int64), np.floor(q[:, 1]).astype(np.int64)
    inside = (ix >= 0) & (ix < size) & (iy >= 0) & (iy < size)
    d = np.full(len(q), np.inf)
    d[inside] = surface_depth[iy[inside], ix[inside]]
    return q[:, 2] > d + tol_voxels


def invisible_f_score(pred, gt: Strands, dist_m: float = 0.004, angle_deg: float = 40.0, *,
                      grid: Optional[HairGrid] = None, size: int = VIEW_SIZE,
                      surface_depth: Optional[np.ndarray] = None, gt_samples=None,
                      device="cpu") -> Dict[str, float]:
    """F-score on the hair the input view does not see: ``{"precision", "recall", "f",
    "counted_pred", "counted_gt", "hidden_gt_share"}`` (shares in [0, 1]).

    ``pred`` / ``gt_samples``: strands or :class:`pipeline.metrics.strands.StrandSamples`
    (``gt_samples`` defaults to ``gt``); ``surface_depth``: a precomputed
    :func:`front_surface_depth` of ``gt``."""
    from pipeline.metrics.strands import BENCH_STEP_M, StrandSamples, strand_f_score

    grid = grid or HairGrid.default()
    surf = front_surface_depth(gt, grid, size) if surface_depth is None else surface_depth
    g = StrandSamples.of(gt if gt_samples is None else gt_samples, BENCH_STEP_M)
    sel = lambda p: hidden_points(p, surf, grid)
    out = strand_f_score(pred, g, dist_m, angle_deg, select=sel, device=device)
    out["hidden_gt_share"] = out["counted_gt"] / max(len(g), 1)
    return out


def silhouette(strands: Strands, yaw_deg: float, grid: Optional[HairGrid] = None, size: int = VIEW_SIZE,
               width_px: float = SILHOUETTE_WIDTH_PX) -> np.ndarray:
    """(size, size) bool strand mask after turning the strands by ``yaw_deg`` degrees
    (``width_px`` splats, as :func:`kernels.raster.rasterize_strands`)."""
    from kernels.raster import rasterize_strands
    from pipeline.data.bust import head_center

    grid = grid or HairGrid.default()
    if strands.num_points < 2:
        return np.zeros((size, size), bool)
    s = strands.transformed(yaw_matrix(yaw_deg, head_center()))
    # an orthographic mask ignores depth: keep turned points inside the grid's depth range,
    # which the rasterizer's z-buffer clips
    z0, z1 = grid.bounds[:, 2]
    p = s.points.copy()
    p[:, 2] = np.clip(p[:, 2], z0 + 1e-4, z1 - 1e-4)
    s = s.with_points(p)
    return _np(rasterize_strands(s.points, s.offsets, grid, size, width_px=width_px).mask).astype(bool)


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two bool masks (1.0 when both are empty)."""
    u = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / u) if u else 1.0


def silhouette_iou(pred: Strands, gt: Strands, views: Sequence[Tuple[str, float]] = SILHOUETTE_VIEWS,
                   grid: Optional[HairGrid] = None, size: int = VIEW_SIZE) -> Dict[str, float]:
    """``{view: IoU, ..., "mean": mean over the views}`` of the strand silhouettes."""
    out = {name: mask_iou(silhouette(pred, yaw, grid, size), silhouette(gt, yaw, grid, size))
           for name, yaw in views}
    out["mean"] = float(np.mean([out[n] for n, _ in views]))
    return out
