"""Gabor orientation map: angle convention, accuracy on synthetic images, numpy references."""
import numpy as np
import pytest

from pipeline.photo.orientation import (
    DOG_SIGMAS,
    GABOR_LAMBDA,
    dog,
    encode_orientation,
    gabor_bank,
    orientation_map,
    orientation_to_rgb,
    pool_orientation,
    pooled_orientation_map,
)


def _display_xy(n):
    """Display coordinates (x right, y up) of pixel centres of an n x n image."""
    r, c = np.mgrid[0:n, 0:n].astype(np.float64) + 0.5
    return c, -r


def stripes(theta, n=64, period=6.0):
    """Sinusoidal stripes whose strands run at display angle theta."""
    x, y = _display_xy(n)
    across = -np.sin(theta) * x + np.cos(theta) * y
    return (0.5 + 0.5 * np.cos(2 * np.pi * across / period)).astype(np.float32)


def angle_error_deg(a, b):
    d = np.abs(np.mod(a - b, np.pi))
    return np.degrees(np.minimum(d, np.pi - d))


INNER = (slice(12, -12), slice(12, -12))
ANGLES = np.radians(np.arange(12) * 15.0 + 7.37)  # off the 1-degree bank bins


def test_bank_matches_numpy_gabor_formula():
    """Kernel i (OpenCV-built) equals a plain numpy real Gabor whose stripes run along
    the display angle theta_i: sigma 1.8 across, 2.4 along, lambda 4."""
    n = 12
    bank = gabor_bank(n)
    r, c = np.mgrid[-8:9, -8:9].astype(np.float64)
    x, y = c, -r
    for i in range(n):
        t = i * np.pi / n
        along = np.cos(t) * x + np.sin(t) * y
        across = -np.sin(t) * x + np.cos(t) * y
        ref = np.exp(-0.5 * (across ** 2 / 1.8 ** 2 + along ** 2 / 2.4 ** 2)) * np.cos(2 * np.pi * across / GABOR_LAMBDA)
        np.testing.assert_allclose(bank[i], ref, atol=1e-5)


def test_convention_bottom_left_to_top_right_is_pi_over_4():
    n = 64
    img = np.zeros((n, n), np.float32)
    for c in range(n):  # line from (col 0, row n-1) to (col n-1, row 0)
        img[n - 1 - c, c] = 1.0
    theta, _ = orientation_map(img)
    rows = np.arange(16, 48)
    on_line = theta[n - 1 - rows, rows]
    assert np.median(angle_error_deg(on_line, np.pi / 4)) < 2.0
    theta2, _ = orientation_map(img[:, ::-1].copy())  # mirrored: top-left -> bottom-right
    assert np.median(angle_error_deg(theta2[n - 1 - rows, n - 1 - rows], 3 * np.pi / 4)) < 2.0


@pytest.mark.parametrize("refine", [0, 2])
def test_clean_stripes_median_error_below_2_degrees(refine):
    errs = []
    for t in ANGLES:
        theta, conf = orientation_map(stripes(t), refine=refine)
        errs.append(np.median(angle_error_deg(theta[INNER], t)))
        assert conf[INNER].mean() > 0.3
    print(f"clean stripes refine={refine}: median error per angle max {max(errs):.2f} deg")
    assert max(errs) < 2.0


def test_noisy_stripes_and_refinement_helps():
    rng = np.random.default_rng(1)
    med = {0: [], 2: []}
    for t in ANGLES[::2]:
        img = np.clip(stripes(t) + rng.normal(0, 0.3, (64, 64)), 0, 1).astype(np.float32)
        for refine in med:
            theta, _ = orientation_map(img, refine=refine)
            med[refine].append(np.median(angle_error_deg(theta[INNER], t)))
    print(f"noisy stripes (sigma 0.3): median error refine=0 {np.median(med[0]):.2f} deg, "
          f"refine=2 {np.median(med[2]):.2f} deg")
    assert np.median(med[2]) < 3.0
    assert np.median(med[2]) <= np.median(med[0])


def test_concentric_circles():
    n = 72
    x, y = _display_xy(n)
    x0, y0 = n / 2, -n / 2
    rad = np.hypot(x - x0, y - y0)
    img = (0.5 + 0.5 * np.cos(2 * np.pi * rad / 6.0)).astype(np.float32)
    truth = np.mod(np.arctan2(y - y0, x - x0) + np.pi / 2, np.pi)  # tangent of the circles
    theta, _ = orientation_map(img)
    ring = (rad > 12) & (rad < 30)
    err = angle_error_deg(theta[ring], truth[ring])
    print(f"concentric circles: median error {np.median(err):.2f} deg")
    assert np.median(err) < 3.0


