"""Face detection with landmarks (dlib) and alignment to the reference bust.

Detection: dlib's HOG frontal-face detector (``dlib.get_frontal_face_detector``, built into
the ``dlib-bin`` wheel) on a copy scaled so its longer side is at most ``DETECT_MAX_SIDE``
px, upsampled once when nothing is found (faces down to about 40 px). Landmarks: dlib's
5-point shape predictor (``shape_predictor_5_face_landmarks.dat`` from the
``face-recognition-models`` package; the model and its training data are CC0): the two
corners of each eye and the bottom of the nose. Both model files come inside the pip
packages; nothing is downloaded. (The 68-point model of the same package is never loaded:
its training data forbids commercial use.)

Coordinates are continuous photo pixels (pixel ``j`` covers ``[j, j+1)``, so a pixel centre
is at ``j + 0.5``), x = column, y = row; dlib's integer pixel-centre coordinates get
``+ 0.5``.

Alignment: a similarity transform (rotation, uniform scale, translation) taking the two
eye centres (the mean of each eye's two corners) onto the bust's eye landmarks
(``pipeline.data.bust.landmarks()`` ``eye_image_left`` / ``eye_image_right``) projected into
the grid image frame; the rotation undoes the head's roll.

Yaw: the nose point's offset from the eye midpoint along the eye line, in interocular
distances (``FaceBox.nose_offset``; 0 for a frontal face). With the bust's nose depth
``NOSE_DEPTH_M`` in front of the eyes and its 64 mm interocular distance this gives a rough
angle, ``FaceBox.yaw_deg = asin(offset * 0.064 / NOSE_DEPTH_M)`` (sign: + when the nose is
image-right of the eye midpoint).
"""
from __future__ import annotations

import importlib.util
import os
from dataclasses import dataclass
from typing import List, Optional, Tuple

import cv2
import numpy as np

DETECT_MAX_SIDE = 1024
#: dlib's 5-point model: points 0-1 and 2-3 are the corners of the two eyes, 4 the nose bottom.
LANDMARK_MODEL = "shape_predictor_5_face_landmarks.dat"
#: detections scoring below this are dropped when a surer one exists (a weak false positive
#: on a patterned background can be larger than the real face)
WEAK_SCORE = 0.3
#: depth of the bust's nose tip in front of its eyes (``bust.landmarks()``), metres.
NOSE_DEPTH_M = 0.031
#: the bust's interocular distance, metres.
BUST_IOD_M = 0.064


class NoFaceError(ValueError):
    """No face was found in the photo."""


class FaceModelError(OSError):
    """dlib or its landmark model file is not installed."""


@dataclass
class FaceBox:
    """A detected face.

    Attributes:
        x, y, w, h: box (top-left corner, size) in photo pixels.
        landmarks: (5, 2) float64 photo pixels: eye corners (0-1, 2-3) and nose bottom (4),
            in dlib's order.
        score: the detector's score (higher = surer).
    """

    x: float
    y: float
    w: float
    h: float
    landmarks: np.ndarray
    score: float = 0.0

    @property
    def center(self) -> Tuple[float, float]:
        return (self.x + 0.5 * self.w, self.y + 0.5 * self.h)

    @property
    def size(self) -> float:
        """Face size in photo pixels: the box's mean side."""
        return 0.5 * (self.w + self.h)

    def eye_points(self) -> np.ndarray:
        """(2, 2) float64 eye centres (image-left first), each the mean of its two corners."""
        lm = np.asarray(self.landmarks, np.float64)
        e = np.stack([lm[0:2].mean(0), lm[2:4].mean(0)])
        return e[np.argsort(e[:, 0], kind="stable")]

    @property
    def nose(self) -> np.ndarray:
        """(2,) float64 the nose-bottom landmark."""
        return np.asarray(self.landmarks[4], np.float64)

    @property
    def interocular(self) -> float:
        """Distance between the eye centres, photo pixels."""
        e = self.eye_points()
        return float(np.hypot(*(e[1] - e[0])))

    @property
    def roll_deg(self) -> float:
        """Angle of the eye line, degrees, clockwise on screen (rows grow downward)."""
        e = self.eye_points()
        d = e[1] - e[0]
        return float(np.degrees(np.arctan2(d[1], d[0])))

    @property
    def nose_offset(self) -> float:
        """Nose offset from the eye midpoint along the eye line, in interocular distances."""
        e = self.eye_points()
        d = e[1] - e[0]
        n = float(np.hypot(*d))
        if n <= 1e-9:
            return 0.0
        return float((self.nose - e.mean(0)) @ (d / n) / n)

    @property
    def yaw_deg(self) -> float:
        """Rough head yaw from :attr:`nose_offset` (module docstring), degrees."""
        s = np.clip(self.nose_offset * BUST_IOD_M / NOSE_DEPTH_M, -1.0, 1.0)
        return float(np.degrees(np.arcsin(s)))

    def to_dict(self) -> dict:
        """JSON-ready summary (box, eyes, nose, roll, yaw)."""
        return {"box_xywh": [float(self.x), float(self.y), float(self.w), float(self.h)],
                "eyes_xy": self.eye_points().tolist(), "nose_xy": self.nose.tolist(),
                "score": float(self.score), "roll_deg": self.roll_deg, "yaw_deg": self.yaw_deg}


