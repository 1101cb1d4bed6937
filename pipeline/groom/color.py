"""Hair colour from the photo: a robust median in CIELAB inside the hair mask.

1. the mask is eroded by ``erode`` pixels (boundary pixels mix hair and background);
   if nothing is left the full mask is used;
2. pixels -> CIELAB (``cv2``, D65; L in [0, 100]);
3. shadows and highlights are trimmed: only pixels whose L lies between the ``trim``
   quantiles of the mask's L are kept;
4. the colour is the per-channel median of (L, a, b) of the kept pixels, back to sRGB.

:func:`strand_colors` gives each clump a small lightness offset around that colour
(deterministic per seed) so the previews and exports show the clump structure in the
photo's hair colour.
"""
from __future__ import annotations

import cv2
import numpy as np


def _lab(rgb01: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(np.ascontiguousarray(rgb01.reshape(-1, 1, 3), np.float32), cv2.COLOR_RGB2Lab).reshape(-1, 3)


def _rgb(lab: np.ndarray) -> np.ndarray:
    out = cv2.cvtColor(np.ascontiguousarray(lab.reshape(-1, 1, 3), np.float32), cv2.COLOR_Lab2RGB).reshape(-1, 3)
    return np.clip(out, 0.0, 1.0)


def estimate_hair_color(image: np.ndarray, mask: np.ndarray, trim=(0.15, 0.85), erode: int = 2) -> np.ndarray:
    """(3,) float32 sRGB in [0,1]: the hair colour of ``image`` (H,W,3) uint8 RGB inside
    ``mask`` (H,W) bool (steps in the module docstring)."""
    img = np.asarray(image)
    m = np.asarray(mask).astype(bool)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"image must be (H, W, 3) uint8 RGB, got {img.shape} {img.dtype}")
    if m.shape != img.shape[:2]:
        raise ValueError(f"mask {m.shape} does not match the image {img.shape[:2]}")
    if not m.any():
        raise ValueError("the hair mask is empty: no pixel to estimate the hair colour from")
    lo, hi = float(trim[0]), float(trim[1])
    if not 0.0 <= lo < hi <= 1.0:
        raise ValueError(f"trim must be quantiles 0 <= lo < hi <= 1, got {trim}")
    if erode > 0:
        k = np.ones((2 * erode + 1, 2 * erode + 1), np.uint8)
        me = cv2.erode(m.astype(np.uint8), k) > 0
        if me.any():
            m = me
    lab = _lab(img[m].astype(np.float32) / 255.0)
    ql, qh = np.quantile(lab[:, 0], [lo, hi])
    keep = (lab[:, 0] >= ql) & (lab[:, 0] <= qh)
    if not keep.any():
        keep[:] = True
    return _rgb(np.median(lab[keep], axis=0)[None])[0].astype(np.float32)


def strand_colors(base: np.ndarray, group_id: np.ndarray, seed: int = 0, spread: float = 4.0) -> np.ndarray:
    """(S,3) float32 sRGB: ``base`` with a per-clump CIELAB lightness offset uniform in
    ``[-spread, spread]`` (L units), the same for every strand of a clump."""
    gid = np.asarray(group_id, np.int64).reshape(-1)
    if gid.size == 0:
        return np.zeros((0, 3), np.float32)
    uniq, inv = np.unique(gid, return_inverse=True)
    rng = np.random.default_rng(seed)
    dl = rng.uniform(-spread, spread, len(uniq))
    lab = np.repeat(_lab(np.asarray(base, np.float32)[None]), len(uniq), axis=0)
    lab[:, 0] = np.clip(lab[:, 0] + dl, 0.0, 100.0)
    return _rgb(lab)[inv].astype(np.float32)
