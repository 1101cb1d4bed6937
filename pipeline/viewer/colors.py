"""Strand colours shared by the 3-D viewer page and the preview PNGs (one source).

Per-strand base colours, (S, 3) float32 sRGB in [0, 1]:

- ``hair``: the estimated hair colour of each strand (groom attribute ``color``), when known;
- ``id``: distinct saturated hues, hue_i = (0.61803398875 i + 0.11 seed) mod 1 (golden ratio),
  HSV saturation 170/255, value 235/255.

:func:`default_strand_colors` is the default of both: ``hair`` when given, else ``id``.
The viewer's other modes are per vertex and computed in its shader from documented formulas:
``direction`` RGB = 0.5 + 0.5 * unit tangent (world frame, root -> tip; the same map as the
orientation-field slices of ``pipeline.job.preview.field_slices``) and ``depth`` (camera
distance, near orange -> far blue). Both the previews and the viewer shade the base colour
by ``0.45 + 0.55 * light`` (light in [0, 1]).
"""
from __future__ import annotations

from typing import Optional

import cv2
import numpy as np

#: colouring modes of the viewer page, in menu order
MODES = ("hair", "id", "direction", "depth")


def strand_id_colors(n: int, seed: int = 0) -> np.ndarray:
    """(n, 3) float32 distinct, saturated colours (golden-ratio hues)."""
    h = (np.arange(n) * 0.61803398875 + 0.11 * seed) % 1.0
    hsv = np.stack([h * 179, np.full(n, 170), np.full(n, 235)], axis=1).astype(np.uint8)[None]
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0].astype(np.float32).reshape(n, 3) / 255.0


def check_strand_colors(color, num_strands: int) -> np.ndarray:
    """``color`` as (S, 3) float32 in [0, 1]; ValueError naming the problem otherwise."""
    c = np.asarray(color, np.float32)
    if c.shape != (num_strands, 3):
        raise ValueError(f"strand colours must have shape ({num_strands}, 3), got {c.shape}")
    if not np.isfinite(c).all() or c.min(initial=0.0) < 0.0 or c.max(initial=0.0) > 1.0:
        raise ValueError("strand colours must be finite sRGB values in [0, 1]")
    return c


def default_strand_colors(num_strands: int, color: Optional[np.ndarray] = None) -> np.ndarray:
    """(S, 3) float32: the hair colour ``color`` (S, 3) when given, else :func:`strand_id_colors`."""
    if color is None:
        return strand_id_colors(num_strands)
    return check_strand_colors(color, num_strands)


def default_mode(color: Optional[np.ndarray]) -> str:
    """Name of the default colouring: ``"hair"`` when a hair colour is known, else ``"id"``."""
    return "id" if color is None else "hair"
