"""Training-time degradation of the fine module's luminance input.

A training render's ``luminance_512`` shows single strands with dark gaps; the example
photo's is smooth (``docs/training-history.md``, "GPU run 10"), and the fine module trained on
renders gets worse than the coarse head alone when its input is flat. Blurring the
training luminance by a random amount (per sample, Gaussian sigma drawn uniformly in
``[0, max_sigma]`` pixels of the luminance map) and stretching it again as photos and
renders are (:func:`normalize_luminance`: the mask's 1..99th percentiles to [0, 1], zero
outside; ``pipeline.photo.preprocess`` calls it for photos and renders) shows it inputs without
strand texture. GPU run 11 trained with it (``docs/training-history.md``).
``evaluate_irhairnet(luminance_blur=SIGMA)`` blurs by one fixed sigma: the check of how
much a weight file's fine module leans on strand texture.
"""
from __future__ import annotations

import math
from typing import Optional

import torch
import torch.nn.functional as F

__all__ = ["normalize_luminance", "blur_luminance", "degrade_luminance", "luminance_hair_mask"]


def luminance_hair_mask(mask: torch.Tensor, size: int) -> torch.Tensor:
    """The hair mask at the luminance map's resolution: ``mask`` (B, H, W), any dtype (hair
    > 0.5; the samples' ``mask_256``), resampled nearest to (B, size, size) bool. Training
    and evaluation blur with this mask (the training loader does not read ``mask_512``)."""
    if mask.dim() != 3:
        raise ValueError(f"mask must be (B, H, W), got {tuple(mask.shape)}")
    return F.interpolate(mask.float()[:, None], size=(int(size), int(size)), mode="nearest")[:, 0] > 0.5


def _gaussian_kernel(sigma: float, device) -> torch.Tensor:
    """1-D float32 Gaussian of ``sigma`` px, radius ``ceil(4 sigma)``, summing to 1."""
    r = max(1, int(math.ceil(4.0 * sigma)))
    t = torch.arange(-r, r + 1, dtype=torch.float64)
    k = torch.exp(-0.5 * (t / sigma) ** 2)
    return (k / k.sum()).to(dtype=torch.float32, device=device)


def normalize_luminance(lum: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """(S, S) luminance stretched over the 1..99th percentiles of ``lum[mask]`` (linear
    interpolation, numpy's default) to [0, 1], zero outside ``mask`` (S, S) bool; all zeros
    when the mask is empty. The one normalisation of photos, training renders and the
    training blur (:func:`pipeline.photo.preprocess.normalize_luminance` is its numpy face)."""
    vals = lum[mask]
    if vals.numel() == 0:
        return torch.zeros_like(lum)
    v = vals.double().sort().values
    pos = torch.tensor([0.01, 0.99], dtype=torch.float64, device=v.device) * (v.numel() - 1)
    i0 = pos.floor().long()
    i1 = (i0 + 1).clamp(max=v.numel() - 1)
    q = v[i0] + (pos - i0) * (v[i1] - v[i0])
    lo, hi = float(q[0]), float(q[1])
    out = ((lum - lo) / max(hi - lo, 1e-6)).clamp(0.0, 1.0)
    return torch.where(mask, out, torch.zeros_like(out))


def blur_luminance(lum: torch.Tensor, mask: torch.Tensor, sigma) -> torch.Tensor:
    """Blur and re-stretch luminance maps.

    ``lum`` (B, 1, S, S) float in [0, 1]; ``mask`` (B, S, S) or (B, 1, S, S) bool, the hair
    pixels; ``sigma`` (B,) or a float, Gaussian sigma in px (separable, reflected borders,
    radius ``ceil(4 sigma)``). A sample with sigma <= 0 is returned unchanged. Returns
    (B, 1, S, S), the blurred map stretched over its in-mask 1..99th percentiles to [0, 1]
    and zero outside the mask."""
    if lum.dim() != 4 or lum.shape[1] != 1:
        raise ValueError(f"luminance must be (B, 1, S, S), got {tuple(lum.shape)}")
    b, _, h, w = lum.shape
    mask = mask.reshape(b, h, w).bool()
    sig = torch.as_tensor(sigma, dtype=torch.float64).flatten()
    if sig.numel() == 1:
        sig = sig.expand(b)
    if sig.numel() != b:
        raise ValueError(f"sigma must be a float or (B,) = ({b},), got {tuple(sig.shape)}")
    out = lum.clone()
    for i in range(b):
        s = float(sig[i])
        if not math.isfinite(s) or s < 0:
            raise ValueError(f"sigma must be finite and >= 0, got {s}")
        if s <= 0:
            continue
        k = _gaussian_kernel(s, lum.device)
        r = (k.numel() - 1) // 2
        if r >= min(h, w):
            raise ValueError(f"sigma {s} px is too large for a {h}x{w} map")
        x = lum[i:i + 1].float()
        x = F.conv2d(F.pad(x, (r, r, 0, 0), mode="reflect"), k.view(1, 1, 1, -1))
        x = F.conv2d(F.pad(x, (0, 0, r, r), mode="reflect"), k.view(1, 1, -1, 1))
        out[i, 0] = normalize_luminance(x[0, 0], mask[i]).to(lum.dtype)
    return out


def degrade_luminance(lum: torch.Tensor, mask: torch.Tensor, max_sigma: float,
                      generator: Optional[torch.Generator] = None) -> torch.Tensor:
    """:func:`blur_luminance` with a sigma per sample drawn uniformly in ``[0, max_sigma]``
    px from ``generator`` (CPU). ``max_sigma`` 0 returns ``lum`` itself."""
    max_sigma = float(max_sigma)
    if not math.isfinite(max_sigma) or max_sigma < 0:
        raise ValueError(f"max_sigma must be finite and >= 0, got {max_sigma}")
    if max_sigma == 0:
        return lum
    sig = torch.rand(lum.shape[0], generator=generator, dtype=torch.float64) * max_sigma
    return blur_luminance(lum, mask, sig)
