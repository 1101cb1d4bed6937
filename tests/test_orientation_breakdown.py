"""scripts/orientation_breakdown.py: the ground truth's half-split noise measure and the
Gabor input's angle error."""
import numpy as np
import pytest
from script_loader import load_script

from kernels.grid import HairGrid


@pytest.fixture(scope="module")
def ob():
    return load_script("scripts/orientation_breakdown.py")


def _strands(directions, grid, n_points=20):
    """Straight strands on a 4x4 lattice of roots in the grid's middle, all of one length;
    strand k runs along ``directions[k % len(directions)]``."""
    c = np.asarray(grid.voxel_to_world(np.array([[64.0, 64.0, 48.0]])), dtype=np.float64)[0]
    h = grid.voxel_size
    pts, off = [], [0]
    k = 0
    for i in range(4):
        for j in range(4):
            for _ in range(2):  # two strands per root: one of each half
                d = np.asarray(directions[k % len(directions)], dtype=np.float64)
                root = c + h * np.array([0.0, 3.0 * i, 3.0 * j]) - 5 * h * d
                pts.append(root + np.outer(np.arange(n_points) * 0.5 * h, d))
                off.append(off[-1] + n_points)
                k += 1
    return np.concatenate(pts).astype(np.float32), np.array(off, dtype=np.int64)


def test_parallel_strands_have_no_sampling_noise(ob):
    g = HairGrid.default()
    p, o = _strands([(1.0, 0.0, 0.0)], g)
    assert ob.half_split_l2(p, o, g) == pytest.approx(0.0, abs=1e-6)


def test_opposed_halves_differ_by_two(ob):
    g = HairGrid.default()
    p, o = _strands([(1.0, 0.0, 0.0), (-1.0, 0.0, 0.0)], g)  # even strands +x, odd -x
    assert ob.half_split_l2(p, o, g) == pytest.approx(2.0, abs=1e-5)


def test_perpendicular_halves_differ_by_sqrt2(ob):
    g = HairGrid.default()
    p, o = _strands([(1.0, 0.0, 0.0), (0.0, 1.0, 0.0)], g)
    assert ob.half_split_l2(p, o, g) == pytest.approx(np.sqrt(2.0), abs=1e-5)


def test_input_angle_error_is_undirected_and_masked(ob):
    rng = np.random.default_rng(1)
    a = rng.uniform(-np.pi, np.pi, (16, 16))
    dir2d = np.stack([np.cos(a), np.sin(a)], -1)
    mask = np.ones((16, 16), bool)
    theta = np.mod(a, np.pi)  # same lines, sign dropped
    assert ob.input_angle_error_deg(theta, dir2d, mask) == pytest.approx(0.0, abs=1e-5)
    assert ob.input_angle_error_deg(np.mod(a + np.radians(10), np.pi), dir2d, mask) == pytest.approx(10.0, abs=1e-4)
    off = np.mod(a + np.pi / 2, np.pi)
    off[:, :8] = theta[:, :8]  # left half exact, right half perpendicular
    assert ob.input_angle_error_deg(off, dir2d, mask) == pytest.approx(45.0, abs=1e-4)  # median of 0s and 90s
    left = np.zeros((16, 16), bool)
    left[:, :8] = True
    assert ob.input_angle_error_deg(off, dir2d, left) == pytest.approx(0.0, abs=1e-5)
    dir2d[:, :] = 0
    assert np.isnan(ob.input_angle_error_deg(theta, dir2d, mask))


def test_gaussian_blur_matches_scipy(ob):
    ndimage = pytest.importorskip("scipy.ndimage")
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(3)
    x = rng.standard_normal((2, 9, 11, 13)).astype(np.float32)
    for sigma in (1.0, 1.5):
        got = ob._gaussian_blur3d(torch.from_numpy(x), sigma).numpy()
        want = np.stack([ndimage.gaussian_filter(c, sigma, mode="constant", truncate=4.0) for c in x])
        np.testing.assert_allclose(got, want, atol=1e-5)


def test_smoothed_gt_l2(ob):
    ndimage = pytest.importorskip("scipy.ndimage")
    occ = np.zeros((12, 12, 12), np.uint8)
    occ[3:9, 3:9, 3:9] = 1
    ori = np.zeros((12, 12, 12, 3), np.float32)
    ori[occ.astype(bool)] = (0.0, 0.6, 0.8)
    assert ob.smoothed_gt_l2(ori, occ, 1.0) == pytest.approx(0.0, abs=1e-6)  # a uniform field keeps
    # a random unit field on a random occupancy against a scipy reference of the same recipe
    rng = np.random.default_rng(5)
    occ = (rng.random((12, 14, 10)) < 0.4).astype(np.uint8)
    v = rng.standard_normal((12, 14, 10, 3)).astype(np.float32)
    ori = v / np.linalg.norm(v, axis=-1, keepdims=True) * occ[..., None]
    for sigma in (1.0, 2.0):
        blur = np.stack([ndimage.gaussian_filter(ori[..., c], sigma, mode="constant", truncate=4.0)
                         for c in range(3)], -1)[occ.astype(bool)]
        blur /= np.linalg.norm(blur, axis=-1, keepdims=True)
        want = np.linalg.norm(blur - ori[occ.astype(bool)], axis=-1).mean()
        assert ob.smoothed_gt_l2(ori, occ, sigma) == pytest.approx(want, rel=1e-4)
    assert ob.smoothed_gt_l2(ori, occ, 2.0) > ob.smoothed_gt_l2(ori, occ, 1.0)  # a wider blur moves more
    assert np.isnan(ob.smoothed_gt_l2(ori, np.zeros_like(occ), 1.0))
