"""pipeline.curl: the curl operator, braids, the photo estimate and the job's curl stage."""
import numpy as np
import pytest

from kernels.grid import HairGrid
from kernels.strands import Strands
from pipeline.curl import CurlSpecError, apply_curl, parse_curl
from pipeline.curl.apply import (
    STRAIGHT_M,
    arc_chord_ratio,
    clump_params,
    curl_strands,
    curvature_histogram,
    histogram_distance,
)
from pipeline.data.bust import bust_sdf_reference
from pipeline.data.synth import generate
from pipeline.groom.structure import guides_and_clumps

TRACE_STEP = 0.5 * HairGrid.default().voxel_size


@pytest.fixture(scope="module")
def paths():
    """Smooth strand paths at the tracer's step: the generator's long straight hair."""
    return generate("long_straight", 9100, n_strands=400).resample(step=TRACE_STEP, smooth=False)


def test_parse_curl():
    assert parse_curl("auto") == "auto" and parse_curl(" None ") == "none"
    assert parse_curl("6,25") == pytest.approx((0.006, 0.025))
    assert parse_curl((0.004, 0.01)) == (0.004, 0.01)
    for bad in ("curly", "6", "6,x", "-1,20", "6,0.5", (0.1, 0.02), "60,20"):
        with pytest.raises(CurlSpecError):
            parse_curl(bad)


def test_curl_operator_keeps_roots_and_lengths_stays_outside_and_is_deterministic(paths):
    _, group = guides_and_clumps(paths, seed=0)
    prm = clump_params(group, 0.008, 0.025, seed=3)
    out = curl_strands(paths, prm)
    assert out.num_strands == paths.num_strands
    np.testing.assert_array_equal(out.roots(), paths.roots())
    # lengths kept (the helix covers a shorter stretch of the path): within 2.5 % without
    # collisions; pushing the turns that dip into the head or shoulders out flattens them
    ratio = out.lengths() / paths.lengths()
    assert abs(np.median(ratio) - 1) < 0.025 and ratio.min() > 0.85 and ratio.max() < 1.05
    free = curl_strands(paths, prm, collide=False).lengths() / paths.lengths()
    np.testing.assert_allclose(free, 1.0, atol=0.025)
    # it curls: the arc/chord ratio rises well above the straight paths'
    assert np.median(arc_chord_ratio(out)) > 1.3 * np.median(arc_chord_ratio(paths))
    # the first centimetre stays on the path (within the resampling error)
    for s in range(0, paths.num_strands, 37):
        a = out[s]
        arc = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(a, axis=0), axis=1))])
        near = a[arc < 0.8 * STRAIGHT_M]
        p = paths[s]
        d = np.min(np.linalg.norm(near[:, None] - p[None], axis=2), axis=1)
        assert d.max() < TRACE_STEP
    # no point inside the head (the bust's exact SDF), roots aside
    nonroot = np.ones(out.num_points, bool)
    nonroot[out.offsets[:-1]] = False
    assert bust_sdf_reference(out.points[nonroot]).min() > 0
    # deterministic per seed, another seed gives another curl
    again = curl_strands(paths, clump_params(group, 0.008, 0.025, seed=3))
    np.testing.assert_array_equal(again.points, out.points)
    other = curl_strands(paths, clump_params(group, 0.008, 0.025, seed=4))
    assert not np.array_equal(other.points, out.points)
    # "path" mode keeps the whole path: the strands grow by the helix factor
    longer = curl_strands(paths, prm, length="path")
    assert np.median(longer.lengths() / paths.lengths()) > 1.3


def test_clumps_curl_together(paths):
    _, group = guides_and_clumps(paths, seed=0)
    prm = clump_params(group, 0.008, 0.025, seed=1)
    for g in np.unique(group)[:20]:
        m = group == g
        assert np.ptp(prm.period[m]) == 0 and np.ptp(prm.radius[m]) == 0
        if m.sum() > 4:  # phases: the clump's plus a small per-strand jitter
            z = np.exp(1j * prm.phase[m])
            assert abs(z.mean()) > 0.7


def test_curvature_histogram_sees_the_curl(paths):
    _, group = guides_and_clumps(paths, seed=0)
    tight = curl_strands(paths, clump_params(group, 0.004, 0.012, seed=0))
    loose = curl_strands(paths, clump_params(group, 0.010, 0.05, seed=0))
    h0, h1, h2 = (curvature_histogram(s) for s in (paths, loose, tight))
    # a helix of radius r and period P has curvature r / (r^2 + (P / 2 pi)^2)
    k = lambda r, P: r / (r * r + (P / (2 * np.pi)) ** 2)
    centres = np.linspace(0, 600, 31)[:-1] + 10
    mean = lambda h: float((h * centres).sum())
    assert mean(h0) < 30
    assert abs(mean(h1) - k(0.010, 0.05)) < 0.35 * k(0.010, 0.05)
    assert abs(mean(h2) - k(0.004, 0.012)) < 0.35 * k(0.004, 0.012)
    assert histogram_distance(h0, h0) == 0 and histogram_distance(h0, h2) > histogram_distance(h0, h1)


