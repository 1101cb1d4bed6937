"""The measures of the photo fit (``report.json`` ``fit`` section).

- :func:`strand_measures`: the strands' front silhouette (parts behind the bust hidden,
  :func:`pipeline.metrics.image.strand_silhouette`) against the hair mask the run used, as
  IoU / precision / recall, and the HairSale-style angle error of their render against the
  photo's orientation map (:func:`pipeline.metrics.image.image_angle_error`), both in the
  grid's 256-px image frame;
- :func:`field_measures`: the same two for the field itself, per voxel column: the columns
  that show visible hair against the mask's hair columns, and the mean undirected angle
  between the front voxel's projected direction and the photo's, over confident hair
  columns. They cost milliseconds, so every fitted run reports them before and after.
"""
from __future__ import annotations

from typing import Dict

import numpy as np
import torch

from kernels.grid import HairGrid
from kernels.photo_fit import visible_span

from .columns import PhotoColumns
from .direction import MIN_CONFIDENCE


def strand_measures(strands, inputs, grid: HairGrid = HairGrid.default()) -> Dict:
    """``{"silhouette": {iou, precision, recall}, "angle_error_deg"}`` of ``strands``
    against the run's mask and orientation map (module docstring)."""
    from pipeline.metrics.image import image_angle_error, mask_overlap, strand_silhouette

    sil = strand_silhouette(strands, inputs.bust_depth_256, grid.at_scale(1))
    return {"silhouette": mask_overlap(sil, inputs.mask_256),
            "angle_error_deg": image_angle_error(strands, inputs.theta_256, inputs.mask_256)}


def field_measures(occupancy: torch.Tensor, orientation: torch.Tensor, cols: PhotoColumns) -> Dict:
    """``{"silhouette": {iou, precision, recall}, "angle_error_deg"}`` of the field's
    visible front per column (module docstring)."""
    from pipeline.metrics.image import mask_overlap

    zlim = torch.from_numpy(cols.zlim).to(occupancy.device)
    front, _ = visible_span(occupancy, zlim)
    f = front.cpu().numpy()
    shows = f >= 0
    rep = {"silhouette": mask_overlap(shows, cols.hair)}
    sel = shows & cols.hair & (cols.confidence >= MIN_CONFIDENCE)
    if not sel.any():
        rep["angle_error_deg"] = float("nan")
        return rep
    ys, xs = np.nonzero(sel)
    d = orientation[torch.from_numpy(f[ys, xs]).long().to(orientation.device), torch.from_numpy(ys).to(orientation.device),
                    torch.from_numpy(xs).to(orientation.device)].cpu().numpy().astype(np.float64)
    uv = d[:, :2]
    n = np.linalg.norm(uv, axis=1)
    ok = n > 1e-6
    if not ok.any():
        rep["angle_error_deg"] = float("nan")
        return rep
    m = cols.direction[ys, xs].astype(np.float64)
    c = np.abs((uv[ok] / n[ok, None] * m[ok]).sum(1)).clip(0, 1)
    rep["angle_error_deg"] = float(np.degrees(np.arccos(c)).mean())
    return rep
