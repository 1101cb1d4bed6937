"""Strand and image metrics against brute-force numpy references."""
import numpy as np
import pytest
import torch

from kernels.grid import HairGrid
from kernels.match import match_points
from kernels.strands import Strands
from pipeline.metrics.image import angle_between_maps, image_orientation_l1
from pipeline.metrics.strands import strand_fidelity


def brute_match(q, qt, r, rt, d, a, directed=False):
    dist = np.linalg.norm(q[:, None, :] - r[None, :, :], axis=-1)
    c = qt @ rt.T
    if not directed:
        c = np.abs(c)
    return ((dist <= d) & (c >= np.cos(np.radians(a)))).any(axis=1)


def unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


@pytest.mark.parametrize("directed", [False, True])
def test_match_points_equals_brute_force(devices, directed):
    rng = np.random.default_rng(0)
    q = rng.random((700, 3)).astype(np.float32) * 0.05
    r = rng.random((900, 3)).astype(np.float32) * 0.05
    qt = unit(rng.normal(size=(700, 3))).astype(np.float32)
    rt = unit(rng.normal(size=(900, 3))).astype(np.float32)
    ref = brute_match(q, qt, r, rt, 0.004, 40, directed)
    assert 0.05 < ref.mean() < 0.95  # the case is non-trivial
    for dev in devices:
        t = lambda a: torch.tensor(a, device=dev)
        got = match_points(t(q), t(qt), t(r), t(rt), 0.004, 40, directed).cpu().numpy().astype(bool)
        np.testing.assert_array_equal(got, ref)


def test_match_points_validates():
    z = torch.zeros(3, 3)
    with pytest.raises(ValueError, match="distance"):
        match_points(z, z, z, z, 0.0, 10)
    with pytest.raises(ValueError, match="angle"):
        match_points(z, z, z, z, 0.01, 200)


def test_strand_fidelity_identical_shifted_and_disjoint():
    t = np.linspace(0, 1, 60)[:, None]
    base = [np.c_[np.full_like(t, x), 1.5 + 0.2 * t, 0.05 * np.sin(3 * t)] for x in np.linspace(-0.1, 0.1, 12)]
    a = Strands.from_list(base)
    same = strand_fidelity(a, a)
    for v in same.values():
        assert v["precision"] == pytest.approx(1.0) and v["recall"] == pytest.approx(1.0)
    # shifted by 2.5 mm: fails the 2 mm threshold, passes 3 mm and 4 mm
    b = a.similarity(translation=(0.0, 0.0, 0.0025))
    m = strand_fidelity(b, a)
    assert m["2mm_20deg"]["f1"] == pytest.approx(0.0)
    assert m["3mm_30deg"]["f1"] == pytest.approx(1.0) and m["4mm_40deg"]["f1"] == pytest.approx(1.0)
    # half the strands missing: precision stays 1, recall drops to ~1/2
    half = a.subset(np.arange(0, 12, 2))
    h = strand_fidelity(half, a)["2mm_20deg"]
    assert h["precision"] == pytest.approx(1.0)
    assert h["recall"] == pytest.approx(0.5, abs=0.02)
    assert h["f1"] == pytest.approx(2 * 0.5 / 1.5, abs=0.02)