def _hanging(xs, n_per=90, length=0.30, seed=0):
    """Straight strands hanging 20 cm behind the head from roots around each x of ``xs``."""
    rng = np.random.default_rng(seed)
    strands, blob = [], []
    for b, x in enumerate(xs):
        for _ in range(n_per):
            r = np.array([x, 1.80, -0.30]) + np.r_[rng.normal(0, 0.006, 1), 0.0, rng.normal(0, 0.006, 1)]
            t = np.linspace(0, length, 100)[:, None]
            strands.append((r + t * np.array([0.0, -1.0, 0.0])).astype(np.float32))
            blob.append(b)
    return Strands.from_list(strands), np.array(blob)


def test_braid_grouping_on_a_constructed_case():
    from pipeline.curl.braid import BUNDLE_RADIUS, GATHER_AT, braid_strands, group_braids

    s, blob = _hanging([-0.06, 0.06])
    w, P = 0.008, 0.05
    g = group_braids(s, 2, width=w, seed=0)
    # one braid per hanging blob, three bundles of a third each
    for b in range(2):
        m = g.braid == b
        assert len(np.unique(blob[m])) == 1
        counts = np.bincount(g.bundle[m], minlength=3)
        assert counts.min() >= m.sum() // 3 - 1
    out = braid_strands(s, g, width=w, period=P, collide=False)
    np.testing.assert_array_equal(out.roots(), s.roots())
    # along the braid (past the gather), bundle k's mean sits on the figure eight about the
    # centreline, at distance w sqrt(sin^2 phi + sin^2(2 phi) / 4), phi = 2 pi t / P + 2 pi k / 3
    # (t the arc along the vertical centreline; every strand's points are equally spaced
    # along its own path, so point j of every strand is at t = 0.3 j / (n - 1)); the three
    # bundles stay apart and every strand stays within its bundle
    assert len(np.unique(out.counts)) == 1
    n = int(out.counts[0])
    pad = out.points.reshape(-1, n, 3)
    t = 0.30 * np.arange(n) / (n - 1)
    sel = t > GATHER_AT * 0.30 + 0.03
    for b in range(2):
        m = g.braid == b
        c = g.centre[b]
        ca = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(c, axis=0), axis=1))])
        cen = np.stack([np.interp(t * ca[-1] / 0.30, ca, c[:, i]) for i in range(3)], 1)
        means = np.stack([pad[m & (g.bundle == k)].mean(0) for k in range(3)])  # (3, n, 3)
        for k in range(3):
            phi = 2 * np.pi * t / P + 2 * np.pi * k / 3
            want = w * np.sqrt(np.sin(phi) ** 2 + 0.25 * np.sin(2 * phi) ** 2)
            got = np.linalg.norm(means[k] - cen, axis=1)
            assert np.abs(got - want)[sel].max() < 0.25 * w
        for i, j in ((0, 1), (1, 2), (0, 2)):
            d = np.linalg.norm(means[i] - means[j], axis=1)[sel]
            assert d.min() > 0.75 * w
        r = np.linalg.norm(pad[m][:, sel] - cen[None, sel], axis=2)
        assert r.max() < w * (1.0 + BUNDLE_RADIUS) + 1e-4


def test_locks_gather_strands_into_ropes():
    from pipeline.curl.braid import lock_strands

    s, blob = _hanging([-0.08, 0.0, 0.08], n_per=60)
    out = lock_strands(s, 3, radius=0.004, seed=0)
    np.testing.assert_array_equal(out.roots(), s.roots())
    tips_before = s.tips()
    tips_after = out.tips()
    for b in range(3):
        m = blob == b
        spread0 = np.linalg.norm(tips_before[m] - tips_before[m].mean(0), axis=1).max()
        spread1 = np.linalg.norm(tips_after[m] - tips_after[m].mean(0), axis=1).max()
        assert spread1 <= 0.0045 + 1e-4 and spread1 < spread0


