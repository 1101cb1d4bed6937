"""The tied-up, coily and long curly families of pipeline.data.synth: validity and the
properties that define each family, measured here with plain numpy from the returned
points (no generator internals). Every property test also runs on a family that must
fail it (long_straight, shoulder), so the measurement can tell them apart."""
import dataclasses

import numpy as np
import pytest

from kernels.grid import HairGrid
from pipeline.data import bust, synth

NEW = ("ponytail", "bun", "braids", "coily", "long_curly")
N_STRANDS, PPS, SEED = 500, 80, 11


def _gen(style, **kw):
    return synth.generate(style, seed=SEED, n_strands=N_STRANDS, points_per_strand=PPS, **kw)


@pytest.fixture(scope="module")
def hair():
    out = {st: _gen(st) for st in NEW + ("long_straight", "shoulder", "curly")}
    out["braid1"] = _gen("braids", n_braids=1)
    out["braid2"] = _gen("braids", n_braids=2, tie_azimuth=1.0, tie_elevation=-0.3)
    return out


def _padded(s):
    return s.points.astype(np.float64).reshape(s.num_strands, -1, 3)


def _lengths(c):
    return np.linalg.norm(np.diff(c, axis=1), axis=2).sum(axis=1)


def _turns_per_cm(c):
    """Median over strands of the total turning angle / 2 pi per cm of strand."""
    t = np.diff(c, axis=1)
    t /= np.maximum(np.linalg.norm(t, axis=2, keepdims=True), 1e-12)
    ang = np.arccos(np.clip(np.sum(t[:, 1:] * t[:, :-1], axis=2), -1.0, 1.0)).sum(axis=1)
    return float(np.median(ang / (2 * np.pi) / np.maximum(100 * _lengths(c), 1e-9)))


# ---------------------------------------------------------------------- validity
@pytest.mark.parametrize("key", NEW + ("braid1", "braid2"))
def test_valid(hair, key):
    s = hair[key]
    c = _padded(s)
    assert s.num_strands == N_STRANDS and np.all(s.counts == PPS)
    assert np.isfinite(s.points).all()
    assert HairGrid.default().contains_world(s.points).all()
    d = bust.bust_sdf(s.points.astype(np.float64))
    assert d.min() >= -0.0005, f"{key}: a point {-1000 * d.min():.2f} mm inside the bust"
    roots = c[:, 0]
    assert np.abs(bust.bust_sdf(roots)).max() < 0.002  # on the scalp
    assert bust.in_scalp(roots + 1e-3 * (roots - bust.head_center())).mean() > 0.98
    assert np.all(_lengths(c) > 0.02)  # every strand reaches past its root


@pytest.mark.parametrize("style", ("ponytail", "bun", "braids"))
def test_tied_hair_goes_over_the_head_not_past_the_face(style):
    # front-hairline roots and a nape tie are nearly opposite about the head centre:
    # their combed path must go over the crown, not down the cheek
    eye_y = bust.landmarks()["eye_image_left"][1]
    for seed in (1, 3, 5):
        s = synth.generate(style, seed=seed, n_strands=300, points_per_strand=60)
        p = s.points
        front_low = (p[:, 2] > 0.0) & (p[:, 1] < eye_y - 0.02)
        assert not front_low.any(), f"{style} seed {seed}: {int(front_low.sum())} points in front, below the eyes"


def test_deterministic_and_seeded():
    for st in NEW:
        a = synth.generate(st, seed=4, n_strands=120, points_per_strand=30)
        b = synth.generate(st, seed=4, n_strands=120, points_per_strand=30)
        c = synth.generate(st, seed=5, n_strands=120, points_per_strand=30)
        assert a.equals(b), st
        assert not np.allclose(a.points, c.points, atol=1e-3), st


def test_parameter_ranges_and_validation():
    rng = np.random.default_rng(3)
    for _ in range(10):
        p = synth.sample_params("ponytail", rng)
        assert -0.35 <= p.tie_elevation <= 0.9 and 0.008 <= p.tie_radius <= 0.014
        b = synth.sample_params("braids", rng)
        assert b.n_braids in (1, 2) and 0.045 <= b.braid_period <= 0.065
        k = synth.sample_params("coily", rng)
        assert k.curl_period <= 0.011 and k.volume >= 0.03
        lc = synth.sample_params("long_curly", rng)
        assert lc.length_min_cm >= 55 and lc.curl_radius >= 0.005
    for bad in (dict(n_braids=3), dict(tie_radius=0.1), dict(bun_radius=0.0), dict(tie_elevation=2.0)):
        with pytest.raises(ValueError, match=next(iter(bad))):
            dataclasses.replace(synth.StyleParams(style="braids"), **bad)
    assert set(synth.BASE_STYLES) | set(NEW) == set(synth.STYLES)
    assert synth.BASE_STYLES == ("buzz", "short", "bob", "shoulder", "long_straight", "long_wavy", "curly")


