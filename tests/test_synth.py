"""Tests of the procedural hairstyle generator (pipeline.data.synth, pipeline.data.synth_ops).

Statistics are computed here with plain numpy from the returned points."""
import dataclasses

import numpy as np
import pytest

from kernels.grid import HairGrid
from pipeline.data import bust, synth
from pipeline.data import synth_ops as ops

N_STRANDS, PPS, SEED = 800, 50, 11

# expected mean strand length (m) per family (stretched length; long hair is cut by the box)
MEAN_LENGTH = {"buzz": (0.004, 0.022), "short": (0.025, 0.105), "bob": (0.10, 0.23),
               "shoulder": (0.18, 0.36), "long_straight": (0.30, 0.71), "long_wavy": (0.30, 0.71),
               "curly": (0.10, 0.55), "ponytail": (0.20, 0.75), "bun": (0.20, 0.60),
               "braids": (0.30, 0.80), "coily": (0.08, 0.40), "long_curly": (0.35, 0.95)}


def _padded(s, pps=PPS):
    return s.points.astype(np.float64).reshape(s.num_strands, pps, 3)


def _lengths(c):
    return np.linalg.norm(np.diff(c, axis=1), axis=2).sum(axis=1)


def _turning_per_metre(c):
    t = np.diff(c, axis=1)
    t /= np.maximum(np.linalg.norm(t, axis=2, keepdims=True), 1e-12)
    ang = np.arccos(np.clip(np.sum(t[:, 1:] * t[:, :-1], axis=2), -1.0, 1.0))
    return ang.sum(axis=1) / np.maximum(_lengths(c), 1e-9)


@pytest.fixture(scope="module")
def hair():
    return {st: synth.generate(st, seed=SEED, n_strands=N_STRANDS, points_per_strand=PPS)
            for st in synth.STYLES}


def test_styles_listed():
    for st in ("buzz", "short", "bob", "shoulder", "long_straight", "long_wavy", "curly"):
        assert st in synth.STYLES


@pytest.mark.parametrize("style", synth.STYLES)
def test_topology_box_and_bust(hair, style):
    s = hair[style]
    assert s.num_strands == N_STRANDS
    assert np.array_equal(s.offsets, np.arange(N_STRANDS + 1) * PPS)
    assert np.isfinite(s.points).all()
    lo, hi = HairGrid.default().bounds
    assert np.all(s.points >= lo) and np.all(s.points <= hi)
    d = bust.bust_sdf(s.points.astype(np.float64))
    assert d.min() >= -1e-4, f"{style}: point {1000 * d.min():.2f} mm inside the bust"


@pytest.mark.parametrize("style", synth.STYLES)
def test_roots_on_scalp(hair, style):
    c = _padded(hair[style])
    roots = c[:, 0]
    assert np.abs(bust.bust_sdf(roots)).max() < 1e-3
    ref, _ = bust.scalp_roots(10000, 0)
    d2 = np.sum((roots[:, None, :] - ref[None, :, :].astype(np.float64)) ** 2, axis=2)
    assert np.sqrt(d2.min(axis=1)).max() < 1e-5  # every root is a shipped scalp root
    assert len(np.unique(roots, axis=0)) == N_STRANDS
    # the second point leaves the skin outward
    assert np.all(bust.bust_sdf(c[:, 1]) > 0)


@pytest.mark.parametrize("style", synth.STYLES)
def test_equal_spacing(hair, style):
    seg = np.linalg.norm(np.diff(_padded(hair[style]), axis=1), axis=2)
    rel = seg.std(axis=1) / seg.mean(axis=1)
    assert np.median(rel) < 0.05  # chord vs arc on 0.2 mm buzz segments gives ~3%
    assert np.quantile(rel, 0.98) < 0.15


@pytest.mark.parametrize("style", synth.STYLES)
def test_length_range(hair, style):
    L = _lengths(_padded(hair[style]))
    lo, hi = MEAN_LENGTH[style]
    assert lo <= L.mean() <= hi, f"{style}: mean length {100 * L.mean():.1f} cm"


def test_families_differ(hair):
    mean = {st: _lengths(_padded(s)).mean() for st, s in hair.items()}
    assert mean["buzz"] < mean["short"] < mean["bob"] < mean["shoulder"] < mean["long_straight"]
    turn = {st: np.median(_turning_per_metre(_padded(s))) for st, s in hair.items()}
    assert turn["curly"] > 3.0 * turn["long_straight"]
    assert turn["long_wavy"] > 1.5 * turn["long_straight"]
    # long hair hangs below the chin, buzz/short stay on the head
    low = {st: np.quantile(s.points[:, 1], 0.05) for st, s in hair.items()}
    assert low["long_straight"] < 1.5 < 1.64 < low["short"]


def test_deterministic_and_seeded():
    a = synth.generate("shoulder", seed=4, n_strands=300, points_per_strand=30)
    b = synth.generate("shoulder", seed=4, n_strands=300, points_per_strand=30)
    c = synth.generate("shoulder", seed=5, n_strands=300, points_per_strand=30)
    assert a.equals(b)
    assert not np.allclose(a.points, c.points, atol=1e-3)
    n1 = synth.generate(None, seed=9, n_strands=200, points_per_strand=20)
    n2 = synth.generate(None, seed=9, n_strands=200, points_per_strand=20)
    assert n1.equals(n2)


def test_full_size_default():
    s = synth.generate("short", seed=2)
    assert s.num_strands == 10000 and s.num_points == 10000 * 100
    assert np.all(s.counts == 100)
    assert HairGrid.default().contains_world(s.points).all()
    assert bust.bust_sdf(s.points.astype(np.float64)).min() >= -1e-4