_MODELS: dict = {}


def landmark_model_path() -> str:
    """Path of the 5-point model inside the installed ``face-recognition-models`` package
    (found without importing it: its ``__init__`` needs ``pkg_resources``)."""
    spec = importlib.util.find_spec("face_recognition_models")
    if spec is None or not spec.submodule_search_locations:
        raise FaceModelError("the face landmark model is missing: pip install face-recognition-models "
                             "(or pass --aligned / --mask with an explicit transform)")
    p = os.path.join(list(spec.submodule_search_locations)[0], "models", LANDMARK_MODEL)
    if not os.path.isfile(p):
        raise FaceModelError(f"{LANDMARK_MODEL} not found in the face-recognition-models package ({p})")
    return p


def _models():
    if not _MODELS:
        try:
            import dlib
        except ImportError:
            raise FaceModelError("dlib is not installed: pip install dlib-bin") from None
        _MODELS["detector"] = dlib.get_frontal_face_detector()
        _MODELS["predictor"] = dlib.shape_predictor(landmark_model_path())
        _MODELS["dlib"] = dlib
    return _MODELS["dlib"], _MODELS["detector"], _MODELS["predictor"]


def _rgb_u8(image) -> np.ndarray:
    img = np.asarray(image)
    if img.dtype != np.uint8:
        img = np.clip(np.nan_to_num(img.astype(np.float32)) * 255.0 + 0.5, 0, 255).astype(np.uint8)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    if img.ndim != 3 or img.shape[2] < 3:
        raise ValueError(f"detect_faces needs an (H,W) or (H,W,3) image, got shape {np.asarray(image).shape}")
    return np.ascontiguousarray(img[..., :3])


def detect_faces(image, upsample: Optional[int] = None) -> List[FaceBox]:
    """Frontal faces with 5 landmarks in an RGB/gray photo ((H,W[,3]) uint8 or float in
    [0,1]), largest first; [] when none is found (:func:`find_face` raises instead). Weak
    detections (score < ``WEAK_SCORE``) are dropped when a surer one exists.

    ``upsample``: dlib's pyramid upsampling (None: 0, then 1 when nothing was found)."""
    dlib, det, sp = _models()
    img = _rgb_u8(image)
    s = min(1.0, DETECT_MAX_SIDE / float(max(img.shape[:2])))
    small = cv2.resize(img, None, fx=s, fy=s, interpolation=cv2.INTER_AREA) if s < 1.0 else img
    tries = (0, 1) if upsample is None else (int(upsample),)
    rects, scores = [], []
    for up in tries:
        rects, scores, _ = det.run(small, up, 0.0)
        if len(rects):
            break
    faces = []
    for r, sc in zip(rects, scores):
        shape = sp(small, r)
        lm = np.array([[shape.part(i).x + 0.5, shape.part(i).y + 0.5] for i in range(shape.num_parts)],
                      np.float64) / s
        faces.append(FaceBox(r.left() / s, r.top() / s, (r.right() - r.left() + 1) / s,
                             (r.bottom() - r.top() + 1) / s, lm, float(sc)))
    if any(f.score >= WEAK_SCORE for f in faces):
        faces = [f for f in faces if f.score >= WEAK_SCORE]
    faces.sort(key=lambda f: f.w * f.h, reverse=True)
    return faces


NO_FACE_HINT = ("pass --aligned for a photo already in the bust frame, or --mask with a hair mask "
                "(the photo is then aligned from the mask)")


def find_face(image, face_index: int = 0) -> FaceBox:
    """The ``face_index``-th largest face; raises :class:`NoFaceError` (naming ``--aligned``
    and ``--mask``) when there is none or fewer than ``face_index + 1``."""
    faces = detect_faces(image)
    if not faces:
        raise NoFaceError(f"no face found in the photo (dlib HOG frontal-face detector); {NO_FACE_HINT}")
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
    putting the face's eye centres on the bust's eyes (roll undone)."""
    return similarity_from_points(face.eye_points(), bust_eye_pixels(size, grid))
