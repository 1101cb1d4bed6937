"""Automatic hair mask from the learned segmenter (``nets.hairseg``), in the photo's pixels.

1. ``nets.hairseg.segment_hair``: hair probability (H,W) float32 of the whole photo, averaged
   with the mirrored photo's when ``FLIP`` (about 0.06 s more on one CPU thread).
2. Threshold at ``THRESHOLD``, then clear the face's interior when landmarks are known:
   eyes, nose and mouth are never scalp hair (a dark-featured face can look like hair to the
   net). The zone (``face_interior``) is a half-ellipse pair centred on the nose-bottom
   landmark, aligned with the eye line: up to ``FACE_INTERIOR[0]`` interocular distances
   above the eye line, ``FACE_INTERIOR[1]`` below the nose, ``FACE_INTERIOR[2]`` to each side.
3. Keep the connected parts (8-connected) that reach the head zone: an ellipse around the
   face box, centre ``(x + w/2, y + 0.35 h)``, semi-axes ``HEAD_ZONE`` x (w, h), cut off
   below ``y + HEAD_ZONE_BOTTOM h`` (the chin): hair grows from the scalp, so every part of a
   head's hair touches it; hands, other people, hair-coloured background away from the head
   and dark collars under the chin drop out. Without a face: the largest part
   and every part at least ``KEEP_FRACTION`` of its area.
4. Fill holes smaller than ``HOLE_FRACTION`` of the mask's area (specular gaps).

``refine=True`` replaces step 2 by a GrabCut started from the probability
(``pipeline.photo.hairmask.refine_with_grabcut``); ``REFINE_GRABCUT`` is the default, set
from ``bench/bench_photos.py --refine`` on the test splits (``docs/bench/``).

The network is loaded once per weights file (``load_segmenter``) and cached.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Optional

import cv2
import numpy as np

THRESHOLD = 0.5
#: head-zone semi-axes in face-box widths / heights
HEAD_ZONE = (1.0, 1.0)
#: the head zone ends at this many face-box heights below the box's top (1.0: the chin line);
#: on the test splits 1.0 changes the mask IoU by +0.000 (LFW) and +0.0004 (Figaro1k faces)
HEAD_ZONE_BOTTOM = 1.0
KEEP_FRACTION = 0.2
REFINE_GRABCUT = False
#: average the segmenter with its mirrored photo: on the 141 held-out training photos mean
#: IoU 0.776 -> 0.780 (LFW 0.725 -> 0.730, Figaro1k 0.895 -> 0.898); docs/hairseg.md
FLIP = True
HOLE_FRACTION = 0.01
#: face-interior zone in interocular distances: above the eye line, below the nose, half-width
FACE_INTERIOR = (0.35, 1.05, 0.95)

_CACHE: dict = {}


class SegmenterError(RuntimeError):
    """The hair-segmenter weights are missing or unreadable."""


def load_segmenter(weights=None, device="cpu"):
    """The :class:`nets.hairseg.HairSegNet` of ``weights`` (a ``hairseg.pt`` file, a folder
    holding one, or None for the shipped file), cached per file and modification time."""
    from nets.hairseg import load_hairseg
    from pipeline.paths import HAIRSEG_WEIGHTS

    p = Path(weights) if weights is not None else HAIRSEG_WEIGHTS
    if p.is_dir():
        p = p / "hairseg.pt"
    try:
        key = (str(p.resolve()), os.stat(p).st_mtime_ns, str(device))
    except OSError:
        raise SegmenterError(f"hair-segmenter weights not found: {p} (train them with `hdhair train hairseg` "
                             "or pass a hair mask with --mask)") from None
    model = _CACHE.get(key)
    if model is None:
        try:
            model = load_hairseg(p, device)
        except (FileNotFoundError, ValueError) as e:
            raise SegmenterError(f"hair-segmenter weights {p}: {e}") from None
        _CACHE.clear()
        _CACHE[key] = model
    return model


def hair_probability(photo: np.ndarray, model=None, weights=None) -> np.ndarray:
    """(H,W) float32 hair probability in [0,1] of an (H,W,3) uint8 RGB photo."""
    from nets.hairseg import segment_hair

    model = load_segmenter(weights) if model is None else model
    return segment_hair(model, np.ascontiguousarray(photo), flip=FLIP)


def head_zone(shape, face) -> np.ndarray:
    """(H,W) bool ellipse around the face box, above the chin, where the head's hair must reach."""
    H, W = shape
    cx, cy = face.x + 0.5 * face.w, face.y + 0.35 * face.h
    ax, ay = HEAD_ZONE[0] * face.w, HEAD_ZONE[1] * face.h
    X = (np.arange(W) + 0.5 - cx) / ax
    Y = (np.arange(H) + 0.5 - cy) / ay
    zone = (X[None, :] ** 2 + Y[:, None] ** 2) <= 1.0
    zone[max(0, int(np.ceil(face.y + HEAD_ZONE_BOTTOM * face.h))):] = False
    return zone