def _numpy_single_pass(img, n):
    """Plain numpy reference: DoG, direct 17x17 correlation (reflected border), argmax of
    |response| and the variance-form confidence."""
    g = np.pad(dog(img, DOG_SIGMAS), 8, mode="symmetric")
    win = np.lib.stride_tricks.sliding_window_view(g, (17, 17))  # (H, W, 17, 17)
    F = np.abs(np.einsum("hwij,kij->khw", win, gabor_bank(n).astype(np.float64)))
    imax = F.argmax(0)
    k = np.arange(n)[:, None, None]
    off = np.abs(k - imax[None])
    d = np.minimum(off, n - off) * np.pi / n
    var = (d ** 2 * F).sum(0) / F.sum(0)
    return imax * np.pi / n, np.clip(1 - var / (np.pi ** 2 / 12), 0, 1)


@pytest.mark.parametrize("shape", [(56, 56), (33, 47), (71, 20)])
def test_bank_spectrum_equals_the_fft_of_the_padded_kernels(shape):
    """The DFT-matrix spectrum of the bank against numpy's FFT of the kernels zero-padded to
    the shape and rolled so that each kernel's centre sits at (0, 0)."""
    from pipeline.photo.orientation import _SPEC_CACHE, _bank_spectrum

    n = 12
    _SPEC_CACHE.clear()
    spec = _bank_spectrum(n, shape, "cpu").numpy()
    full = np.zeros((n,) + shape)
    full[:, :17, :17] = gabor_bank(n)
    ref = np.fft.rfft2(np.roll(full, (-8, -8), axis=(1, 2)))
    assert spec.shape == ref.shape and spec.dtype == np.complex64
    np.testing.assert_allclose(spec, ref, atol=2e-5 * np.abs(ref).max())


def test_single_pass_matches_numpy_reference(device):
    rng = np.random.default_rng(3)
    img = (0.6 * stripes(0.9, 40, 5.0) + 0.4 * rng.random((40, 40))).astype(np.float32)
    n = 24
    theta, conf = orientation_map(img, n_orient=n, refine=0, device=device)
    t_ref, c_ref = _numpy_single_pass(img, n)
    idx, idx_ref = np.rint(theta * n / np.pi).astype(int), np.rint(t_ref * n / np.pi).astype(int)
    same = idx == idx_ref
    assert same.mean() > 0.99  # a near-tie may flip a pixel
    np.testing.assert_allclose(conf[same], c_ref[same], atol=1e-4)


def test_mask_zeroes_confidence_and_theta():
    img = stripes(0.5, n=112)
    mask = np.zeros((112, 112), bool)
    mask[45:70, 40:75] = True  # the crop around it is well inside the image
    theta, conf = orientation_map(img, mask)
    assert np.all(conf[~mask] == 0) and np.all(theta[~mask] == 0)
    # the masked run works on a crop around the mask: same values inside the mask
    rng = np.random.default_rng(5)
    noisy = np.clip(img + rng.normal(0, 0.3, img.shape), 0, 1).astype(np.float32)
    t_full, c_full = orientation_map(noisy)
    t_m, c_m = orientation_map(noisy, mask)
    np.testing.assert_array_equal(t_m[mask], t_full[mask])
    np.testing.assert_allclose(c_m[mask], c_full[mask], atol=1e-5)
    assert conf[mask].mean() > 0.3
    with pytest.raises(ValueError, match="mask shape"):
        orientation_map(img, mask[:10])
    with pytest.raises(ValueError, match="NaN"):
        orientation_map(np.full((32, 32), np.nan, np.float32))


def test_encode_and_colour_map():
    theta = np.array([[0.0, np.pi / 4], [np.pi / 2, 3 * np.pi / 4]], np.float32)
    mask = np.array([[1, 1], [1, 0]], bool)
    enc = encode_orientation(theta, mask)
    ref = np.stack([np.cos(2 * theta), np.sin(2 * theta)], -1) * mask[..., None]
    np.testing.assert_allclose(enc, ref, atol=1e-6)
    rgb = orientation_to_rgb(theta, mask=mask)
    assert tuple(rgb[0, 0]) == (255, 0, 0)  # horizontal -> red
    assert tuple(rgb[1, 0]) == (0, 255, 255)  # vertical -> cyan
    assert tuple(rgb[1, 1]) == (0, 0, 0)  # outside the mask
    # theta and theta + pi (same undirected line) share a colour
    diff = orientation_to_rgb(theta + np.pi).astype(int) - orientation_to_rgb(theta).astype(int)
    assert np.abs(diff).max() <= 1