def test_overrides_cut_line_and_bangs():
    s = synth.generate("bob", seed=3, n_strands=500, points_per_strand=30, cut_y=1.63, cut_tilt=0.0,
                       bangs=False, frizz=0.0, flyaway_fraction=0.0)
    assert s.points[:, 1].min() > 1.63 - 0.004
    flat = synth.generate("bob", seed=3, n_strands=500, points_per_strand=30, cut_y=1.63,
                          cut_tilt=0.0, bangs=True, bangs_length_cm=8.0)
    assert not np.allclose(s.points, flat.points)
    # bangs strands hang over the forehead (in front of the face, above the eyes)
    c = _padded(flat, 30)
    lm = bust.landmarks()
    tips = c[:, -1]
    front = (tips[:, 2] > 0.05) & (np.abs(tips[:, 0] - lm["forehead"][0]) < 0.04)
    assert front.sum() > 5
    assert tips[front, 1].min() > lm["eye_image_left"][1]  # never over the eyes


def test_sample_params_ranges():
    rng = np.random.default_rng(0)
    for st in synth.STYLES:
        for _ in range(5):
            p = synth.sample_params(st, rng)
            assert isinstance(p, synth.StyleParams) and p.style == st
            assert p.parting in ("none", "side", "centre")
            assert 0 < p.length_min_cm <= p.length_max_cm
    p = synth.sample_params("buzz", rng)
    assert 0.5 <= p.length_min_cm and p.length_max_cm <= 2.0
    p = synth.sample_params("long_straight", rng)
    assert 35 <= p.length_min_cm and p.length_max_cm <= 70


def test_generate_from_params_matches_generate():
    p = synth.sample_params("curly", np.random.default_rng(21))
    a = synth.generate_from_params(p, seed=21, n_strands=200, points_per_strand=20)
    b = synth.generate("curly", seed=21, n_strands=200, points_per_strand=20)
    assert a.equals(b)


@pytest.mark.parametrize("kw", [dict(style="mohawk"), dict(n_strands=0), dict(points_per_strand=1),
                                dict(n_strands=10 ** 9), dict(bogus=1), dict(length_min_cm=50.0),
                                dict(parting="zigzag"), dict(curl_radius=-0.01)])
def test_bad_input(kw):
    kw = dict(kw)
    style = kw.pop("style", "bob")
    with pytest.raises(ValueError):
        synth.generate(style, seed=0, **{"n_strands": 50, "points_per_strand": 10, **kw})


def test_params_validation():
    with pytest.raises(ValueError, match="length_min_cm"):
        synth.StyleParams(style="bob", length_min_cm=30.0, length_max_cm=20.0)
    with pytest.raises(TypeError):
        synth.generate_from_params({"style": "bob"}, 0, 10, 10)
    p = dataclasses.replace(synth.StyleParams(), n_guides=3)
    s = synth.generate_from_params(p, 1, 100, 10)
    assert s.num_strands == 100


# ---------------------------------------------------------------------- synth_ops
def test_resample_curves_matches_numpy():
    rng = np.random.default_rng(0)
    c = np.cumsum(rng.normal(size=(20, 15, 3)) * 0.01, axis=1)
    arc = np.concatenate([np.zeros((20, 1)), np.cumsum(np.linalg.norm(np.diff(c, axis=1), axis=2), 1)], 1)
    keep = arc[:, -1] * rng.uniform(0.3, 1.0, 20)
    out = ops.resample_curves(c, keep, 9)
    for i in range(20):
        s = np.linspace(0, keep[i], 9)
        ref = np.stack([np.interp(s, arc[i], c[i, :, k]) for k in range(3)], axis=1)
        assert np.allclose(out[i], ref, atol=1e-6)
    assert np.allclose(ops.arc_lengths(c), arc)


def test_first_crossing_and_box():
    c = np.zeros((2, 5, 3))
    c[:, :, 0] = np.arange(5) * 0.1
    bad = ops.outside_box(c, np.array([-1.0, -1, -1]), np.array([0.25, 1, 1]))
    assert bad.tolist() == [[False, False, False, True, True]] * 2
    arc = ops.arc_lengths(c)
    assert np.allclose(ops.first_crossing_arc(c, arc, bad), 0.2)
    assert np.allclose(ops.first_crossing_arc(c, arc, np.zeros_like(bad)), 0.4)


def test_sdf_grid_matches_bust_sdf():
    g = ops.bust_sdf_grid()
    rng = np.random.default_rng(1)
    roots, normals = bust.scalp_roots(10000, 0)
    p = roots[:2000].astype(np.float64) + normals[:2000] * rng.uniform(-0.01, 0.02, (2000, 1))
    d, grad = g.query(p)
    assert np.abs(d - bust.bust_sdf(p)).max() < 1e-3
    assert np.mean(np.sum(grad / np.linalg.norm(grad, axis=1, keepdims=True) * normals[:2000], 1)) > 0.95
    q = g.push(p, 0.003)
    assert bust.bust_sdf(q).min() > 0.0015


def test_farthest_point_sampling_spread():
    rng = np.random.default_rng(2)
    x = rng.random((500, 3))
    idx = ops.farthest_point_sampling(x, 40)
    assert len(np.unique(idx)) == 40

    def min_gap(sel):
        d = np.linalg.norm(x[sel][:, None] - x[sel][None], axis=2)
        return d[np.triu_indices(len(sel), 1)].min()
    assert min_gap(idx) > 2 * min_gap(rng.choice(500, 40, replace=False))
    with pytest.raises(ValueError):
        ops.farthest_point_sampling(x, 0)
