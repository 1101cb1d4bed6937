"""Summary statistics of a strand set (for ``hdhair info``)."""
from __future__ import annotations

from typing import Dict, Optional

import numpy as np

from kernels.grid import HairGrid
from kernels.strands import Strands


def _stats(x: np.ndarray) -> Dict[str, float]:
    if x.size == 0:
        return {"min": 0.0, "mean": 0.0, "max": 0.0}
    return {"min": float(x.min()), "mean": float(x.mean()), "max": float(x.max())}


def describe(strands: Strands, grid: Optional[HairGrid] = None) -> Dict:
    """JSON-ready summary: ``strands``, ``points``, ``points_per_strand`` {min, mean,
    max}, ``length_m`` {min, mean, max, total} (polyline length, metres),
    ``single_point_strands``, ``empty_strands``, ``bbox`` {min, max} (metres, None when
    empty), ``grid`` (its shape and world bounds), ``inside_fraction`` (fraction of points
    inside the grid box; 0 for no points) and ``fits_grid`` (every point inside)."""
    grid = grid or HairGrid.default()
    counts = strands.counts
    lengths = strands.lengths()
    inside = grid.contains_world(strands.points) if strands.num_points else np.zeros(0, bool)
    bbox = None
    if strands.num_points:
        bb = strands.bbox().astype(np.float64)
        bbox = {"min": bb[0].tolist(), "max": bb[1].tolist()}
    lstats = _stats(lengths)
    lstats["total"] = float(lengths.sum())
    return {
        "strands": strands.num_strands,
        "points": strands.num_points,
        "points_per_strand": _stats(counts.astype(np.float64)),
        "length_m": lstats,
        "single_point_strands": int((counts == 1).sum()),
        "empty_strands": int((counts == 0).sum()),
        "bbox": bbox,
        "grid": {"shape_dhw": list(grid.shape), "bounds_min": grid.bounds[0].tolist(),
                 "bounds_max": grid.bounds[1].tolist()},
        "inside_fraction": float(inside.mean()) if inside.size else 0.0,
        "fits_grid": bool(inside.size and inside.all()),
    }


def format_description(d: Dict) -> str:
    """Human-readable lines for a :func:`describe` dict."""
    pps, L = d["points_per_strand"], d["length_m"]
    lines = [f"strands: {d['strands']}  points: {d['points']}",
             f"points/strand: min {pps['min']:.0f}  mean {pps['mean']:.2f}  max {pps['max']:.0f}"
             f"  (1-point: {d['single_point_strands']}, empty: {d['empty_strands']})",
             f"length (m): min {L['min']:.4f}  mean {L['mean']:.4f}  max {L['max']:.4f}"
             f"  total {L['total']:.3f}"]
    if d["bbox"] is None:
        lines.append("bbox: (no points)")
    else:
        lo, hi = d["bbox"]["min"], d["bbox"]["max"]
        lines.append("bbox (m): min (" + ", ".join(f"{v:.4f}" for v in lo) + ")  max ("
                     + ", ".join(f"{v:.4f}" for v in hi) + ")")
    lines.append(f"inside grid {tuple(d['grid']['shape_dhw'])}: {100 * d['inside_fraction']:.2f}% of points"
                 f"  fits: {'yes' if d['fits_grid'] else 'no'}")
    return "\n".join(lines)
