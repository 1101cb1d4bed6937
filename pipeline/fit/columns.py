"""The photo seen from the grid's voxel columns: mask, occluder depth and 2-D direction.

The preprocessing maps live in the grid's 256-px image frame (:mod:`kernels.grid`); a column
``(y, x)`` of a grid of ``W`` columns covers ``256 / W`` pixels a side (2 x 2 at resolution 1).
:func:`photo_columns` pools them to one value a column:

- ``hair``: at least half the column's pixels are hair (the columns that must show hair);
- ``near_hair``: any pixel of the column, the mask dilated by :data:`CARVE_MARGIN_PX`, is
  hair (columns outside it must show none);
- ``zlim``: the bust's front depth in this grid's voxel units, the nearest over the
  column's pixels (``D`` where no pixel sees the bust): hair behind it is hidden;
- ``direction`` / ``confidence``: the Gabor angle pooled as the confidence-weighted mean of
  ``exp(2i theta)`` (:func:`pipeline.photo.orientation.pool_orientation`), as a unit 2-D
  vector ``(cos theta, sin theta)`` in (world x, world y).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from kernels.grid import HairGrid

#: pixels (256-px frame) the mask is grown by before a column counts as outside the hair;
#: 0: a column with any hair pixel keeps its hair. On 7 real photos (tracer, against the
#: run's mask) 0 rather than 1 px lifted the strands' silhouette IoU on every photo
#: (e.g. 0.77 -> 0.78, 0.75 -> 0.76, 0.86 -> 0.88): on short hair the mask is a thin band
#: and a pixel on each side of it is much of its area
CARVE_MARGIN_PX = 0


@dataclass
class PhotoColumns:
    """Per-column photo facts, all (H, W) of the grid (``direction`` (H, W, 2)).

    Attributes:
        hair: bool, the column is hair in the photo.
        near_hair: bool, some pixel of the column is within the carve margin of hair.
        zlim: float32, occluder (bust) depth in voxel units of the grid; ``D`` for none.
        direction: float32 unit (cos theta, sin theta) of the photo's orientation.
        confidence: float32 in [0, 1], the pooled orientation confidence (0 outside hair).
    """

    hair: np.ndarray
    near_hair: np.ndarray
    zlim: np.ndarray
    direction: np.ndarray
    confidence: np.ndarray


def _to_columns(a: np.ndarray, n: int, reduce: str) -> np.ndarray:
    """(S, S) map -> (n, n): block ``mean`` / ``min`` / ``max`` when ``S > n``, pixel
    repetition when ``S < n``."""
    s = a.shape[0]
    if s == n:
        return a.copy()
    if s > n:
        f = s // n
        b = a.reshape(n, f, n, f)
        return getattr(b, reduce)(axis=(1, 3))
    f = n // s
    return np.repeat(np.repeat(a, f, axis=0), f, axis=1)


def photo_columns(inputs, grid: HairGrid) -> PhotoColumns:
    """The :class:`PhotoColumns` of preprocessed ``inputs``
    (:class:`pipeline.photo.preprocess.HairInputs`) for ``grid``."""
    from pipeline.photo.orientation import pool_orientation

    mask = np.asarray(inputs.mask_256, bool)
    S = mask.shape[0]
    n = grid.W
    if grid.H != n or S % n and n % S:
        raise ValueError(f"the {S}-px maps do not tile the grid's {grid.H}x{grid.W} columns")
    hair = _to_columns(mask.astype(np.float32), n, "mean") >= 0.5
    k = 2 * CARVE_MARGIN_PX + 1
    near = cv2.dilate(mask.astype(np.uint8), np.ones((k, k), np.uint8)) > 0 if k > 1 else mask
    near_hair = _to_columns(near.astype(np.float32), n, "max") > 0
    d1 = grid.at_scale(1).D
    bust = np.asarray(inputs.bust_depth_256, np.float32)
    bust = np.where(bust < d1, bust, np.float32(d1))
    zlim = np.minimum(_to_columns(bust, n, "min") * grid.scale, float(grid.D)).astype(np.float32)
    theta = np.asarray(inputs.theta_256, np.float32)
    conf = np.asarray(inputs.confidence_256, np.float32) * mask
    if S > n:
        theta, conf = pool_orientation(theta, conf, S // n)
    else:
        theta, conf = _to_columns(theta, n, "mean"), _to_columns(conf, n, "mean")
    direction = np.stack([np.cos(theta), np.sin(theta)], axis=-1).astype(np.float32)
    return PhotoColumns(hair=hair, near_hair=near_hair, zlim=zlim, direction=direction,
                        confidence=(conf * hair).astype(np.float32))
