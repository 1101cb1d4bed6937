"""Photo -> network inputs: align into the grid image frame, hair mask, Gabor orientation,
luminance and bust depth (docs/CONVENTIONS.md section 3).

Pixel convention: continuous pixel coordinates, pixel ``j`` covers ``[j, j+1)`` (centre
``j + 0.5``), x = column, y = row, in the photo and in the grid image frame alike (this
is ``HairGrid.world_to_pixel``'s convention). ``HairInputs.transform`` maps photo pixels
to 256-frame pixels; a frame of ``N`` px is the same map scaled by ``N / 256``.

Luminance: LAB ``L / 100`` of the fine-size aligned image, then stretched inside the hair
mask so its 1st..99th percentiles span [0, 1] (clipped), zero outside the mask.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Dict, List, Optional

import cv2
import numpy as np
import torch

from kernels.grid import HairGrid
from pipeline.photo.face import FaceBox, NoFaceError, alignment_transform, find_face
from pipeline.photo.orientation import encode_orientation, pooled_orientation_map

FRAME_SIZE = 256
MIN_SIDE = 64


class PreprocessError(ValueError):
    """Base class of every preprocessing failure."""


class ImageError(PreprocessError):
    """Not an image, an unreadable file, an unsupported dtype or NaN/inf values."""


class ImageSizeError(PreprocessError):
    """An empty array or an image smaller than ``MIN_SIDE`` px."""


class FaceNotFoundError(PreprocessError, NoFaceError):
    """No face detected (and no transform / aligned input given)."""


class MaskError(PreprocessError):
    """The hair mask is unreadable, of the wrong size or empty."""


@dataclass
class HairInputs:
    """Everything the networks consume, in the grid image frame (rows downward).

    Shapes: ``image_256`` (256,256,3) uint8, ``image_fine`` (F,F,3) uint8, ``mask_256``
    (256,256) / ``mask_fine`` (F,F) bool, ``theta_256`` (256,256) float32 in [0, pi)
    (counter-clockwise as displayed), ``confidence_256`` (256,256) float32,
    ``orientation_256`` (256,256,2) float32 ``(cos 2theta, sin 2theta) * mask``,
    ``luminance_fine`` (F,F) float32 in [0,1] (zero outside the mask),
    ``bust_depth_256`` (256,256) float32 voxel units (D where empty) and
    ``bust_mask_256`` bool, ``transform`` (2,3) float64 photo px -> 256-frame px,
    ``face`` the :class:`FaceBox` used (or None), ``photo`` the original RGB uint8,
    ``mask_photo`` (H,W) bool the hair mask in the photo's pixels, ``mask_source``
    ("user", "segmenter"), ``aligned_by`` ("face", "mask", "transform", "aligned") and
    ``warnings`` (list of ``{"code", "message"}``, :mod:`pipeline.photo.checks`);
    ``theta_fine`` / ``confidence_fine`` (F,F) the unpooled Gabor map when ``F`` is the
    orientation's 2x filtering size (512), else None (the curl estimate reads them)."""

    image_256: np.ndarray
    image_fine: np.ndarray
    mask_256: np.ndarray
    mask_fine: np.ndarray
    theta_256: np.ndarray
    confidence_256: np.ndarray
    orientation_256: np.ndarray
    luminance_fine: np.ndarray
    bust_depth_256: np.ndarray
    bust_mask_256: np.ndarray
    transform: np.ndarray
    face: Optional[FaceBox]
    photo: np.ndarray
    mask_photo: Optional[np.ndarray] = None
    mask_source: str = "user"
    aligned_by: str = "face"
    warnings: List[Dict[str, str]] = field(default_factory=list)
    theta_fine: Optional[np.ndarray] = None
    confidence_fine: Optional[np.ndarray] = None

    @property
    def fine_size(self) -> int:
        return int(self.image_fine.shape[0])

    def to_frame(self, xy) -> np.ndarray:
        """Photo pixel coordinates (..., 2) -> 256-frame pixel coordinates (..., 2)."""
        xy = np.asarray(xy, dtype=np.float64)
        return xy @ self.transform[:, :2].T + self.transform[:, 2]

    def to_photo(self, px_py) -> np.ndarray:
        """256-frame pixel coordinates (..., 2) -> photo pixel coordinates (..., 2)."""
        inv = cv2.invertAffineTransform(self.transform)
        q = np.asarray(px_py, dtype=np.float64)
        return q @ inv[:, :2].T + inv[:, 2]


