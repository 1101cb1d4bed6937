"""Photo-like renders of synthetic hair (pipeline.data.synth_render) and build_sample's
``render="photo"``: the hair shading against a plain numpy Kajiya-Kay reference, the
composition (hair, skin, background), and the photo pipeline's own luminance / Gabor."""
import json

import numpy as np
import pytest

from kernels.grid import HairGrid
from kernels.strands import Strands
from pipeline.data import bust, synth
from pipeline.data import dataset as DS
from pipeline.data.synth_render import HAIR_PALETTE, draw_appearance, photo_render

G = HairGrid.default()
KW = dict(n_near=2000, n_uniform=500, n_column=500, sigma=0.004, n_orient=16)


def _srgb(x):
    return np.clip(x, 0, 1) ** (1 / 2.2) * 255.0


def _flat_app(**kw):
    app = dict(draw_appearance(0), albedo_var=0.0, blur_px=0.0, noise=0.0, blotch=0.0)
    app.update(kw)
    return app


def _sheet_strands(direction, y0, n=40, length=0.12):
    """One layer of parallel straight strands at z = 0.2 (in front of the bust), along
    ``direction`` ("x" or "y"), spaced 2 mm, starting near height ``y0``."""
    t = np.linspace(0.0, 1.0, 60)[:, None]
    out = []
    for i in range(n):
        if direction == "x":
            a, b = np.array([-0.06, y0 + 0.002 * i, 0.2]), np.array([-0.06 + length, y0 + 0.002 * i, 0.2])
        else:
            a, b = np.array([0.02 + 0.002 * i, y0, 0.2]), np.array([0.02 + 0.002 * i, y0 - length, 0.2])
        out.append(a + t * (b - a))
    return out


def test_hair_shading_matches_kajiya_kay_reference():
    # horizontal strands (T = +x) and vertical strands (T = -y) lit from L = (1, 0, 1)/sqrt 2
    s = Strands.from_list(_sheet_strands("x", 1.86, n=20) + _sheet_strands("y", 1.80, n=20))
    app = _flat_app(hair="black", hair_rgb=[0.05, 0.04, 0.03], ambient=0.2, k_diffuse=0.6,
                    k_specular=0.4, shininess=40.0)
    L = np.array([1.0, 0.0, 1.0]) / np.sqrt(2.0)
    rgb, r = photo_render(s.points, s.offsets, G, 256, seed=3, light_dir=L, appearance=app)
    assert rgb.shape == (256, 256, 3) and rgb.dtype == np.uint8
    mask = r.mask.numpy()
    H = (L + [0, 0, 1]) / np.linalg.norm(L + [0, 0, 1])
    hair = np.asarray(app["hair_rgb"])
    spec_rgb = app["k_specular"] * (0.8 + 0.2 * hair / hair.max())
    dir2d = r.dir2d.numpy()
    checked = 0
    for T, sel in ((np.array([1.0, 0, 0]), np.abs(dir2d[..., 0]) > 0.99),
                   (np.array([0, -1.0, 0]), np.abs(dir2d[..., 1]) > 0.99)):
        px = mask & sel
        # keep pixels away from the strand ends (no AO difference at one depth layer)
        ref = hair * (app["ambient"] + app["k_diffuse"] * np.sqrt(1 - (T @ L) ** 2)) \
            + spec_rgb * np.sqrt(1 - (T @ H) ** 2) ** app["shininess"]
        got = rgb[px].astype(np.float64)
        assert len(got) > 50
        assert np.abs(np.median(got, axis=0) - _srgb(ref)).max() <= 2.0, (T, np.median(got, axis=0), _srgb(ref))
        checked += 1
    assert checked == 2
    # the highlight: strands across the half vector are far brighter than strands along x
    vert = rgb[mask & (np.abs(dir2d[..., 1]) > 0.99)].mean()
    horiz = rgb[mask & (np.abs(dir2d[..., 0]) > 0.99)].mean()
    assert vert > horiz + 40


def test_skin_background_and_hair_colour():
    s = synth.generate("bob", seed=2, n_strands=600, points_per_strand=40)
    dark = _flat_app(hair="black", hair_rgb=list(HAIR_PALETTE["black"][0]))
    light = _flat_app(hair="blonde", hair_rgb=list(HAIR_PALETTE["blonde"][0]))
    a, r = photo_render(s.points, s.offsets, G, 256, seed=1, appearance=dark)
    b, _ = photo_render(s.points, s.offsets, G, 256, seed=1, appearance=light)
    hair = r.mask.numpy()
    _, bmask = bust.bust_depth_map(256, G)
    skin = bmask & ~hair
    bg = ~bmask & ~hair
    assert hair.sum() > 500 and skin.sum() > 2000 and bg.sum() > 10000
    assert b[hair].mean() > a[hair].mean() + 60  # blonde much lighter than black hair
    assert np.array_equal(a[skin], b[skin]) and np.array_equal(a[bg], b[bg])  # only the hair changed
    sk = a[skin].astype(np.float64).mean(axis=0)
    assert sk[0] > sk[1] > sk[2]  # skin: red > green > blue
    # background: the two colours' gradient, no bust shading in it
    c0, c1 = (np.asarray(c) for c in dark["background"])
    lo, hi = _srgb(np.minimum(c0, c1)) - 2, _srgb(np.maximum(c0, c1)) + 2
    assert np.all((a[bg] >= lo) & (a[bg] <= hi))


