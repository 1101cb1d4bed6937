"""Blue-noise root selection (kernels.roots): the parallel dart throw against the plain
sequential one, and the exact-count subset built on it."""
import numpy as np
import pytest
import torch

from kernels.roots import blue_noise_subset, poisson_disk_select


def dart_throw_reference(x, radius, seed):
    """Sequential dart throwing in the priority order of ``seed``: a point is kept when
    no kept point lies closer than ``radius`` (float32 distances, as the kernel)."""
    x = np.asarray(x, np.float32)
    order = np.random.default_rng(seed).permutation(len(x))
    r2 = np.float32(radius) ** 2
    kept = []
    for k in order:
        if kept:
            d = x[kept] - x[k]
            if np.any((d * d).sum(1) < r2):
                continue
        kept.append(int(k))
    return np.array(kept, np.int64)


def sphere_points(m, seed):
    v = np.random.default_rng(seed).normal(size=(m, 3))
    return (0.1 * v / np.linalg.norm(v, axis=1, keepdims=True) + [0.0, 1.7, 0.0]).astype(np.float32)


@pytest.mark.parametrize("radius", [0.004, 0.011, 0.03])
def test_parallel_dart_throw_matches_sequential(device, radius):
    """Same kept points in the same order as the one-by-one throw, on a box (3-D) and on
    a sphere (a surface, as the scalp), several seeds; the result is on the input's device."""
    boxes = np.random.default_rng(5).random((2311, 3)).astype(np.float32) * [0.2, 0.15, 0.1]
    for x in (boxes, sphere_points(3001, 2)):
        for seed in (0, 7):
            got = poisson_disk_select(torch.from_numpy(x).to(device), radius, seed=seed)
            assert got.device.type == torch.device(device).type
            want = dart_throw_reference(x, radius, seed)
            np.testing.assert_array_equal(got.cpu().numpy(), want)
            assert 1 < len(want) < len(x)


def test_dart_throw_is_maximal_and_disk_free():
    """No two kept points closer than the radius; every rejected point lies within it of
    a kept one (nothing more can be added)."""
    from scipy.spatial import cKDTree

    x = sphere_points(4000, 3)
    r = 0.012
    kept = poisson_disk_select(x, r, seed=1).numpy()
    t = cKDTree(x[kept])
    assert t.query(x[kept], k=2)[0][:, 1].min() >= r * (1 - 1e-5)
    rejected = np.setdiff1d(np.arange(len(x)), kept)
    assert t.query(x[rejected], k=1)[0].max() < r


@pytest.mark.parametrize("n", [1, 37, 500])
def test_blue_noise_subset_exact_count(device, n):
    """Exactly n distinct points, the first n darts of the throw at the radius returned,
    evenly spread (no two closer than that radius), reproducible per seed."""
    x = torch.from_numpy(sphere_points(6007, 4)).to(device)
    idx, r = blue_noise_subset(x, n, seed=3)
    assert idx.shape == (n,) and len(np.unique(idx)) == n and idx.dtype == np.int64
    if n > 1:
        throw = poisson_disk_select(x, r, seed=3).cpu().numpy()
        assert n <= len(throw) <= n + max(1, n // 1000)
        np.testing.assert_array_equal(idx, throw[:n])
        p = x.cpu().numpy()[idx]
        d = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.eye(n)
        assert d.min() >= r * (1 - 1e-5)
    again, r2 = blue_noise_subset(x, n, seed=3)
    np.testing.assert_array_equal(idx, again)
    assert r2 == r
    if n > 1:
        assert not np.array_equal(np.sort(blue_noise_subset(x, n, seed=4)[0]), np.sort(idx))


def test_blue_noise_subset_spreads_like_the_area_says():
    """On a sphere of known area: the dart radius is close to RADIUS_FACTOR sqrt(A/n)
    when the area is given, and the same subset comes out without the hint."""
    from kernels.roots import RADIUS_FACTOR

    x = sphere_points(8000, 6)
    area = 4 * np.pi * 0.1 ** 2
    a, ra = blue_noise_subset(x, 400, seed=0, area=area)
    b, rb = blue_noise_subset(x, 400, seed=0)
    assert 0.8 < ra / (RADIUS_FACTOR * np.sqrt(area / 400)) < 1.25
    assert len(np.intersect1d(a, b)) > 0.9 * 400  # the same throw up to the last few darts


def test_blue_noise_subset_edges_and_errors():
    x = sphere_points(50, 1)
    assert blue_noise_subset(x, 0)[0].shape == (0,)
    idx, _ = blue_noise_subset(x, 50, seed=2)
    assert sorted(idx.tolist()) == list(range(50))
    with pytest.raises(ValueError, match="cannot choose 51 of 50"):
        blue_noise_subset(x, 51)
    bad = x.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        blue_noise_subset(bad, 10)
    with pytest.raises(ValueError, match="must be \\(M, 3\\)"):
        poisson_disk_select(x[:, :2], 0.01)
    with pytest.raises(ValueError, match="radius"):
        poisson_disk_select(x, 0.0)