# ---------------------------------------------------------------- loading
def _read_file(path, flags, what) -> np.ndarray:
    p = os.fspath(path)
    if not os.path.isfile(p):
        raise ImageError(f"{what} file not found: {p}")
    data = np.fromfile(p, dtype=np.uint8)
    img = cv2.imdecode(data, flags) if data.size else None
    if img is None:
        raise ImageError(f"{what} file {p} is not a readable image")
    return img


def load_photo(image) -> np.ndarray:
    """Path / numpy array (RGB, RGBA, gray; uint8, uint16 or float in [0,1]) / PIL image ->
    (H,W,3) uint8 RGB. Raises :class:`ImageError` / :class:`ImageSizeError`."""
    if isinstance(image, (str, os.PathLike)):
        img = _read_file(image, cv2.IMREAD_UNCHANGED, "image")
        if img.ndim == 3 and img.shape[2] == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        elif img.ndim == 3 and img.shape[2] == 4:
            img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGBA)
    elif hasattr(image, "convert") and hasattr(image, "size") and not isinstance(image, np.ndarray):
        img = np.asarray(image.convert("RGB"))  # PIL image
    elif isinstance(image, np.ndarray):
        img = image
    else:
        raise ImageError(f"not an image: expected a path, a numpy array or a PIL image, got {type(image).__name__}")
    if img.size == 0:
        raise ImageSizeError(f"empty image array of shape {img.shape}")
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[..., 0]
    if not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] in (3, 4))):
        raise ImageError(f"not an image: expected (H,W), (H,W,3) or (H,W,4), got shape {img.shape}")
    if min(img.shape[:2]) < MIN_SIDE:
        raise ImageSizeError(f"image too small: {img.shape[1]}x{img.shape[0]} px (need at least {MIN_SIDE} px a side)")
    if img.dtype == np.uint8:
        out = img
    elif img.dtype == np.uint16:
        out = (img.astype(np.float32) / 257.0 + 0.5).astype(np.uint8)
    elif np.issubdtype(img.dtype, np.floating):
        f = img.astype(np.float32)
        if not np.all(np.isfinite(f)):
            raise ImageError("float image contains NaN or inf values")
        if f.min() < -1e-3 or f.max() > 1.0 + 1e-3:
            raise ImageError(f"float image values must lie in [0, 1], got [{f.min():.3g}, {f.max():.3g}]")
        out = (np.clip(f, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    else:
        raise ImageError(f"unsupported image dtype {img.dtype} (use uint8, uint16 or float in [0,1])")
    if out.ndim == 2:
        out = np.repeat(out[..., None], 3, axis=2)
    return np.ascontiguousarray(out[..., :3])


def load_mask(mask, shape) -> np.ndarray:
    """Path / array (bool; integer > 0; float > 0.5; or an image > 127 when read from a
    file) -> (H,W) bool matching ``shape`` (H, W). Raises :class:`MaskError`."""
    if isinstance(mask, (str, os.PathLike)):
        try:
            m = _read_file(mask, cv2.IMREAD_GRAYSCALE, "mask") > 127
        except ImageError as e:
            raise MaskError(str(e)) from None
    else:
        m = np.asarray(mask)
        if m.ndim == 3 and m.shape[2] in (1, 3, 4):
            m = m[..., 0]
        if m.dtype == bool:
            pass
        elif np.issubdtype(m.dtype, np.integer):
            m = m > 0
        elif np.issubdtype(m.dtype, np.floating):
            if not np.all(np.isfinite(m)):
                raise MaskError("mask contains NaN or inf values")
            m = m > 0.5
        else:
            raise MaskError(f"unsupported mask dtype {m.dtype}")
    if m.shape != tuple(shape):
        raise MaskError(f"mask of shape {m.shape} does not match the photo's {tuple(shape)} (H, W)")
    if not m.any():
        raise MaskError("the hair mask is empty")
    return m


# ---------------------------------------------------------------- warping
def _warp(img: np.ndarray, M: np.ndarray, size: int, interp=cv2.INTER_LINEAR) -> np.ndarray:
    """Warp ``img`` by the continuous-pixel 2x3 ``M`` into a ``size`` x ``size`` frame,
    pre-shrinking the source (INTER_AREA) when the map minifies by more than 2x."""
    M = np.asarray(M, np.float64)
    scale = np.sqrt(abs(np.linalg.det(M[:, :2])))
    if scale < 0.5 and interp != cv2.INTER_NEAREST:
        h, w = img.shape[:2]
        f = min(1.0, 2.0 * scale)
        nw, nh = max(1, int(round(w * f))), max(1, int(round(h * f)))
        img = cv2.resize(img, (nw, nh), interpolation=cv2.INTER_AREA)
        M = M @ np.diag([w / nw, h / nh, 1.0])
    # continuous -> OpenCV's integer-centre convention: x_idx = x - 0.5 on both sides
    Mcv = M.copy()
    Mcv[:, 2] = M[:, 2] + M[:, :2] @ np.array([0.5, 0.5]) - 0.5
    return cv2.warpAffine(img, Mcv, (size, size), flags=interp, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def _warp_mask(m: np.ndarray, M: np.ndarray, size: int) -> np.ndarray:
    return _warp(m.astype(np.float32), M, size) > 0.5


def _check_transform(t) -> np.ndarray:
    M = np.asarray(t, dtype=np.float64)
    if M.shape == (3, 3):
        M = M[:2]
    if M.shape != (2, 3) or not np.all(np.isfinite(M)):
        raise PreprocessError(f"transform must be a finite 2x3 matrix (photo px -> 256-frame px), got shape {M.shape}")
    if abs(np.linalg.det(M[:, :2])) < 1e-9:
        raise PreprocessError("transform is singular")
    return M


def luminance_map(image_rgb: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """LAB L/100 of an (N,N,3) uint8 image, stretched over the mask's 1..99th percentiles
    to [0,1], zero outside the mask; (N,N) float32."""
    lab = cv2.cvtColor(image_rgb.astype(np.float32) / 255.0, cv2.COLOR_RGB2LAB)
    return normalize_luminance(lab[..., 0] / 100.0, mask)


def normalize_luminance(L: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Stretch a luminance image (N,N) over the mask's 1..99th percentiles to [0,1], zero
    outside the mask. The one normalisation shared by photos, training renders and the
    training blur: the numpy face of :func:`nets.luminance_aug.normalize_luminance`."""
    from nets.luminance_aug import normalize_luminance as normalize_t  # here: importing nets loads the networks

    L = torch.from_numpy(np.ascontiguousarray(L, np.float32))
    mask = torch.from_numpy(np.ascontiguousarray(mask, bool))
    if tuple(mask.shape) != tuple(L.shape):
        raise ValueError(f"luminance {tuple(L.shape)} and mask {tuple(mask.shape)} differ in shape")
    return normalize_t(L, mask).numpy()


# ---------------------------------------------------------------- main entry
def _alignment(photo: np.ndarray, user_mask, transform, aligned: bool, face_index: int, grid: HairGrid):
    """The photo -> 256-frame transform -> ``(M (2, 3), aligned_by, face or None)``:
    ``aligned`` (the photo is the frame), a given ``transform``, the detected face's eyes,
    or, with a user mask and no face found, the mask alone (``aligned_by="mask"``). A face
    is looked for whenever the transform or the mask is missing (the segmenter needs it)."""
    from pipeline.photo.mask_align import mask_alignment_transform

    H, W = photo.shape[:2]
    face = None
    if aligned:
        if H != W:
            raise ImageError(f"aligned=True needs a square image in the grid frame, got {W}x{H}")
        M, aligned_by = np.array([[FRAME_SIZE / W, 0.0, 0.0], [0.0, FRAME_SIZE / H, 0.0]]), "aligned"
    elif transform is not None:
        M, aligned_by = _check_transform(transform), "transform"
    else:
        M, aligned_by = None, "face"
    if M is None or user_mask is None:  # a transform and a mask need no face
        try:
            face = find_face(photo, face_index)
        except NoFaceError as e:
            if (M is None and user_mask is None) or "face_index" in str(e):
                raise FaceNotFoundError(str(e)) from None
    if M is None:
        if face is not None:
            M = alignment_transform(face, FRAME_SIZE, grid)
        else:
            M, aligned_by = mask_alignment_transform(user_mask, FRAME_SIZE), "mask"
    return M, aligned_by, face


def _automatic_mask(photo: np.ndarray, face, hairseg_weights) -> np.ndarray:
    """The segmenter's hair mask in the photo's pixels (:func:`pipeline.photo.segment.auto_hair_mask`);
    MaskError when the weights fail or it finds no hair."""
    from pipeline.photo.segment import SegmenterError, auto_hair_mask

    try:
        mask = auto_hair_mask(photo, face, weights=hairseg_weights)
    except SegmenterError as e:
        raise MaskError(f"{e}") from None
    if not mask.any():
        raise MaskError("the automatic hair mask found no hair; draw one and pass it with --mask (mask=)")
    return mask


def preprocess(image, mask=None, *, transform=None, aligned: bool = False, face_index: int = 0,
               fine_size: int = 512, device=None, hairseg_weights=None) -> HairInputs:
    """Photo -> :class:`HairInputs`.

    Args:
        image: path, numpy array (RGB/RGBA/gray; uint8 or float in [0,1]) or PIL image.
        mask: optional user hair mask (path or array) in the ORIGINAL photo's pixels; it
            wins over the segmenter's (:func:`pipeline.photo.segment.auto_hair_mask`).
            With a mask and no face found the photo is aligned from the mask
            (:mod:`pipeline.photo.mask_align`) with a ``no_face`` warning.
        transform: optional 2x3 photo px -> 256-frame px (skips face alignment).
        aligned: the image already is the grid image frame (square, any size).
        face_index: which detected face (0 = largest).
        fine_size: size of ``image_fine`` / ``mask_fine`` / ``luminance_fine`` (256, 512, 1024).
        device: torch device for the Gabor filtering (default CPU).
        hairseg_weights: hair-segmenter weights (file or folder; None: the shipped
            ``weights/hairseg.pt``).
    Raises:
        PreprocessError (subclasses ImageError, ImageSizeError, FaceNotFoundError, MaskError).
    """
    from pipeline.photo.checks import input_warnings

    grid = HairGrid.default()
    try:
        fine_size = grid.check_image_size(fine_size)
    except ValueError as e:
        raise PreprocessError(f"fine_size: {e}") from None
    photo = load_photo(image)
    H, W = photo.shape[:2]
    user_mask = load_mask(mask, (H, W)) if mask is not None else None
    M, aligned_by, face = _alignment(photo, user_mask, transform, aligned, face_index, grid)
    mask_source = "user"
    if user_mask is None:
        user_mask, mask_source = _automatic_mask(photo, face, hairseg_weights), "segmenter"
    warnings = input_warnings(user_mask, face, aligned_from_mask=aligned_by == "mask")

    M_fine = M * (fine_size / FRAME_SIZE)
    image_256 = _warp(photo, M, FRAME_SIZE)
    image_fine = image_256 if fine_size == FRAME_SIZE else _warp(photo, M_fine, fine_size)
    mask_256 = _warp_mask(user_mask, M, FRAME_SIZE)
    mask_fine = mask_256 if fine_size == FRAME_SIZE else _warp_mask(user_mask, M_fine, fine_size)
    if not mask_256.any():
        raise MaskError("the hair mask is empty after alignment (it lies outside the grid frame)")

    # the orientation input is filtered at 2x (pipeline.photo.orientation.pooled_orientation_map)
    if fine_size == 2 * FRAME_SIZE:
        image_2x, mask_2x = image_fine, mask_fine
    else:
        image_2x = _warp(photo, M * 2.0, 2 * FRAME_SIZE)
        mask_2x = _warp_mask(user_mask, M * 2.0, 2 * FRAME_SIZE)
    fine_maps: Dict = {}
    theta, conf = pooled_orientation_map(image_2x, mask_256, mask_2x, device=device, fine_maps=fine_maps)
    from pipeline.data.bust import bust_depth_map

    depth, bmask = bust_depth_map(FRAME_SIZE, grid)
    return HairInputs(
        image_256=image_256, image_fine=image_fine, mask_256=mask_256, mask_fine=mask_fine,
        theta_256=theta, confidence_256=conf, orientation_256=encode_orientation(theta, mask_256),
        luminance_fine=luminance_map(image_fine, mask_fine), bust_depth_256=depth, bust_mask_256=bmask,
        transform=M, face=face, photo=photo, mask_photo=user_mask, mask_source=mask_source,
        aligned_by=aligned_by, warnings=warnings,
        theta_fine=fine_maps["theta"] if fine_size == 2 * FRAME_SIZE else None,
        confidence_fine=fine_maps["confidence"] if fine_size == 2 * FRAME_SIZE else None)
