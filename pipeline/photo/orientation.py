"""2D hair orientation from a photo: a Gabor filter bank (Paris et al. 2004).

Conventions (docs/ARCHITECTURE.md): ``theta`` is an *undirected* angle in ``[0, pi)``
measured counter-clockwise from the image's +x axis **as displayed** (rows grow
downward, so a direction ``(dx, dy_rows)`` has ``theta = atan2(-dy_rows, dx) mod pi``;
a strand running bottom-left -> top-right has ``theta = pi/4``).

Filter bank (docs/CONVENTIONS.md section 3): ``n_orient`` orientations over ``[0, pi)``, real Gabor
kernels 17x17 from ``cv2.getGaborKernel`` with sigma 1.8 (across the strand), gamma 0.75
(so sigma 2.4 along the strand), lambda 4, psi 0, applied after a DoG(0.4, 10) band-pass.
OpenCV's ``theta_cv`` is the wave *normal* measured in the row-down frame; the strand
direction it detects is ``theta_cv + 90 deg`` in that frame, which as displayed is
``theta = (pi/2 - theta_cv) mod pi``. The bank is indexed by the display angle
``theta_i = i * pi / n_orient`` and each kernel is built with ``theta_cv = pi/2 - theta_i``.

Orientation = argmax over the bank of ``F = |response|``.
Confidence (Paris 2004, *variance form*): ``V = sum_i d(theta_i, theta_max)^2 F_i / sum_i F_i``
with ``d`` the undirected angular distance in radians; reported as
``confidence = clip(1 - V / V_iso, 0, 1)`` with ``V_iso = pi^2 / 12`` the variance of an
isotropic (flat) response, so 1 means a single clean orientation and 0 means none.
Refinement (``refine`` passes feeding the confidence back in): the response stack is
replaced by its confidence-weighted normalised convolution
``F_i <- G_s * (c F_i) / G_s * c`` (Gaussian ``s = refine_sigma`` px) and theta and
confidence are recomputed, so reliable pixels vote for their neighbours. (Chai et al.
2012 instead re-filter the confidence map as a new input image; measured here, that
breaks on uniform textures: 45-70 deg median error on clean stripes after one pass,
against 0.5 deg for this form, which also lowers the error under noise.) With a mask,
the DoG runs on the whole image and the bank and refinement on the mask's bounding box
plus the filters' reach, which gives the same values inside the mask.

Filtering is one batched FFT convolution in torch (CPU, or CUDA with ``device``).

The network's orientation input (:func:`pooled_orientation_map`, used by both the photo
preprocessing and the training renders) is filtered at twice its resolution (the grid
frame's 512 px for the 256 px input) and pooled 2x2: at 256 px a strand is sub-pixel and
the 17 px bank sees clumps, not strands. On the 7 held-out synthetic renders (seed 9000)
the median error against the true projected strand direction fell from 4.9-34.8 deg by
style (18.9 on average) at 256 px to 3.6-17.2 deg (11.8) this way
(``input_angle_error_deg`` of ``scripts/orientation_breakdown.py``).
"""
from __future__ import annotations

from functools import lru_cache
from typing import Optional

import cv2
import numpy as np
import torch

GABOR_KSIZE = 17
GABOR_SIGMA = 1.8
GABOR_GAMMA = 0.75
GABOR_LAMBDA = 4.0
DOG_SIGMAS = (0.4, 10.0)
_PAD = GABOR_KSIZE // 2
REFINE_SIGMA = 1.5
#: the network's orientation input is filtered at this many times its resolution
POOL_FACTOR = 2


def _as_gray(image) -> np.ndarray:
    """(H,W) / (H,W,3|4) uint8 or float [0,1] -> (H,W) float32 gray in [0,1]."""
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] in (3, 4):
        img = img[..., :3]
        if img.dtype == np.uint8:
            img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
        else:
            img = img.astype(np.float32) @ np.array([0.299, 0.587, 0.114], np.float32)
    if img.ndim != 2:
        raise ValueError(f"orientation_map needs an (H,W) or (H,W,3) image, got shape {img.shape}")
    if img.shape[0] < 2 or img.shape[1] < 2:
        raise ValueError(f"orientation_map: image too small {img.shape}")
    if img.dtype == np.uint8:
        return img.astype(np.float32) / 255.0
    img = img.astype(np.float32)
    if not np.all(np.isfinite(img)):
        raise ValueError("orientation_map: image contains NaN or inf")
    return img


def dog(gray: np.ndarray, sigmas=DOG_SIGMAS) -> np.ndarray:
    """Difference-of-Gaussians band-pass: ``G_s0 * I - G_s1 * I`` (reflected borders)."""
    a = cv2.GaussianBlur(gray, (0, 0), sigmas[0], borderType=cv2.BORDER_REFLECT)
    b = cv2.GaussianBlur(gray, (0, 0), sigmas[1], borderType=cv2.BORDER_REFLECT)
    return a - b