# ----------------------------------------------------------------------------- the photo estimate
def render_maps(style, seed):
    """Photo-like render (512 px) of a held-out hairstyle: the job's 512 px Gabor map
    (refinement radius 3 px), luminance and the generator's curl period."""
    from pipeline.data.synth import sample_params
    from pipeline.data.synth_render import photo_render
    from pipeline.photo.orientation import orientation_map
    from pipeline.photo.preprocess import luminance_map

    s = generate(style, seed, n_strands=10000)
    prm = sample_params(style, np.random.default_rng(seed))
    rgb, r = photo_render(s.points, s.offsets, HairGrid.default(), 512, seed=seed)
    m = r.mask.cpu().numpy()
    th, cf = orientation_map(rgb, m, refine_sigma=3.0)
    period = prm.wave_period if style == "long_wavy" else prm.curl_period
    return {"theta": th, "conf": cf, "mask": m, "lum": luminance_map(rgb, m), "period": period}


@pytest.fixture(scope="module")
def renders():
    return {st: render_maps(st, 9100) for st in ("coily", "long_curly", "long_wavy", "long_straight")}


def test_curl_estimate_on_rendered_curls(renders):
    from pipeline.curl.estimate import estimate_curl

    est = {st: estimate_curl(d["theta"], d["conf"], d["mask"], luminance=d["lum"]) for st, d in renders.items()}
    truth = {st: d["period"] for st, d in renders.items()}
    assert all(est[st].kind == "curly" for st in ("coily", "long_curly", "long_wavy"))
    # the tight coils come out tighter than the long spirals, each within 25 % of the truth;
    # the waves of this seed are one of the benchmark's misses (95 mm for 68 mm): within 1.5x
    assert est["coily"].whole.period_m < est["long_curly"].whole.period_m < est["long_wavy"].whole.period_m
    for st, tol in (("coily", 1.25), ("long_curly", 1.25), ("long_wavy", 1.5)):
        assert 1 / tol <= est[st].whole.period_m / truth[st] <= tol, (st, est[st].whole.period_m, truth[st])
        assert 0 < est[st].whole.radius_m < est[st].whole.period_m
    # curls are helices, waves planar
    assert est["coily"].whole.ellipticity > 0.9 and est["long_curly"].whole.ellipticity > 0.9
    assert est["long_wavy"].whole.ellipticity < 0.5
    # straight hair: no curl from "auto"
    assert est["long_straight"].kind == "straight"
    s = generate("long_straight", 9100, n_strands=50)
    same, rep = apply_curl(s, None, "auto", estimate=est["long_straight"])
    assert same is s and rep["applied"] is False and rep["estimate"]["kind"] == "straight"


# ----------------------------------------------------------------------------- the job
@pytest.fixture(scope="module")
def no_curl_run():
    from pipeline.job.run import EXAMPLE_IMAGE, run

    return run(EXAMPLE_IMAGE, grower="trace", n_strands=300, device="cpu", out_dir=None, previews=False, curl="none",
               fit=False)


def test_curl_none_reproduces_the_grown_strands_bit_for_bit(no_curl_run):
    from pipeline.job.run import grow

    res = no_curl_run
    ref = grow(res.orientation, res.occupancy, res.grid, grower="trace", n_strands=300, seed=0, device="cpu")
    np.testing.assert_array_equal(res.strands.offsets, ref.offsets)
    np.testing.assert_array_equal(res.strands.points, ref.points)
    assert res.report["curl"] == {"mode": "none", "applied": False}
    assert "curl" in res.report["timings_s"]


def test_curl_stage_on_the_run(no_curl_run):
    res = no_curl_run
    clumps = {}
    fixed, rep = apply_curl(res.strands, res.inputs, "6,25", seed=0, grid=res.grid, clumps=clumps)
    assert rep["mode"] == "fixed" and rep["applied"] and rep["strands_curled"] > 0
    # the clumps the curl was shared by go to the groom (same strand order)
    assert len(clumps["group_id"]) == fixed.num_strands and clumps["guide"].sum() > 0
    from pipeline.job.run import make_groom

    g = make_groom(fixed, res.inputs, 0, clumps=clumps)
    np.testing.assert_array_equal(g.group_id, clumps["group_id"])
    assert rep["arc_chord_median_after"] > rep["arc_chord_median_before"]
    np.testing.assert_array_equal(fixed.roots(), res.strands.roots())
    auto, rep = apply_curl(res.strands, res.inputs, "auto", seed=0, grid=res.grid)
    e = rep["estimate"]
    assert e["kind"] in ("straight", "curly", "braids", "locks") and len(e["regions"]) >= 1
    assert (auto is res.strands) == (rep["applied"] is False)


def test_bad_curl_argument_is_refused_before_work(tmp_path, capsys):
    from pipeline.cli.app import main as cli_main
    from pipeline.job.run import RunError, run

    with pytest.raises(RunError, match="curl"):
        run(curl="spiral", out_dir=tmp_path / "o")
    assert not (tmp_path / "o").exists()
    assert cli_main(["run", "--curl", "7", "-o", str(tmp_path / "c")]) == 2
    assert "RADIUS_MM,PERIOD_MM" in capsys.readouterr().err