# ---------------------------------------------------------------------- ponytail
def _best_meeting_point(c, radius):
    """(fraction, point): the largest fraction of strands that pass within ``radius`` (m)
    of one point, over candidate points taken from every 10th strand's free part."""
    rng = np.random.default_rng(0)
    cand = c[::10, 5:].reshape(-1, 3)
    cand = cand[rng.choice(len(cand), min(len(cand), 600), replace=False)]
    best, where = 0.0, None
    pts = c.reshape(-1, 3)
    for i in range(0, len(cand), 50):
        q = cand[i:i + 50]
        d2 = np.zeros((len(q), len(pts)))
        for k in range(3):
            d2 += (q[:, None, k] - pts[None, :, k]) ** 2
        near = (d2 < radius ** 2).reshape(len(q), len(c), -1).any(axis=2).mean(axis=1)
        j = int(np.argmax(near))
        if near[j] > best:
            best, where = float(near[j]), q[j]
    return best, where


def test_ponytail_strands_meet_at_one_point(hair):
    frac, p = _best_meeting_point(_padded(hair["ponytail"]), 0.016)
    assert frac > 0.9, f"only {100 * frac:.0f}% of the ponytail's strands meet near one point"
    assert p[2] < bust.head_center()[2]  # behind the head centre
    assert bust.bust_sdf(p[None].astype(np.float64))[0] > 0.004  # off the skin, on the tie
    for other in ("long_straight", "shoulder"):
        f, _ = _best_meeting_point(_padded(hair[other]), 0.016)
        assert f < 0.5, f"{other}: {100 * f:.0f}% of strands meet near one point"


# ---------------------------------------------------------------------- bun
def _off_scalp_spread(s):
    """(fraction of points > 1.5 cm off the bust, 95th percentile of their distance to
    their median point (m))."""
    p = s.points.astype(np.float64)
    far = p[bust.bust_sdf(p) > 0.015]
    if len(far) == 0:
        return 0.0, np.inf
    return len(far) / len(p), float(np.quantile(np.linalg.norm(far - np.median(far, axis=0), axis=1), 0.95))


def test_bun_is_compact(hair):
    frac, spread = _off_scalp_spread(hair["bun"])
    assert frac > 0.25 and spread < 0.05, (frac, spread)
    for other in ("long_straight", "ponytail", "coily"):
        _, sp = _off_scalp_spread(hair[other])
        assert sp > 0.08, f"{other}: off-scalp points within {100 * sp:.1f} cm"


# ---------------------------------------------------------------------- braids
def _kmeans3(x, iters=30):
    """Labels (N,) of 3-means of feature rows x (N, F): Lloyd iterations from the
    terciles along each of the first two principal axes, the lower inertia kept."""
    xc = x - x.mean(axis=0)
    axes = np.linalg.svd(xc, full_matrices=False)[2][:2]
    best = None
    for a in axes:
        order = np.argsort(xc @ a)
        c = np.array([x[part].mean(axis=0) for part in np.array_split(order, 3)])
        for _ in range(iters):
            lab = np.argmin(np.linalg.norm(x[:, None] - c[None], axis=2), axis=1)
            c = np.array([x[lab == k].mean(axis=0) if np.any(lab == k) else c[k] for k in range(3)])
        inertia = float(np.sum((x - c[lab]) ** 2))
        if best is None or inertia < best[0]:
            best = (inertia, lab)
    return best[1]


