"""GrabCut hair masks: the old face-box-seeded mask (kept for comparison in
``bench/bench_photos.py --grabcut``) and a GrabCut refinement of the segmenter's probability.

The automatic mask of ``pipeline.photo.preprocess`` is the learned segmenter's
(``pipeline.photo.segment``); neither function here is on that path (the refinement was
measured against the plain segmenter mask in ``bench/bench_photos.py --refine``, see
``docs/bench/``). :func:`auto_hair_mask` segments with OpenCV GrabCut on a crop around the head, scaled so the face box is about
``WORK_FACE_PX`` px wide. Seeds, in face-box units ``(u, v) = ((X - x)/w, (Y - y)/h)``:

- sure hair: a band above the box, ``u in [0.3, 0.7], v in [-0.35, -0.12]``;
- probable hair: an ellipse around the head (centre (0.5, 0.25), semi-axes 1.0 x 0.95)
  and the box sides down to the jaw;
- sure background: the image border, everything outside the crop
  (``u in [-1.4, 2.4], v in [-1.3, 2.8]``), the face's inner/lower skin
  ``u in [0.2, 0.8], v in [0.3, 1.0]``;
- probable background: everything else (neck, shoulders, background).

After GrabCut the face's skin colour (LAB mean +- spread of the inner face region) is
removed inside the face box, the mask is closed/opened, and only connected parts that
touch the sure-hair band are kept.

Limits (the result is a heuristic, pass a user mask for real work):
- needs a detected frontal face; hair far outside the crop (very long hair below about
  2.8 face heights from the box top, wide updos) is cut off;
- hair whose colour matches the background (dark hair on a dark backdrop, blond hair on
  a beige wall) leaks into or loses to the background;
- bald heads, hats, headscarves: the band above the face is assumed to be hair, so a hat
  is segmented as hair and a bald scalp as well;
- hair in front of the face or beard/moustache is not handled (the inner face is forced
  to background); skin-coloured (blond) hair near the face edge can be trimmed;
- one person: other faces and hands are not treated specially.
"""
from __future__ import annotations

import cv2
import numpy as np

WORK_FACE_PX = 64
GRABCUT_ITERS = 4
CROP_U = (-1.4, 2.4)
CROP_V = (-1.3, 2.8)


def _uv_grid(shape, face, sx, sy, x0, y0):
    """Face-box coordinates (u, v) (h,w) of the pixel centres of a crop scaled by (sx, sy)."""
    h, w = shape
    X = (np.arange(w) + 0.5) / sx + x0
    Y = (np.arange(h) + 0.5) / sy + y0
    u = (X - face.x) / face.w
    v = (Y - face.y) / face.h
    return np.meshgrid(u, v, indexing="xy")