def test_image_orientation_l1_reference():
    g = HairGrid.default()
    n = 256
    rng = np.random.default_rng(1)
    theta = rng.random((n, n)) * np.pi
    mask = np.zeros((n, n), bool)
    mask[60:200, 40:220] = True
    # strands of two points each, random directions, inside the box
    roots = g.origin + np.array([0.2, 0.2, 0.2]) * g.extent + rng.random((300, 3)) * 0.6 * g.extent
    dirs = unit(rng.normal(size=(300, 3))) * 0.004
    s = Strands.from_list([np.stack([r, r + d]) for r, d in zip(roots, dirs)])
    # numpy reference, point by point
    tan = s.tangents()
    vals = []
    for p, tt in zip(s.points, tan):
        q = g.world_to_pixel(p.astype(np.float64), n)
        ix, iy = int(np.floor(q[0])), int(np.floor(q[1]))
        if not (0 <= ix < n and 0 <= iy < n and mask[iy, ix]):
            continue
        u = tt[:2] / np.linalg.norm(tt[:2])
        m = np.array([np.cos(theta[iy, ix]), np.sin(theta[iy, ix])])
        vals.append(min(np.abs(u - m).sum(), np.abs(u + m).sum()))
    assert len(vals) > 50
    assert image_orientation_l1(s, theta, mask, g, visible_only=False) == pytest.approx(np.mean(vals), rel=1e-5)
    # a map that agrees with the strands gives 0
    th2 = theta.copy()
    q = g.world_to_pixel(s.points.astype(np.float64), n)
    ix, iy = np.floor(q[:, 0]).astype(int), np.floor(q[:, 1]).astype(int)
    th2[iy, ix] = np.arctan2(tan[:, 1], tan[:, 0]) % np.pi
    iso = np.ones((n, n), bool)
    # collisions of several points in one pixel make that pixel disagree; keep unique ones
    keys, cnt = np.unique(iy * n + ix, return_counts=True)
    iso.flat[keys[cnt > 1]] = False
    assert image_orientation_l1(s, th2, mask & iso, g, visible_only=False) < 1e-5


def test_angle_between_maps():
    a = np.zeros((4, 4))
    b = np.full((4, 4), np.radians(170))  # 10 degrees away, undirected
    assert angle_between_maps(a, b, np.ones((4, 4), bool)) == pytest.approx(10.0)


def test_map_validation():
    s = Strands.from_list([np.zeros((2, 3))])
    with pytest.raises(ValueError, match="square"):
        image_orientation_l1(s, np.zeros((4, 5)), np.zeros((4, 5), bool))


def test_image_orientation_l1_counts_visible_points_only():
    """A sheet of horizontal strands hides a vertical strand behind it: against a
    horizontal map only the hidden strand disagrees, so the visible-only metric is ~0
    and the all-points one is not."""
    g = HairGrid.default()
    c = g.voxel_to_world(np.array([64.0, 64.0, 20.0]))
    px = g.pixel_size(256)
    x = np.linspace(-0.03, 0.03, 61)
    sheet = [np.stack([c[0] + x, np.full_like(x, c[1] + k * px), np.full_like(x, c[2])], 1)
             for k in range(-12, 13)]
    y = np.linspace(-0.02, 0.02, 41)
    back = np.stack([np.full_like(y, c[0]), c[1] + y, np.full_like(y, c[2] - 0.03)], 1)
    s = Strands.from_list(sheet + [back])
    theta = np.zeros((256, 256))
    mask = np.ones((256, 256), bool)
    vis = image_orientation_l1(s, theta, mask, g)
    every = image_orientation_l1(s, theta, mask, g, visible_only=False)
    assert vis < 0.02
    n_back = len(back) / s.num_points
    assert every == pytest.approx(2.0 * n_back, rel=0.1)  # (0,1) vs (1,0): L1 = 2


def test_front_render_is_kept_per_strand_content():
    """The metrics share one front render of the same strands (kept by content): a kept
    render equals a fresh one, and strands that differ in one coordinate render afresh."""
    import pipeline.metrics.image as mi
    from kernels.raster import rasterize_strands
    from pipeline.data.synth import generate

    g = HairGrid.default()
    s = generate("bob", seed=1, n_strands=800, points_per_strand=30)
    mi._last_render.clear()
    a = mi.front_render(s, g, 256)
    assert mi.front_render(Strands(s.points.copy(), s.offsets.copy()), g, 256) is a
    fresh = rasterize_strands(*s.to_torch("cpu"), g, 256)
    for name in fresh._fields:
        assert torch.equal(getattr(a, name), getattr(fresh, name)), name
    moved = s.points.copy()
    moved[5, 0] += 1e-3
    assert mi.front_render(Strands(moved, s.offsets.copy()), g, 256) is not a
    assert mi.front_render(s, g, 128) is not a
