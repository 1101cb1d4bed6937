"""A one-page PNG of the preprocessing result, for eyeballing alignment, mask and maps.

Panels (each 256x256, 3x2): aligned image with the mask outline, the bust's eyes (red
circles) and the detected face landmarks (yellow dots; none when the photo was aligned from
the mask or given aligned),
hair mask, Gabor orientation colour map (hue = 2 theta, brightness = confidence),
confidence, luminance, bust depth (near = bright). The orientation, confidence and
luminance panels are zoomed onto the mask's bounding box.
"""
from __future__ import annotations

import os

import cv2
import numpy as np

from pipeline.photo.orientation import orientation_to_rgb

PANEL = 256


def _gray_rgb(x: np.ndarray, lo=None, hi=None) -> np.ndarray:
    x = np.asarray(x, np.float32)
    lo = float(x.min()) if lo is None else lo
    hi = float(x.max()) if hi is None else hi
    g = np.clip((x - lo) / max(hi - lo, 1e-6), 0, 1)
    g = (g * 255 + 0.5).astype(np.uint8)
    return np.repeat(g[..., None], 3, axis=2)


def _zoom_box(mask: np.ndarray, size: int):
    """Square (x0, y0, side) around the mask's bounding box (10% margin), in ``size`` px."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return 0, 0, size
    side = int(max(xs.max() - xs.min(), ys.max() - ys.min()) * 1.2) + 8
    side = min(max(side, 32), size)
    cx, cy = (xs.max() + xs.min()) // 2, (ys.max() + ys.min()) // 2
    x0 = int(np.clip(cx - side // 2, 0, size - side))
    y0 = int(np.clip(cy - side // 2, 0, size - side))
    return x0, y0, side


def _crop(img: np.ndarray, box, src_size: int) -> np.ndarray:
    f = img.shape[0] / float(src_size)
    x0, y0, side = (int(round(v * f)) for v in box)
    c = img[y0:y0 + side, x0:x0 + side]
    return cv2.resize(c, (PANEL, PANEL), interpolation=cv2.INTER_NEAREST if c.shape[0] < PANEL else cv2.INTER_AREA)


def _label(img: np.ndarray, text: str) -> np.ndarray:
    img = np.ascontiguousarray(img).copy()
    cv2.rectangle(img, (0, 0), (PANEL - 1, 18), (0, 0, 0), -1)
    cv2.putText(img, text, (4, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def render_debug_sheet(inputs) -> np.ndarray:
    """(2*256, 3*256, 3) uint8 RGB sheet of a :class:`pipeline.photo.preprocess.HairInputs`."""
    from pipeline.photo.face import bust_eye_pixels

    img = inputs.image_256.copy()
    cnts, _ = cv2.findContours(inputs.mask_256.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(img, cnts, -1, (0, 255, 0), 1)
    for ex, ey in bust_eye_pixels(PANEL):
        cv2.circle(img, (int(ex), int(ey)), 3, (255, 0, 0), 1)
    face = getattr(inputs, "face", None)
    if face is not None and getattr(face, "landmarks", None) is not None:
        for lx, ly in inputs.to_frame(face.landmarks):
            cv2.circle(img, (int(lx), int(ly)), 1, (255, 255, 0), -1)
    mask = _gray_rgb(inputs.mask_256.astype(np.float32), 0.0, 1.0)
    ori = orientation_to_rgb(inputs.theta_256, inputs.confidence_256, inputs.mask_256)
    conf = _gray_rgb(inputs.confidence_256, 0.0, max(float(inputs.confidence_256.max()), 1e-6))
    lum = _gray_rgb(inputs.luminance_fine, 0.0, 1.0)
    box = _zoom_box(inputs.mask_256, PANEL)
    ori, conf, lum = _crop(ori, box, PANEL), _crop(conf, box, PANEL), _crop(lum, box, PANEL)
    d = inputs.bust_depth_256
    bm = inputs.bust_mask_256
    near = np.where(bm, d, np.nan)
    lo, hi = (float(np.nanmin(near)), float(np.nanmax(near))) if bm.any() else (0.0, 1.0)
    depth = np.where(bm[..., None], 255 - _gray_rgb(np.where(bm, d, hi), lo, hi), 0).astype(np.uint8)
    top = np.concatenate([_label(img, "aligned image + mask, bust eyes"), _label(mask, "hair mask"),
                          _label(ori, "orientation (zoom, hue=2theta)")], axis=1)
    bot = np.concatenate([_label(conf, "confidence (zoom)"), _label(lum, "luminance (fine, zoom)"),
                          _label(depth, "bust depth (near=bright)")], axis=1)
    return np.concatenate([top, bot], axis=0)


def debug_sheet(inputs, path) -> str:
    """Write the debug sheet of ``inputs`` to ``path`` (PNG, atomic); returns the path."""
    sheet = render_debug_sheet(inputs)
    path = os.fspath(path)
    ok, buf = cv2.imencode(".png", cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
    if not ok:
        raise RuntimeError("PNG encoding failed")
    from pipeline.io.atomic import atomic_write

    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with atomic_write(path) as f:
        f.write(buf.tobytes())
    return path