def bank_angles(n_orient: int) -> np.ndarray:
    """Display angles ``theta_i = i * pi / n`` (n,) float64 of the bank's kernels."""
    return np.arange(n_orient) * (np.pi / n_orient)


@lru_cache(maxsize=8)
def gabor_bank(n_orient: int = 180) -> np.ndarray:
    """(n_orient, 17, 17) float32 real Gabor kernels; kernel i detects strands at
    display angle ``theta_i`` (see module docstring for the OpenCV angle conversion)."""
    ks = [
        cv2.getGaborKernel((GABOR_KSIZE, GABOR_KSIZE), GABOR_SIGMA, np.pi / 2 - t,
                           GABOR_LAMBDA, GABOR_GAMMA, 0.0, ktype=cv2.CV_64F)
        for t in bank_angles(n_orient)
    ]
    return np.stack(ks).astype(np.float32)


def _bank_spectrum(n_orient: int, shape, device) -> torch.Tensor:
    """rfft2 of the bank zero-padded to ``shape`` (H, W) with each kernel centred at (0, 0):
    (n_orient, H, W // 2 + 1) complex64.

    A 17x17 kernel's DFT is two small DFT-matrix products, ``E_H K E_W``, with
    ``E_H[u, r] = exp(-2 pi i u (r - 8) / H)``; exact like the FFT of the padded kernels
    and about 4x cheaper at crop sizes (the crop, so the shape, changes with each mask, and
    the spectra are too large to keep many)."""
    key = (n_orient, tuple(shape), str(device))
    spec = _SPEC_CACHE.get(key)
    if spec is None:
        h, w = (int(x) for x in shape)
        off = torch.arange(-_PAD, _PAD + 1, dtype=torch.float64)
        e_h = torch.exp((-2j * np.pi / h) * torch.arange(h, dtype=torch.float64)[:, None] * off[None, :])
        e_w = torch.exp((-2j * np.pi / w) * off[:, None] * torch.arange(w // 2 + 1, dtype=torch.float64)[None, :])
        k = torch.from_numpy(gabor_bank(n_orient)).to(device=device, dtype=torch.complex64)
        spec = e_h.to(device=device, dtype=torch.complex64) @ k @ e_w.to(device=device, dtype=torch.complex64)
        if len(_SPEC_CACHE) > 8:
            _SPEC_CACHE.clear()
        _SPEC_CACHE[key] = spec
    return spec


_SPEC_CACHE: dict = {}


def gabor_responses(gray: np.ndarray, n_orient: int = 180, device=None) -> torch.Tensor:
    """|Gabor response| (n_orient, H, W) float32 tensor of a DoG-filtered image.

    The kernels are even (point-symmetric), so correlation equals convolution."""
    dev = torch.device(device) if device is not None else torch.device("cpu")
    h, w = gray.shape
    padded = cv2.copyMakeBorder(gray, _PAD, _PAD, _PAD, _PAD, cv2.BORDER_REFLECT)
    x = torch.from_numpy(np.ascontiguousarray(padded)).to(dev)
    spec = _bank_spectrum(n_orient, padded.shape, dev)
    resp = torch.fft.irfft2(torch.fft.rfft2(x)[None] * spec, s=padded.shape)
    return resp[:, _PAD:_PAD + h, _PAD:_PAD + w].abs_()


@lru_cache(maxsize=8)
def _d2_table(n: int) -> np.ndarray:
    """(n, n) float32: ``d(theta_i, theta_j)^2`` in rad^2 (undirected distance)."""
    k = np.arange(n)
    off = np.abs(k[:, None] - k[None, :])
    d = np.minimum(off, n - off) * (np.pi / n)
    return (d * d).astype(np.float32)


def _argmax_confidence(F: torch.Tensor):
    """F (n,H,W) -> (theta (H,W), confidence (H,W)) with the variance-form confidence."""
    n, h, w = F.shape
    flat = F.reshape(n, h * w)
    imax = torch.max(flat, dim=0).indices  # the first maximum, as argmax; 2x faster on CPU
    d2 = torch.from_numpy(_d2_table(n)).to(F.device)
    weighted = torch.gather(d2 @ flat, 0, imax[None])[0]  # sum_i d(i, imax)^2 F_i
    var = weighted / flat.sum(dim=0).clamp_min(1e-12)
    conf = (1.0 - var / (np.pi ** 2 / 12.0)).clamp_(0.0, 1.0)
    theta = imax.to(torch.float32) * (np.pi / n)
    return theta.reshape(h, w), conf.reshape(h, w)


def _gauss_blur_stack(x: torch.Tensor, sigma: float) -> torch.Tensor:
    """Separable Gaussian blur of a (n,H,W) float32 stack, reflected borders."""
    r = max(1, int(np.ceil(3 * sigma)))
    g = cv2.getGaussianKernel(2 * r + 1, sigma).astype(np.float32).reshape(1, -1)
    n, h, w = x.shape
    if x.device.type == "cpu":  # one tall cv2 image per axis: rows never mix channels
        a = x.contiguous().numpy().reshape(n * h, w)
        a = cv2.filter2D(a, -1, g, borderType=cv2.BORDER_REFLECT_101)
        a = np.ascontiguousarray(a.reshape(n, h, w).transpose(0, 2, 1)).reshape(n * w, h)
        a = cv2.filter2D(a, -1, g, borderType=cv2.BORDER_REFLECT_101)
        return torch.from_numpy(np.ascontiguousarray(a.reshape(n, w, h).transpose(0, 2, 1)))
    k = torch.from_numpy(g).to(x.device)
    y = torch.nn.functional.pad(x[:, None], (r, r, r, r), mode="reflect")
    y = torch.nn.functional.conv2d(y, k.view(1, 1, 1, -1))
    y = torch.nn.functional.conv2d(y, k.view(1, 1, -1, 1))
    return y[:, 0]


def orientation_map(image, mask=None, *, n_orient: int = 180, refine: int = 2, device=None,
                    refine_sigma: float = REFINE_SIGMA):
    """Gabor orientation map of a photo.

    Args:
        image: (H,W) gray or (H,W,3|4) RGB(A); uint8 or float in [0,1].
        mask: optional (H,W) bool; confidence (and theta) are zero outside it.
        n_orient: number of bank orientations over [0, pi).
        refine: refinement passes fed with the previous confidence (0 = single pass).
        device: torch device for the filtering (default CPU).
        refine_sigma: Gaussian radius (px) of the confidence-weighted aggregation.
    Returns:
        theta (H,W) float32 in [0, pi), counter-clockwise from +x as displayed;
        confidence (H,W) float32 in [0, 1] (see module docstring).
    """
    if int(n_orient) < 4:
        raise ValueError(f"n_orient must be >= 4, got {n_orient}")
    if int(refine) < 0:
        raise ValueError(f"refine must be >= 0, got {refine}")
    gray = _as_gray(image)
    if mask is not None:
        mask = np.asarray(mask).astype(bool)
        if mask.shape != gray.shape:
            raise ValueError(f"mask shape {mask.shape} does not match image shape {gray.shape}")
    band = dog(gray)
    h, w = gray.shape
    y0, y1, x0, x1 = 0, h, 0, w
    if mask is not None:
        if not mask.any():
            z = np.zeros(gray.shape, np.float32)
            return z, z.copy()
        # only the mask's neighbourhood influences values inside the mask: crop to it
        margin = _PAD + int(refine) * (int(np.ceil(3 * refine_sigma)) + 1) + 1
        ys, xs = np.nonzero(mask.any(axis=1))[0], np.nonzero(mask.any(axis=0))[0]
        y0, y1 = max(0, ys[0] - margin), min(h, ys[-1] + 1 + margin)
        x0, x1 = max(0, xs[0] - margin), min(w, xs[-1] + 1 + margin)
    F = gabor_responses(np.ascontiguousarray(band[y0:y1, x0:x1]), int(n_orient), device)
    theta_t, conf_t = _argmax_confidence(F)
    for _ in range(int(refine)):
        wgt = conf_t[None]
        F = _gauss_blur_stack(F * wgt, refine_sigma) / _gauss_blur_stack(wgt, refine_sigma).clamp_min(1e-6)
        theta_t, conf_t = _argmax_confidence(F)
    del F
    theta = np.zeros(gray.shape, np.float32)
    conf = np.zeros(gray.shape, np.float32)
    theta[y0:y1, x0:x1] = theta_t.cpu().numpy()
    conf[y0:y1, x0:x1] = conf_t.cpu().numpy()
    if mask is not None:
        theta[~mask] = 0.0
        conf[~mask] = 0.0
    return theta, conf


def pool_orientation(theta, confidence, factor: int):
    """Pool an undirected orientation map by ``factor`` x ``factor`` blocks.

    Each block's angle is that of the confidence-weighted mean of ``exp(2i theta)``; its
    confidence is the length of that mean (1 = the block agrees and is confident).
    theta / confidence (fH, fW) float -> (H, W) float32 each; blocks of zero weight give
    theta 0 and confidence 0."""
    theta = np.asarray(theta, np.float32)
    c = np.asarray(confidence, np.float32)
    f = int(factor)
    if f < 1:
        raise ValueError(f"factor must be >= 1, got {factor}")
    if theta.shape != c.shape or theta.ndim != 2 or theta.shape[0] % f or theta.shape[1] % f:
        raise ValueError(f"theta {theta.shape} and confidence {c.shape} must be one 2-D shape divisible by {f}")
    h, w = theta.shape[0] // f, theta.shape[1] // f
    re_ = (c * np.cos(2 * theta)).reshape(h, f, w, f).mean(axis=(1, 3))
    im_ = (c * np.sin(2 * theta)).reshape(h, f, w, f).mean(axis=(1, 3))
    out = np.mod(0.5 * np.arctan2(im_, re_), np.pi).astype(np.float32)
    out[out >= np.float32(np.pi)] = 0.0  # float32 rounding of values just below pi
    return out, np.hypot(re_, im_).astype(np.float32)


def pooled_orientation_map(image_fine, mask, mask_fine=None, *, factor: int = POOL_FACTOR,
                           n_orient: int = 180, refine: int = 2, device=None, fine_maps: Optional[dict] = None):
    """The network's orientation input: :func:`orientation_map` of ``image_fine`` (fH, fW)
    (gray or RGB), with the refinement radius scaled by ``factor`` (the same radius in
    the scene as ``REFINE_SIGMA`` at the output resolution), pooled to the (H, W) grid of
    ``mask`` by :func:`pool_orientation`.

    ``mask`` (H, W) bool is the output's hair mask; ``mask_fine`` (fH, fW) the fine
    image's (default: ``mask`` upsampled). Filtering covers both masks, so every output
    mask pixel has ``factor**2`` filtered pixels. Returns theta (H, W) float32 in
    [0, pi) and confidence (H, W) float32 in [0, 1], both zero outside ``mask``.
    ``fine_maps`` (a dict) receives the unpooled ``"theta"`` / ``"confidence"`` (fH, fW)
    (the curl estimate reads them)."""
    mask = np.asarray(mask).astype(bool)
    f = int(factor)
    if mask.ndim != 2:
        raise ValueError(f"mask must be (H, W), got shape {mask.shape}")
    fine_shape = (mask.shape[0] * f, mask.shape[1] * f)
    if np.asarray(image_fine).shape[:2] != fine_shape:
        raise ValueError(f"image_fine must be {factor}x the mask's size {mask.shape}, "
                         f"got {np.asarray(image_fine).shape[:2]}")
    cover = np.repeat(np.repeat(mask, f, axis=0), f, axis=1)
    if mask_fine is not None:
        mask_fine = np.asarray(mask_fine).astype(bool)
        if mask_fine.shape != fine_shape:
            raise ValueError(f"mask_fine must be {fine_shape}, got {mask_fine.shape}")
        cover = cover | mask_fine
    theta, conf = orientation_map(image_fine, cover, n_orient=n_orient, refine=refine, device=device,
                                  refine_sigma=REFINE_SIGMA * f)
    if fine_maps is not None:
        fine_maps["theta"], fine_maps["confidence"] = theta, conf
    theta, conf = pool_orientation(theta, conf, f)
    theta[~mask] = 0.0
    conf[~mask] = 0.0
    return theta, conf


def encode_orientation(theta, mask) -> np.ndarray:
    """Network encoding (H,W,2) float32: ``(cos 2theta, sin 2theta) * mask``."""
    theta = np.asarray(theta, dtype=np.float32)
    m = np.asarray(mask).astype(np.float32)
    if m.shape != theta.shape:
        raise ValueError(f"mask shape {m.shape} does not match theta shape {theta.shape}")
    return np.stack([np.cos(2 * theta) * m, np.sin(2 * theta) * m], axis=-1).astype(np.float32)


def orientation_to_rgb(theta, confidence=None, mask=None) -> np.ndarray:
    """Colour picture (H,W,3) uint8 of an undirected orientation map: hue = 2*theta
    (so theta and theta+pi share a colour), value = confidence (normalised to its max)
    or 1, black outside ``mask``."""
    theta = np.asarray(theta, dtype=np.float32)
    hue = (np.mod(theta, np.pi) / np.pi * 360.0).astype(np.float32)  # float HSV hue in [0,360)
    if confidence is None:
        val = np.ones_like(theta)
    else:
        c = np.asarray(confidence, dtype=np.float32)
        val = c / max(float(c.max()), 1e-6)
    if mask is not None:
        val = val * np.asarray(mask).astype(np.float32)
    hsv = np.stack([hue, np.ones_like(theta), np.clip(val, 0, 1)], axis=-1)
    rgb = cv2.cvtColor(hsv.astype(np.float32), cv2.COLOR_HSV2RGB)
    return np.clip(rgb * 255.0 + 0.5, 0, 255).astype(np.uint8)
