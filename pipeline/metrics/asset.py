"""Asset quality of a strand model against a body: rooting, penetration, lengths.

``asset_metrics(strands, sdf=None, scalp=None) -> dict``:

- ``valid_roots``: fraction of strands whose root lies within :data:`VALID_ROOT_M` (2 mm)
  of the scalp surface; ``root_distance_mm``: median and 95th percentile of that
  distance (unsigned distance to the scalp triangles, Warp BVH query,
  :class:`kernels.surface.SurfaceMesh`);
- ``penetration_points``: fraction of points with SDF < 0; ``penetration_points_0p5mm``:
  fraction more than 0.5 mm inside (SDF < -0.5 mm); ``penetration_strands``: fraction
  of strands with any point SDF < 0; ``penetration_depth_mm_median`` over inside points;
- ``num_strands``, ``num_points``, ``length_m`` (p5, p50, p95, mean).

``sdf``: callable (N,3) float array -> (N,) signed distances in metres (negative inside);
default the reference bust (``pipeline.data.bust.bust_sdf``, Warp). ``scalp``:
``(vertices (V,3), faces (F,3))`` of the scalp surface or a ``SurfaceMesh``; default the
reference bust's scalp patch (``pipeline.groom.scalp.scalp_mesh``).
"""
from __future__ import annotations

from typing import Dict

import numpy as np

from kernels.strands import Strands

VALID_ROOT_M = 0.002
DEEP_M = 0.0005


def _scalp_surface(scalp):
    from kernels.surface import SurfaceMesh

    if scalp is None:
        from pipeline.groom.scalp import scalp_mesh

        return _default_surface(scalp_mesh)
    if isinstance(scalp, SurfaceMesh):
        return scalp
    v, f = scalp
    return SurfaceMesh(v, f)


_surface_cache = {}


def _default_surface(scalp_mesh):
    from kernels.surface import SurfaceMesh

    if "bust" not in _surface_cache:
        _surface_cache["bust"] = SurfaceMesh(*scalp_mesh())
    return _surface_cache["bust"]


def asset_metrics(strands: Strands, sdf=None, scalp=None) -> Dict:
    """Asset numbers of ``strands`` (world metres, root first); see the module docstring."""
    if sdf is None:
        from pipeline.data.bust import bust_sdf as sdf
    S, P = strands.num_strands, strands.num_points
    out: Dict = {"num_strands": int(S), "num_points": int(P)}
    if S == 0 or P == 0:
        raise ValueError("asset_metrics: no strands (or no points) to measure")
    pts = np.ascontiguousarray(strands.points, np.float32)
    d = np.asarray(sdf(pts), np.float64).reshape(-1)
    if d.shape[0] != P:
        raise ValueError(f"sdf returned {d.shape[0]} values for {P} points")
    counts = strands.counts
    nz = counts > 0
    inside = d < 0.0
    any_inside = np.zeros(S, bool)
    any_inside[nz] = np.logical_or.reduceat(inside, strands.offsets[:-1][nz])
    out["penetration_points"] = float(inside.mean())
    out["penetration_points_0p5mm"] = float((d < -DEEP_M).mean())
    out["penetration_strands"] = float(any_inside.mean())
    out["penetration_depth_mm_median"] = float(np.median(-d[inside]) * 1e3) if inside.any() else 0.0
    roots = pts[strands.offsets[:-1][nz]]
    rd = np.full(S, 1.0)  # an empty strand has no root: counted as 1 m away
    rd[nz] = _scalp_surface(scalp).distance(roots, max_distance=1.0).cpu().numpy()
    out["valid_roots"] = float((rd <= VALID_ROOT_M).mean())
    out["root_distance_mm"] = {"median": float(np.median(rd) * 1e3), "p95": float(np.percentile(rd, 95) * 1e3)}
    L = strands.lengths()
    out["length_m"] = {"p5": float(np.percentile(L, 5)), "p50": float(np.median(L)),
                       "p95": float(np.percentile(L, 95)), "mean": float(L.mean())}
    return out