def face_interior(shape, face) -> np.ndarray:
    """(H,W) bool zone of the eyes, nose and mouth of ``face`` (module docstring, step 2);
    all False when the face has no landmarks."""
    H, W = shape
    if face is None or getattr(face, "landmarks", None) is None:
        return np.zeros((H, W), bool)
    eyes = face.eye_points()
    iod = max(face.interocular, 1.0)
    u = (eyes[1] - eyes[0]) / iod                      # along the eye line, image-right
    v = np.array([-u[1], u[0]])                        # perpendicular, pointing down the face
    c = face.nose
    up = float((c - eyes.mean(0)) @ v) + FACE_INTERIOR[0] * iod
    down, side = FACE_INTERIOR[1] * iod, FACE_INTERIOR[2] * iod
    X, Y = np.meshgrid(np.arange(W) + 0.5 - c[0], np.arange(H) + 0.5 - c[1])
    a = (X * u[0] + Y * u[1]) / side
    b = X * v[0] + Y * v[1]
    b = np.where(b < 0, b / max(up, 1.0), b / down)
    return a * a + b * b <= 1.0


def clean_mask(raw: np.ndarray, face=None) -> np.ndarray:
    """Steps 3-4 of the module docstring on a thresholded (H,W) bool mask."""
    m = np.ascontiguousarray(raw, np.uint8)
    n, lbl, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    if n <= 1:
        return np.zeros(raw.shape, bool)
    areas = stats[1:, cv2.CC_STAT_AREA]
    if face is not None:
        keep = np.unique(lbl[head_zone(raw.shape, face) & (lbl > 0)])
    else:
        keep = 1 + np.nonzero(areas >= KEEP_FRACTION * areas.max())[0]
    out = np.isin(lbl, keep)
    if out.any():
        inv = (~out).astype(np.uint8)
        k, hl, hs, _ = cv2.connectedComponentsWithStats(inv, connectivity=4)
        small = np.nonzero(hs[:, cv2.CC_STAT_AREA] < HOLE_FRACTION * out.sum())[0]
        border = np.unique(np.concatenate([hl[0], hl[-1], hl[:, 0], hl[:, -1]]))
        fill = np.setdiff1d(small, border)
        fill = fill[fill > 0] if len(fill) else fill
        if len(fill):
            out |= np.isin(hl, fill) & (inv > 0)
    return out


def auto_hair_mask(photo: np.ndarray, face=None, *, model=None, weights=None,
                   threshold: float = THRESHOLD, probability: Optional[np.ndarray] = None,
                   refine: Optional[bool] = None) -> np.ndarray:
    """Hair mask (H,W) bool of an (H,W,3) uint8 RGB photo: the segmenter's probability
    thresholded and kept where connected to the head of ``face`` (module docstring).
    ``probability`` skips the network when already computed."""
    img = np.asarray(photo)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"auto_hair_mask needs an (H,W,3) uint8 RGB image, got {img.shape} {img.dtype}")
    prob = hair_probability(img, model, weights) if probability is None else probability
    if REFINE_GRABCUT if refine is None else refine:
        from pipeline.photo.hairmask import refine_with_grabcut

        return clean_mask(refine_with_grabcut(img, prob) & ~face_interior(img.shape[:2], face), face)
    return clean_mask((prob >= threshold) & ~face_interior(img.shape[:2], face), face)