def _order_changes(s, y_top=1.58, band=0.005):
    """Split the strands that hang below ``y_top`` into three groups (3-means of where
    they cross five heights ``y_top .. y_top - 4 cm``: strands that go together), follow
    the groups' centroids down in height bands, and count (bands where the groups' order
    across the hair changes, fewest sign changes of one pair's difference, bands)."""
    c = _padded(s)
    heights = y_top - np.arange(5) * 0.01
    c = c[(c[..., 1] < heights[-1]).any(axis=1)]
    if len(c) < 30:
        return 0, 0, 0
    rows = np.arange(len(c))
    feat = np.concatenate([c[rows, np.argmax(c[..., 1] < h, axis=1)][:, [0, 2]] for h in heights], axis=1)
    lab = _kmeans3(feat)
    y_end = np.quantile(c[..., 1].min(axis=1), 0.5)
    cents = []
    for yb in np.arange(y_top, y_end, -band):
        sel = np.abs(c[..., 1] - yb) < 0.5 * band
        cb = []
        for k in range(3):
            m = sel & (lab == k)[:, None]
            if m.sum() < 3:
                break
            cb.append(c[m].mean(axis=0))
        if len(cb) == 3:
            cents.append(np.array(cb))
    if len(cents) < 3:
        return 0, 0, len(cents)
    cents = np.array(cents)  # (bands, 3, 3)
    rel = (cents - cents.mean(axis=1, keepdims=True))[..., [0, 2]].reshape(-1, 2)
    axis = np.linalg.svd(rel, full_matrices=False)[2][0]  # the wide direction across the hair
    proj = cents[..., [0, 2]] @ axis  # (bands, 3)
    order = np.argsort(proj, axis=1)
    changes = int(np.sum(np.any(order[1:] != order[:-1], axis=1)))
    swaps = []
    for a, b in ((0, 1), (0, 2), (1, 2)):
        sgn = np.sign(proj[:, a] - proj[:, b])
        swaps.append(int(np.sum(sgn[1:] != sgn[:-1])))
    return changes, min(swaps), len(cents)


def test_braid_bundles_interleave(hair):
    changes, pair_swaps, bands = _order_changes(hair["braid1"])
    assert changes >= 10 and pair_swaps >= 3, (changes, pair_swaps, bands)
    for other in ("long_straight", "long_curly"):
        ch, sw, nb = _order_changes(hair[other])
        assert nb >= 20, f"{other}: only {nb} height bands measured"
        assert ch < 6 and sw <= 2, f"{other}: {ch} order changes, {sw} swaps"


def test_twin_braids_hang_on_both_sides(hair):
    c = _padded(hair["braid2"])
    cx = bust.head_center()[0]
    low = c[..., 1] < 1.55
    x = c[..., 0][low] - cx
    assert (x < -0.03).mean() > 0.3 and (x > 0.03).mean() > 0.3  # two braids, one each side
    assert np.abs(x).min() > 0.02  # nothing hangs down the middle
    for side_sign in (-1, 1):
        changes, pair_swaps, _ = _order_changes_side(hair["braid2"], side_sign)
        assert changes >= 8 and pair_swaps >= 2, (side_sign, changes, pair_swaps)


def _order_changes_side(s, side_sign):
    c = _padded(s)
    cx = bust.head_center()[0]
    keep = np.sign(c[:, -1, 0] - cx) == side_sign
    sub = type(s)(c[keep].reshape(-1, 3).astype(np.float32), np.arange(int(keep.sum()) + 1) * c.shape[1])
    return _order_changes(sub)


# ---------------------------------------------------------------------- coily, long curly
def _head_thickness(s):
    """Median distance (m) from the bust of the points around the head (above the chin)."""
    p = s.points.astype(np.float64)
    p = p[p[:, 1] > bust.landmarks()["chin"][1]]
    return float(np.median(bust.bust_sdf(p)))


def test_coily_tight_and_voluminous(hair):
    tc = {k: _turns_per_cm(_padded(hair[k])) for k in ("coily", "curly", "long_straight", "shoulder")}
    assert tc["coily"] > 0.25, tc
    assert tc["coily"] > 2.0 * tc["curly"] and tc["coily"] > 5.0 * tc["long_straight"], tc
    th = {k: _head_thickness(hair[k]) for k in ("coily", "long_straight", "shoulder")}
    assert th["coily"] > 0.02 and th["coily"] > 2.0 * max(th["long_straight"], th["shoulder"]), th


def test_long_curly_longer_than_shoulder_and_curled(hair):
    L = {k: np.mean(_lengths(_padded(hair[k]))) for k in ("long_curly", "shoulder", "long_straight")}
    assert L["long_curly"] > 1.4 * L["shoulder"], L
    low = {k: np.quantile(hair[k].points[:, 1], 0.05) for k in ("long_curly", "shoulder")}
    assert low["long_curly"] < 1.5 and low["long_curly"] < low["shoulder"] - 0.03, low  # past the shoulders
    tc = {k: _turns_per_cm(_padded(hair[k])) for k in ("long_curly", "long_straight")}
    assert tc["long_curly"] > 3.0 * tc["long_straight"], tc
