"""Alignment from a hair mask alone (no face found): the mask's top and width against the bust.

:func:`measure_mask` reduces a hair mask to three numbers in its own pixels: the top row
(1st percentile of the mask's rows), and the median column and width (2nd..98th percentile
of the columns) of the band from the top down to ``BAND`` x the mask's overall width. The
transform (:func:`mask_alignment_transform`, uniform scale + translation, no rotation) puts
that top, centre and width where the hair masks of face-aligned photos have them in the
256-px grid frame: ``FRAME_TOP``, ``FRAME_CENTER_X``, ``FRAME_WIDTH``: medians over the
ground-truth masks of 585 training photos (the first 250 of LFW train and 400 of Figaro1k
train, those with a detected face) aligned by their eyes (``python bench/bench_photos.py
--calibrate``): top 38 (quartiles 30-44), centre 128.5 (118-139), width 65 (57-83). For
comparison the bust's head top is at row 45.7 and its head is 55 px wide at eye level.
"""
from __future__ import annotations

from typing import Tuple

import numpy as np

BAND = 0.5
#: medians measured on training photos (module docstring); 256-px grid frame
FRAME_TOP = 38.0
FRAME_CENTER_X = 128.0
FRAME_WIDTH = 65.0


def measure_mask(mask: np.ndarray) -> Tuple[float, float, float]:
    """(top, centre_x, width) of an (H,W) bool mask in continuous pixels (module docstring).
    Raises ValueError on an empty mask."""
    ys, xs = np.nonzero(np.asarray(mask, bool))
    if len(ys) == 0:
        raise ValueError("measure_mask: the mask is empty")
    ys = ys + 0.5
    xs = xs + 0.5
    top = float(np.percentile(ys, 1))
    w_all = float(np.percentile(xs, 98) - np.percentile(xs, 2))
    band = ys <= top + max(BAND * w_all, 2.0)
    bx = xs[band]
    width = float(np.percentile(bx, 98) - np.percentile(bx, 2))
    return top, float(np.median(bx)), max(width, 1.0)


def mask_alignment_transform(mask: np.ndarray, size: int = 256) -> np.ndarray:
    """2x3 float64 photo px -> ``size``-frame px: scale and shift putting the mask's
    top / centre / width (:func:`measure_mask`) on the calibrated frame values."""
    top, cx, width = measure_mask(mask)
    f = size / 256.0
    s = FRAME_WIDTH * f / width
    tx = FRAME_CENTER_X * f - s * cx
    ty = FRAME_TOP * f - s * top
    return np.array([[s, 0.0, tx], [0.0, s, ty]], np.float64)