def test_appearance_draws_vary_and_repeat():
    apps = [draw_appearance(k) for k in range(60)]
    assert draw_appearance(7) == apps[7]
    names = {a["hair"] for a in apps}
    assert {"black", "dark_brown", "blonde"} <= names
    L = np.array([np.mean(a["hair_rgb"]) for a in apps])
    assert L.max() > 8 * L.min()  # dark to light hair
    assert all(0 <= a["k_specular"] <= 0.35 and 20 <= a["shininess"] <= 120 for a in apps)
    json.dumps(apps)  # JSON-able: it goes into the sample's meta


@pytest.fixture(scope="module")
def plain_and_photo():
    s = synth.generate("shoulder", seed=4, n_strands=600, points_per_strand=40)
    plain = DS.build_sample(s, seed=9, augment=False, **KW)
    photo = DS.build_sample(s, seed=9, augment=False, render="photo", **KW)
    return plain, photo


def test_build_sample_photo_render(plain_and_photo):
    from pipeline.photo.preprocess import luminance_map

    plain, photo = plain_and_photo
    assert tuple(photo) == DS.SAMPLE_KEYS
    for k in ("occupancy", "orientation", "mask_256", "mask_512", "dir2d_256", "points", "points_occ"):
        assert np.array_equal(plain[k], photo[k]), k  # geometry untouched
    m_plain, m_photo = DS.sample_meta(plain), DS.sample_meta(photo)
    assert "render" not in m_plain and "appearance" not in m_plain  # version-3 meta kept
    assert m_photo["render"] == "photo" and m_photo["appearance"] == draw_appearance(9)
    # the luminance input is the photo pipeline's luminance of the photo-like picture
    rgb, _ = photo_render(photo["strands_points"], photo["strands_offsets"], G, 512, seed=9,
                          light_dir=m_photo["light_dir"], appearance=m_photo["appearance"])
    ref = luminance_map(rgb, photo["mask_512"].astype(bool))
    assert np.abs(photo["luminance_512"].astype(np.float32) - ref).max() < 2e-3
    lum = photo["luminance_512"].astype(np.float32)
    assert lum.min() >= 0 and lum.max() <= 1 and np.all(lum[photo["mask_512"] == 0] == 0)
    m512 = photo["mask_512"].astype(bool)
    assert np.abs(lum - plain["luminance_512"].astype(np.float32))[m512].mean() > 0.02
    # the Gabor map was filtered on another picture
    m = plain["mask_256"].astype(bool)
    d = np.abs(plain["gabor_theta_256"].astype(np.float32) - photo["gabor_theta_256"].astype(np.float32))[m]
    assert np.mean(np.minimum(d, np.pi - d) > 0.05) > 0.05


def test_build_dataset_render_resume_and_bad_mode(tmp_path):
    out = tmp_path / "ds"
    kw = dict(progress=False, n_strands=150, **KW)
    DS.build_dataset(out, 1, seed=3, styles=("bun",), render="photo", **kw)
    meta = DS.sample_meta(DS.load_sample(DS.sample_path(out, 0)))
    assert meta["style"] == "bun" and meta["render"] == "photo"
    with pytest.raises(ValueError, match="render"):
        DS.build_dataset(out, 1, seed=3, styles=("bun",), **kw)  # plain into a photo folder
    with pytest.raises(ValueError, match="render must be one of"):
        DS.build_dataset(tmp_path / "never", 1, render="oil", **kw)
    assert not (tmp_path / "never").exists()
    with pytest.raises(ValueError, match="unknown style"):
        DS.build_dataset(tmp_path / "never2", 1, styles=("mohawk",), **kw)


def test_render_vs_photos_statistics():
    from script_loader import load_script

    bench = load_script("bench/bench_render_vs_photos.py")
    gray = np.full((64, 64), 0.8, np.float32)  # background
    mask = np.zeros((64, 64), bool)
    mask[16:48, 16:48] = True
    gray[mask] = 0.2  # dark hair
    st = bench.image_stats(gray, mask)
    assert st == pytest.approx({"hair_level": 0.2, "outside_level": 0.8, "edge_contrast": -0.6})
    rng = np.random.default_rng(0)
    a = rng.normal(0.0, 1.0, 5000)
    assert bench.wasserstein_1d(a, a + 0.3) == pytest.approx(0.3, abs=1e-9)
    assert bench.wasserstein_1d(a, a) == 0.0
