"""Guides, clumps and widths (deterministic per seed) and the hair-colour estimate on a
synthetic photo of known hair colour."""
import numpy as np
import pytest

from kernels.strands import Strands
from pipeline.groom.color import estimate_hair_color, strand_colors
from pipeline.groom.structure import ROOT_WIDTH_M, TIP_WIDTH_M, guides_and_clumps, tapered_widths


def two_families(n=600, seed=0):
    """Roots on a 2-D patch; even strands hang straight down, odd ones sweep sideways:
    same roots, very different shapes."""
    rng = np.random.default_rng(seed)
    roots = np.stack([rng.uniform(-0.08, 0.08, n), np.full(n, 1.8), rng.uniform(-0.08, 0.08, n)], 1)
    t = np.linspace(0, 0.2, 20)
    out = []
    for k, r in enumerate(roots):
        if k % 2 == 0:
            p = r + np.stack([np.zeros_like(t), -t, np.zeros_like(t)], 1)
        else:
            p = r + np.stack([0.7 * t, -0.7 * t, np.zeros_like(t)], 1)
        out.append(p)
    return Strands.from_list(out), roots


def test_guides_and_clumps_deterministic_per_seed():
    s, _ = two_families()
    g1, c1 = guides_and_clumps(s, seed=3, n_guides=40)
    g2, c2 = guides_and_clumps(s, seed=3, n_guides=40)
    np.testing.assert_array_equal(g1, g2)
    np.testing.assert_array_equal(c1, c2)
    g3, _ = guides_and_clumps(s, seed=4, n_guides=40)
    assert not np.array_equal(g1, g3)
    assert g1.sum() == 40 and c1.dtype == np.int32 and set(np.unique(c1)) == set(range(40))
    # every guide leads its own clump
    np.testing.assert_array_equal(np.sort(c1[g1]), np.arange(40))


def test_clumps_follow_shape_as_well_as_roots():
    s, roots = two_families()
    guide, group = guides_and_clumps(s, seed=0, n_guides=40)
    fam = np.arange(s.num_strands) % 2
    # no clump mixes the straight and the swept family, though their roots interleave
    for g in np.unique(group):
        assert len(np.unique(fam[group == g])) == 1
    assert 10 <= guide[fam == 0].sum() <= 30  # guides spread over both families
    # within a family, a clump is compact on the scalp
    for g in np.unique(group):
        r = roots[group == g]
        assert np.ptp(r[:, 0]) < 0.1 and np.ptp(r[:, 2]) < 0.1


def test_default_guide_count_is_a_few_hundred():
    from pipeline.groom.structure import default_guide_count

    assert default_guide_count(10000) == 250
    assert default_guide_count(1_000_000) == 400 and default_guide_count(5) == 5


def test_widths_taper_root_to_tip():
    s, _ = two_families(20)
    w = tapered_widths(s)
    assert w.shape == (s.num_points,) and w.dtype == np.float32
    for k in range(s.num_strands):
        a, b = s.offsets[k], s.offsets[k + 1]
        assert w[a] == pytest.approx(ROOT_WIDTH_M) and w[b - 1] == pytest.approx(TIP_WIDTH_M)
        assert np.all(np.diff(w[a:b]) < 0)


def _srgb_to_lab(c):
    """Independent reference: skimage's sRGB (D65) -> CIELAB."""
    from skimage.color import rgb2lab

    return rgb2lab(np.asarray(c, np.float64).reshape(1, 1, 3))[0, 0]


@pytest.mark.parametrize("hair", [(0.42, 0.27, 0.13), (0.12, 0.10, 0.09), (0.85, 0.72, 0.45)])
def test_colour_estimate_on_a_synthetic_photo(hair):
    """Hair region of a known colour with per-pixel noise, 12 % specular highlights, 12 %
    deep shadows and a mask that spills 3 px onto a saturated background: the estimate is
    within 2 CIELAB units of the hair colour."""
    rng = np.random.default_rng(1)
    H = W = 200
    img = np.empty((H, W, 3), np.float64)
    img[:] = (0.1, 0.6, 0.9)  # sky-blue background
    yy, xx = np.mgrid[:H, :W]
    hair_px = (xx - 100) ** 2 + (yy - 80) ** 2 < 70 ** 2
    base = np.asarray(hair)
    img[hair_px] = np.clip(base * rng.normal(1.0, 0.06, (hair_px.sum(), 1)), 0, 1)
    u = rng.random(H * W).reshape(H, W)
    img[hair_px & (u < 0.12)] = np.clip(base * 0.3 + 0.7, 0, 1)  # highlights
    img[hair_px & (u > 0.88)] = base * 0.15  # shadows
    mask = (xx - 100) ** 2 + (yy - 80) ** 2 < 73 ** 2
    photo = np.round(img * 255).astype(np.uint8)
    est = estimate_hair_color(photo, mask)
    assert est.shape == (3,) and est.dtype == np.float32
    de = np.linalg.norm(_srgb_to_lab(est) - _srgb_to_lab(base))
    assert de < 2.0, (est, de)
    # the plain mean would be pulled off by the highlights, shadows and background
    mean = photo[mask].mean(0) / 255
    assert np.linalg.norm(_srgb_to_lab(mean) - _srgb_to_lab(base)) > 3 * de


def test_colour_errors_and_strand_colours():
    with pytest.raises(ValueError, match="empty"):
        estimate_hair_color(np.zeros((10, 10, 3), np.uint8), np.zeros((10, 10), bool))
    with pytest.raises(ValueError, match="does not match"):
        estimate_hair_color(np.zeros((10, 10, 3), np.uint8), np.ones((9, 10), bool))
    gid = np.array([0, 1, 1, 2, 0], np.int32)
    c = strand_colors(np.array([0.4, 0.3, 0.2]), gid, seed=0)
    assert c.shape == (5, 3) and c.min() >= 0 and c.max() <= 1
    np.testing.assert_array_equal(c[0], c[4])
    np.testing.assert_array_equal(c, strand_colors(np.array([0.4, 0.3, 0.2]), gid, seed=0))
    lab = np.array([_srgb_to_lab(x) for x in c])
    assert np.abs(lab[:, 0] - _srgb_to_lab([0.4, 0.3, 0.2])[0]).max() <= 4.0 + 0.1
