"""Face detection (OpenCV Haar cascades) and alignment to the reference bust.

Detection: ``haarcascade_frontalface_alt2`` with ``haarcascade_frontalface_default`` as
fallback, run on a copy scaled so its longer side is at most ``DETECT_MAX_SIDE`` px;
eyes from ``haarcascade_eye`` (then ``haarcascade_eye_tree_eyeglasses``) inside the
upper part of each face box. All coordinates are continuous photo pixels (pixel ``j``
covers ``[j, j+1)``, so a pixel centre is at ``j + 0.5``), x = column, y = row.

Alignment: a similarity transform (rotation, uniform scale, translation) taking the two
eye centres of the photo onto the bust's eye landmarks (``pipeline.data.bust.landmarks()``
``eye_image_left`` / ``eye_image_right``) projected into the grid image frame. Without
a usable eye pair the eyes are placed at a fixed position in the Haar box,
``(x + (0.5 -+ EYE_BOX_DX) w, y + EYE_BOX_Y h)``, measured on ``skimage.data.astronaut()``
(alt2 box (178, 69, 92, 92) and its two detected eyes; see ``measure_eye_relation``).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import List, Optional, Tuple

import cv2
import numpy as np

DETECT_MAX_SIDE = 640
#: Eye centres relative to a Haar frontal-face box (fractions of w and h), measured on
#: the astronaut photo: eyes at x = 0.5 -+ 0.236 w, y = 0.356 h.
EYE_BOX_DX = 0.236
EYE_BOX_Y = 0.356


class NoFaceError(ValueError):
    """No face was found in the photo."""


@dataclass
class FaceBox:
    """A detected face: box ``(x, y, w, h)`` in photo pixels (top-left corner, size) and
    ``eyes``: list of eye centres ``(x, y)`` in photo pixels, image-left first; two
    entries when a plausible eye pair was found, else empty."""

    x: float
    y: float
    w: float
    h: float
    eyes: List[Tuple[float, float]] = field(default_factory=list)

    @property
    def center(self) -> Tuple[float, float]:
        return (self.x + 0.5 * self.w, self.y + 0.5 * self.h)

    def eye_points(self) -> np.ndarray:
        """(2, 2) float64 eye centres (image-left first): the detected pair, or the
        fixed box relation when no pair was found."""
        if len(self.eyes) == 2:
            return np.asarray(self.eyes, dtype=np.float64)
        y = self.y + EYE_BOX_Y * self.h
        return np.array([[self.x + (0.5 - EYE_BOX_DX) * self.w, y],
                         [self.x + (0.5 + EYE_BOX_DX) * self.w, y]], dtype=np.float64)


_CASCADES: dict = {}


def _cascade(name: str) -> cv2.CascadeClassifier:
    c = _CASCADES.get(name)
    if c is None:
        c = cv2.CascadeClassifier(cv2.data.haarcascades + name)
        if c.empty():
            raise RuntimeError(f"OpenCV Haar cascade {name!r} could not be loaded from {cv2.data.haarcascades}")
        _CASCADES[name] = c
    return c


def _gray_u8(image) -> np.ndarray:
    img = np.asarray(image)
    if img.dtype != np.uint8:
        img = np.clip(np.nan_to_num(img.astype(np.float32)) * 255.0 + 0.5, 0, 255).astype(np.uint8)
    if img.ndim == 3:
        img = cv2.cvtColor(img[..., :3], cv2.COLOR_RGB2GRAY)
    if img.ndim != 2:
        raise ValueError(f"detect_faces needs an (H,W) or (H,W,3) image, got shape {np.asarray(image).shape}")
    return img


def _eye_pair(gray: np.ndarray, x: int, y: int, w: int, h: int):
    """Best eye pair (2 centres, image-left first) in a face box of ``gray``, or []."""
    y1 = y + int(0.6 * h)
    roi = gray[max(y, 0):y1, max(x, 0):x + w]
    if roi.size == 0:
        return []
    for name in ("haarcascade_eye.xml", "haarcascade_eye_tree_eyeglasses.xml"):
        found = _cascade(name).detectMultiScale(roi, 1.1, 3, minSize=(max(w // 10, 4),) * 2,
                                                maxSize=(max(w // 2, 5),) * 2)
        cands = [(max(x, 0) + ex + ew / 2.0, max(y, 0) + ey + eh / 2.0) for ex, ey, ew, eh in found]
        left = [c for c in cands if c[0] < x + 0.5 * w]
        right = [c for c in cands if c[0] >= x + 0.5 * w]
        best, best_score = None, None
        for a in left:
            for b in right:
                dx, dy = b[0] - a[0], b[1] - a[1]
                dist = np.hypot(dx, dy)
                # plausible: 0.3-0.7 box widths apart, eye line within 25 deg of level
                if not (0.3 * w <= dist <= 0.7 * w) or abs(dy) > np.tan(np.radians(25)) * abs(dx):
                    continue
                score = abs(dist - 0.48 * w) + abs(0.5 * (a[1] + b[1]) - (y + EYE_BOX_Y * h))
                if best_score is None or score < best_score:
                    best, best_score = [a, b], score
        if best is not None:
            return best
    return []


def detect_faces(image) -> List[FaceBox]:
    """Frontal faces in an RGB/gray photo ((H,W[,3]) uint8 or float [0,1]), largest first.

    Returns [] when none is found (see :func:`find_face` for the raising variant)."""
    gray = _gray_u8(image)
    s = min(1.0, DETECT_MAX_SIDE / float(max(gray.shape)))
    small = cv2.resize(gray, None, fx=s, fy=s, interpolation=cv2.INTER_AREA) if s < 1.0 else gray
    small = cv2.equalizeHist(small)
    min_side = max(24, int(0.08 * min(small.shape)))
    boxes = ()
    for name in ("haarcascade_frontalface_alt2.xml", "haarcascade_frontalface_default.xml"):
        boxes = _cascade(name).detectMultiScale(small, 1.1, 5, minSize=(min_side, min_side))
        if len(boxes):
            break
    faces = []
    for bx, by, bw, bh in boxes:
        eyes = [(float(ex / s), float(ey / s)) for ex, ey in _eye_pair(small, int(bx), int(by), int(bw), int(bh))]
        faces.append(FaceBox(float(bx / s), float(by / s), float(bw / s), float(bh / s), eyes))
    faces.sort(key=lambda f: f.w * f.h, reverse=True)
    return faces


def find_face(image, face_index: int = 0) -> FaceBox:
    """The ``face_index``-th largest face; raises :class:`NoFaceError` if there is none
    (or fewer than ``face_index + 1``)."""
    faces = detect_faces(image)
    if not faces:
        raise NoFaceError("no face found in the photo (OpenCV Haar frontal-face cascades); "
                          "pass a transform, a pre-aligned image (aligned=True) or a clearer frontal portrait")
    if not 0 <= int(face_index) < len(faces):
        raise NoFaceError(f"face_index {face_index} requested but only {len(faces)} face(s) found")
    return faces[int(face_index)]


def bust_eye_pixels(size: int = 256, grid=None) -> np.ndarray:
    """(2, 2) float64: the bust's eye landmarks (image-left first) projected into the
    grid image frame of ``size`` px (continuous pixel coordinates)."""
    from kernels.grid import HairGrid
    from pipeline.data.bust import landmarks

    grid = HairGrid.default() if grid is None else grid
    lm = landmarks()
    pts = np.stack([lm["eye_image_left"], lm["eye_image_right"]])
    return np.asarray(grid.world_to_pixel(pts, size))[:, :2].astype(np.float64)


def similarity_from_points(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """2x3 similarity matrix mapping the two points ``src`` (2,2) exactly onto ``dst``."""
    src = np.asarray(src, np.float64)
    dst = np.asarray(dst, np.float64)
    vs, vd = src[1] - src[0], dst[1] - dst[0]
    ns = float(vs @ vs)
    if ns <= 1e-12:
        raise ValueError("similarity_from_points: the two source points coincide")
    # complex ratio vd / vs = a + ib -> [[a, -b], [b, a]]
    a = (vd[0] * vs[0] + vd[1] * vs[1]) / ns
    b = (vd[1] * vs[0] - vd[0] * vs[1]) / ns
    R = np.array([[a, -b], [b, a]])
    t = dst[0] - R @ src[0]
    return np.concatenate([R, t[:, None]], axis=1)


def alignment_transform(face: FaceBox, size: int = 256, grid=None) -> np.ndarray:
    """2x3 float64 similarity from photo pixels to the grid image frame of ``size`` px,
    putting the face's eyes (detected, or from the box relation) on the bust's eyes."""
    return similarity_from_points(face.eye_points(), bust_eye_pixels(size, grid))


def measure_eye_relation(image) -> Tuple[float, float]:
    """(dx, y) of the detected eye pair relative to the largest face box: eyes at
    ``x + (0.5 -+ dx) w`` and ``y + y_rel h`` (how EYE_BOX_DX / EYE_BOX_Y were set)."""
    f = find_face(image)
    if len(f.eyes) != 2:
        raise NoFaceError("no eye pair detected in the largest face")
    e = np.asarray(f.eyes)
    return float((e[1, 0] - e[0, 0]) / (2 * f.w)), float((e[:, 1].mean() - f.y) / f.h)