def test_pool_orientation_matches_loop_reference():
    rng = np.random.default_rng(3)
    theta = rng.uniform(0, np.pi, (8, 12)).astype(np.float32)
    conf = rng.uniform(0, 1, (8, 12)).astype(np.float32)
    t, c = pool_orientation(theta, conf, 2)
    assert t.shape == c.shape == (4, 6)
    for i in range(4):
        for j in range(6):
            z = sum(conf[2 * i + a, 2 * j + b] * np.exp(2j * theta[2 * i + a, 2 * j + b])
                    for a in range(2) for b in range(2)) / 4
            assert abs(c[i, j] - abs(z)) < 1e-6
            assert angle_error_deg(t[i, j], 0.5 * np.angle(z)) < 1e-3
    assert np.all((t >= 0) & (t < np.pi))


def test_pool_orientation_exact_cases():
    # a block that agrees keeps its angle and mean confidence; perpendicular halves cancel
    th = np.array([[0.3, 0.3 + np.pi - 1e-7], [0.3, 0.3]], np.float32)
    t, c = pool_orientation(th, np.full((2, 2), 0.8, np.float32), 2)
    assert angle_error_deg(t[0, 0], 0.3) < 1e-3 and abs(c[0, 0] - 0.8) < 1e-5
    th = np.array([[0.2, 0.2 + np.pi / 2], [0.2, 0.2 + np.pi / 2]], np.float32)
    _, c = pool_orientation(th, np.ones((2, 2), np.float32), 2)
    assert c[0, 0] < 1e-5
    with pytest.raises(ValueError, match="divisible"):
        pool_orientation(np.zeros((5, 4)), np.zeros((5, 4)), 2)


def hair_like(theta, n=256, pitch=2.0, seed=0):
    """Strands ``pitch`` px apart at display angle theta, each of its own random
    brightness, shaded slowly along its length: hair as a photo shows it."""
    rng = np.random.default_rng(seed)
    x, y = _display_xy(n)
    across = -np.sin(theta) * x + np.cos(theta) * y
    along = np.cos(theta) * x + np.sin(theta) * y
    k = np.floor(across / pitch).astype(int)
    bright = rng.uniform(0.2, 1.0, k.max() - k.min() + 1)[k - k.min()]
    return (bright * (0.7 + 0.3 * np.cos(along / 9.0 + k))).astype(np.float32)


@pytest.mark.parametrize("theta", ANGLES[::3])
def test_pooled_map_on_fine_strands_beats_the_coarse_map(theta):
    """Strands 2 px apart at 256 px are 1 px apart at 128 px. Filtering the 256 px image
    and pooling to 128 px finds their angle to within a degree; filtering the 128 px
    image (the same picture at the output size) is off by 5-7 deg."""
    fine = hair_like(theta)
    coarse = fine.reshape(128, 2, 128, 2).mean(axis=(1, 3))
    mask = np.ones((128, 128), bool)
    t_pool, c_pool = pooled_orientation_map(fine, mask)
    t_direct, _ = orientation_map(coarse, mask)
    inner = (slice(10, -10), slice(10, -10))
    e_pool = np.median(angle_error_deg(t_pool[inner], theta))
    assert e_pool < 1.5
    assert np.median(c_pool[inner]) > 0.5
    assert np.median(angle_error_deg(t_direct[inner], theta)) > 3 * e_pool


def test_pooled_map_masks_and_validates():
    img = stripes(0.4, n=128)
    mask = np.zeros((64, 64), bool)
    mask[10:50, 20:40] = True
    t, c = pooled_orientation_map(img, mask)
    assert np.all(t[~mask] == 0) and np.all(c[~mask] == 0)
    assert np.median(angle_error_deg(t[mask], 0.4)) < 2.0
    with pytest.raises(ValueError, match="2x the mask"):
        pooled_orientation_map(img[:100], mask)
    with pytest.raises(ValueError, match="mask_fine"):
        pooled_orientation_map(img, mask, np.ones((64, 64), bool))