def auto_hair_mask(image, face) -> np.ndarray:
    """Hair mask (H,W) bool of an RGB photo ((H,W,3) uint8) given its :class:`FaceBox`.

    See the module docstring for the seeds and the method's limits."""
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"auto_hair_mask needs an (H,W,3) uint8 RGB image, got {img.shape} {img.dtype}")
    H, W = img.shape[:2]
    if face.w <= 0 or face.h <= 0:
        raise ValueError(f"auto_hair_mask: degenerate face box {face}")
    # crop around the head in photo pixels
    cx0 = int(np.clip(np.floor(face.x + CROP_U[0] * face.w), 0, W))
    cx1 = int(np.clip(np.ceil(face.x + CROP_U[1] * face.w), 0, W))
    cy0 = int(np.clip(np.floor(face.y + CROP_V[0] * face.h), 0, H))
    cy1 = int(np.clip(np.ceil(face.y + CROP_V[1] * face.h), 0, H))
    out = np.zeros((H, W), dtype=bool)
    if cx1 - cx0 < 4 or cy1 - cy0 < 4:
        return out
    s = min(1.0, WORK_FACE_PX / float(face.w))
    crop = img[cy0:cy1, cx0:cx1]
    work = cv2.resize(crop, None, fx=s, fy=s, interpolation=cv2.INTER_AREA) if s < 1.0 else crop.copy()
    sy, sx = work.shape[0] / float(cy1 - cy0), work.shape[1] / float(cx1 - cx0)
    u, v = _uv_grid(work.shape[:2], face, sx, sy, cx0, cy0)

    gc = np.full(work.shape[:2], cv2.GC_PR_BGD, np.uint8)
    head = ((u - 0.5) / 1.0) ** 2 + ((v - 0.25) / 0.95) ** 2 <= 1.0
    sides = (v >= -0.1) & (v <= 0.75) & (((u >= -0.25) & (u <= 0.12)) | ((u >= 0.88) & (u <= 1.25)))
    gc[head | sides] = cv2.GC_PR_FGD
    skin = (u >= 0.2) & (u <= 0.8) & (v >= 0.3) & (v <= 1.0)
    gc[skin] = cv2.GC_BGD
    gc[(u >= 0.3) & (u <= 0.7) & (v >= -0.35) & (v <= -0.12)] = cv2.GC_FGD
    b = max(1, int(0.01 * max(H, W) * s))
    border = np.zeros_like(gc, dtype=bool)
    # only the true image border is sure background (a crop edge inside the photo is not)
    if cy0 == 0:
        border[:b] = True
    if cy1 == H:
        border[-b:] = True
    if cx0 == 0:
        border[:, :b] = True
    if cx1 == W:
        border[:, -b:] = True
    gc[border] = cv2.GC_BGD
    if not (gc == cv2.GC_FGD).any():  # face at the very top: no room for hair seeds
        return out
    bgd = np.zeros((1, 65), np.float64)
    fgd = np.zeros((1, 65), np.float64)
    bgr = cv2.cvtColor(work, cv2.COLOR_RGB2BGR)
    # GrabCut's GMM initialisation draws from OpenCV's thread RNG; reseeding it makes the
    # mask a function of the photo alone (seed 0 restores OpenCV's start state)
    cv2.setRNGSeed(0)
    cv2.grabCut(bgr, gc, None, bgd, fgd, GRABCUT_ITERS, cv2.GC_INIT_WITH_MASK)
    m = (gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)

    # remove skin-coloured pixels inside the face box
    lab = cv2.cvtColor(work, cv2.COLOR_RGB2LAB).astype(np.float32)
    ref = lab[skin]
    if len(ref) > 10:
        mu, sd = ref.mean(0), ref.std(0) + 4.0
        z = np.sqrt((((lab - mu) / sd) ** 2).sum(-1))
        in_box = (u >= 0.0) & (u <= 1.0) & (v >= 0.0) & (v <= 1.1)
        m &= ~(in_box & (z < 2.5))

    k = max(3, int(round(0.05 * WORK_FACE_PX)) | 1)
    ker = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
    m = cv2.morphologyEx(m.astype(np.uint8), cv2.MORPH_OPEN, ker)
    m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, ker)
    n, lbl = cv2.connectedComponents(m, connectivity=8)
    seeds = np.unique(lbl[(gc == cv2.GC_FGD) & (m > 0)])
    keep = np.isin(lbl, seeds[seeds > 0])
    full = cv2.resize(keep.astype(np.uint8) * 255, (cx1 - cx0, cy1 - cy0), interpolation=cv2.INTER_LINEAR)
    out[cy0:cy1, cx0:cx1] = full >= 128
    return out


def refine_with_grabcut(image, probability, *, work_side: int = 256, iters: int = 3) -> np.ndarray:
    """GrabCut started from a hair probability (H,W) in [0,1] of an (H,W,3) uint8 RGB photo:
    ``p >= 0.9`` sure hair, ``p <= 0.1`` sure background, the rest probable hair/background
    by ``p >= 0.5``; run on a copy whose longer side is ``work_side`` px. Returns (H,W) bool."""
    img = np.asarray(image)
    prob = np.asarray(probability, np.float32)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8 or prob.shape != img.shape[:2]:
        raise ValueError(f"refine_with_grabcut needs (H,W,3) uint8 and (H,W) probability, got {img.shape}, {prob.shape}")
    H, W = prob.shape
    s = min(1.0, work_side / float(max(H, W)))
    size = (max(1, int(round(W * s))), max(1, int(round(H * s))))
    work = cv2.resize(img, size, interpolation=cv2.INTER_AREA) if s < 1.0 else img.copy()
    p = cv2.resize(prob, size, interpolation=cv2.INTER_AREA) if s < 1.0 else prob
    gc = np.where(p >= 0.5, cv2.GC_PR_FGD, cv2.GC_PR_BGD).astype(np.uint8)
    gc[p >= 0.9] = cv2.GC_FGD
    gc[p <= 0.1] = cv2.GC_BGD
    if not ((gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)).any() or not ((gc == cv2.GC_BGD) | (gc == cv2.GC_PR_BGD)).any():
        return prob >= 0.5
    bgd = np.zeros((1, 65), np.float64)
    fgd = np.zeros((1, 65), np.float64)
    cv2.setRNGSeed(0)
    cv2.grabCut(cv2.cvtColor(work, cv2.COLOR_RGB2BGR), gc, None, bgd, fgd, int(iters), cv2.GC_INIT_WITH_MASK)
    m = ((gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)).astype(np.uint8) * 255
    return cv2.resize(m, (W, H), interpolation=cv2.INTER_LINEAR) >= 128
