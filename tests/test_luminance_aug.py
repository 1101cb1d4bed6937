"""Luminance degradation for the fine stage, against cv2 + a numpy percentile reference."""
import math

import cv2
import numpy as np
import pytest
import torch

from nets.luminance_aug import blur_luminance, degrade_luminance, luminance_hair_mask
from pipeline.photo.preprocess import normalize_luminance


@pytest.fixture(scope="module")
def lum_and_mask():
    from skimage import data
    img = data.astronaut()
    lab = cv2.cvtColor(img.astype(np.float32) / 255.0, cv2.COLOR_RGB2LAB)[..., 0] / 100.0
    mask = np.zeros(lab.shape, bool)
    mask[20:220, 120:400] = True  # a rectangle over the head of the portrait
    return normalize_luminance(lab, mask), mask


@pytest.mark.parametrize("sigma", [0.7, 2.0, 4.0])
def test_blur_matches_cv2_and_normalize(lum_and_mask, sigma):
    lum, mask = lum_and_mask
    r = max(1, math.ceil(4 * sigma))
    ref = cv2.GaussianBlur(lum, (2 * r + 1, 2 * r + 1), sigma, borderType=cv2.BORDER_REFLECT_101)
    ref = normalize_luminance(ref, mask)
    got = blur_luminance(torch.from_numpy(lum)[None, None], torch.from_numpy(mask)[None], sigma)
    np.testing.assert_allclose(got[0, 0].numpy(), ref, atol=2e-4)
    assert float(np.abs(ref - lum)[mask].mean()) > 0.01  # the blur changed the map


def test_zero_sigma_keeps_sample_and_batch_is_per_sample(lum_and_mask):
    lum, mask = lum_and_mask
    x = torch.from_numpy(np.stack([lum, lum]))[:, None]
    m = torch.from_numpy(np.stack([mask, mask]))
    got = blur_luminance(x, m, torch.tensor([0.0, 3.0]))
    assert torch.equal(got[0], x[0])
    one = blur_luminance(x[1:], m[1:], 3.0)
    assert torch.allclose(got[1], one[0])
    assert not torch.allclose(got[1], x[1])
    assert float(got[1, 0][~m[1]].abs().max()) == 0.0  # zero outside the mask


def test_degrade_draws_sigma_from_generator(lum_and_mask):
    lum, mask = lum_and_mask
    x = torch.from_numpy(np.stack([lum] * 3))[:, None]
    m = torch.from_numpy(np.stack([mask] * 3))
    a = degrade_luminance(x, m, 4.0, torch.Generator().manual_seed(5))
    sig = torch.rand(3, generator=torch.Generator().manual_seed(5), dtype=torch.float64) * 4.0
    assert torch.allclose(a, blur_luminance(x, m, sig))
    assert degrade_luminance(x, m, 0.0) is x


@pytest.mark.parametrize("bad", [-1.0, float("nan")])
def test_bad_sigma_is_refused(lum_and_mask, bad):
    lum, mask = lum_and_mask
    x, m = torch.from_numpy(lum)[None, None], torch.from_numpy(mask)[None]
    with pytest.raises(ValueError, match="sigma"):
        blur_luminance(x, m, bad)
    with pytest.raises(ValueError, match="max_sigma"):
        degrade_luminance(x, m, bad)
    with pytest.raises(ValueError, match="too large"):
        blur_luminance(x[..., :8, :8], m[..., :8, :8], 4.0)


def test_luminance_hair_mask_is_nearest_upsampling():
    rng = np.random.default_rng(3)
    m256 = rng.random((2, 256, 256)) > 0.5
    got = luminance_hair_mask(torch.from_numpy(m256.astype(np.float16)), 512)
    ref = np.repeat(np.repeat(m256, 2, 1), 2, 2)  # each 256 px covers 2x2 px of the 512 map
    assert got.dtype == torch.bool and np.array_equal(got.numpy(), ref)
    with pytest.raises(ValueError, match="mask"):
        luminance_hair_mask(torch.from_numpy(m256[0]), 512)


def _normalize_ref(L, mask):
    """Plain numpy reference: np.percentile (linear) 1..99 of the in-mask values."""
    lo, hi = np.percentile(L[mask].astype(np.float64), [1.0, 99.0])
    return np.where(mask, np.clip((L - lo) / max(hi - lo, 1e-6), 0.0, 1.0), 0.0)


@pytest.mark.parametrize("n_mask", [1, 2, 7, 5000])
def test_normalize_luminance_matches_numpy_percentiles(n_mask):
    rng = np.random.default_rng(n_mask)
    L = rng.random((96, 96)).astype(np.float32) ** 2
    mask = np.zeros(L.shape, bool)
    mask.flat[rng.choice(L.size, n_mask, replace=False)] = True
    got = normalize_luminance(L, mask)
    assert got.dtype == np.float32 and got.shape == L.shape
    np.testing.assert_allclose(got, _normalize_ref(L, mask), atol=1e-6)
    assert np.array_equal(normalize_luminance(L, np.zeros_like(mask)), np.zeros_like(L))
    with pytest.raises(ValueError, match="shape"):
        normalize_luminance(L, mask[:-1])
