"""kernels.sampling: distributions, reproducibility and ground truth lookups."""
import math

import numpy as np
import pytest
import torch

from kernels.grid import HairGrid
from kernels.sampling import random_occupied_seeds, sample_points
from kernels.strands import Strands
from kernels.voxelize import voxelize

GRID = HairGrid.default()
CENTER = (GRID.bounds[0] + GRID.bounds[1]) / 2


def _ks(samples, cdf):
    x = np.sort(samples)
    n = len(x)
    F = cdf(x)
    return max(np.max(np.arange(1, n + 1) / n - F), np.max(F - np.arange(n) / n))


def _maxwell_cdf(r, sigma):
    erf = np.vectorize(math.erf)
    a = r / sigma
    return erf(a / math.sqrt(2)) - math.sqrt(2 / math.pi) * a * np.exp(-a * a / 2)


def test_near_points_follow_gaussian(device):
    sigma = 0.004
    n_near, n_uni = 20000, 4000
    s = Strands.from_list([CENTER[None].astype(np.float32)])  # one vertex: offset = point - vertex
    out = sample_points(s.to_torch(device), GRID, n_near, n_uni, sigma, seed=7)
    assert out.points.shape == (n_near + n_uni, 3) and out.points.device.type == device
    near = out.points[:n_near].cpu().numpy().astype(np.float64) - CENTER
    # distance histogram vs the Maxwell law of |N(0, sigma^2 I)| (KS at alpha ~ 0.001)
    r = np.linalg.norm(near, axis=1)
    assert _ks(r, lambda x: _maxwell_cdf(x, sigma)) < 1.95 / math.sqrt(n_near)
    # each axis is N(0, sigma^2): histogram vs the Gaussian density
    edges = np.linspace(-3 * sigma, 3 * sigma, 13)
    for ax in range(3):
        h, _ = np.histogram(near[:, ax], bins=edges)
        erf = np.vectorize(math.erf)
        p = np.diff(0.5 * (1 + erf(edges / (sigma * math.sqrt(2)))))
        assert np.all(np.abs(h / n_near - p) < 5 * np.sqrt(p / n_near) + 1e-3)


def test_near_points_along_a_line_decay_with_distance(device):
    # a straight dense strand along x: the distance to the line is Rayleigh(sigma)
    sigma = 0.003
    x = np.linspace(-0.1, 0.1, 2001)
    line = np.stack([x, np.full_like(x, CENTER[1]), np.full_like(x, CENTER[2])], 1).astype(np.float32)
    out = sample_points(Strands.from_list([line]), GRID, 20000, 0, sigma, seed=3, device=device)
    p = out.points.cpu().numpy().astype(np.float64)
    d = np.hypot(p[:, 1] - CENTER[1], p[:, 2] - CENTER[2])
    assert _ks(d, lambda r: 1 - np.exp(-r * r / (2 * sigma * sigma))) < 1.95 / math.sqrt(len(d))
    assert abs(p[:, 0].mean()) < 0.005


def test_uniform_points_fill_the_box(device):
    s = Strands.from_list([CENTER[None].astype(np.float32)])
    n = 20000
    out = sample_points(s, GRID, 100, n, 0.01, seed=11, device=device)
    u = out.points[100:].cpu().numpy().astype(np.float64)
    lo, hi = GRID.bounds
    assert np.all(u >= lo - 1e-6) and np.all(u <= hi + 1e-6)
    for ax in range(3):
        t = (u[:, ax] - lo[ax]) / (hi[ax] - lo[ax])
        assert _ks(t, lambda x: np.clip(x, 0, 1)) < 1.95 / math.sqrt(n)
    # fraction of the whole sample far from the (single-vertex) strand ~ uniform share
    far = np.linalg.norm(out.points.cpu().numpy() - CENTER, axis=1) > 0.06
    assert abs(far.mean() - n / (n + 100) * (1 - (4 / 3 * math.pi * 0.06 ** 3) / np.prod(hi - lo))) < 0.01


def _strands():
    rng = np.random.default_rng(0)
    roots = CENTER + rng.normal(0, 0.05, (60, 3))
    t = np.linspace(0, 0.15, 40)[None, :, None]
    pts = roots[:, None, :] + t * np.array([0.2, -1.0, 0.1])
    return Strands.from_lengths(pts.reshape(-1, 3).astype(np.float32), np.full(60, 40))


def test_seed_reproduces_and_ground_truth_is_nearest_voxel(device):
    s = _strands()
    pts, off = s.to_torch(device)
    a = sample_points((pts, off), GRID, 3000, 1000, 0.005, seed=42)
    b = sample_points((pts, off), GRID, 3000, 1000, 0.005, seed=42)
    c = sample_points((pts, off), GRID, 3000, 1000, 0.005, seed=43)
    assert torch.equal(a.points, b.points) and torch.equal(a.occupancy, b.occupancy)
    assert not torch.equal(a.points, c.points)
    # same device: CPU and CUDA fields differ in the last bit; on CUDA the voxelizer's float
    # atomics add in launch order, so two calls may also differ in the last bit
    vf = voxelize((pts, off), GRID)
    ori, occ = vf.orientation.cpu().numpy(), vf.occupancy.cpu().numpy()
    p = a.points.cpu().numpy()
    idx = GRID.voxel_index(p)
    inside = GRID.contains_world(p)
    ref_o = np.zeros(len(p), np.uint8)
    ref_d = np.zeros((len(p), 3), np.float32)
    ix, iy, iz = idx[inside].T
    ref_o[inside] = occ[iz, iy, ix]
    ref_d[inside] = ori[iz, iy, ix]
    np.testing.assert_array_equal(a.occupancy.cpu().numpy(), ref_o)
    if device == "cpu":
        np.testing.assert_array_equal(a.orientation.cpu().numpy(), ref_d)
    else:
        np.testing.assert_allclose(a.orientation.cpu().numpy(), ref_d, rtol=0, atol=1e-6)
    assert ref_o[:3000].mean() > 5 * ref_o[3000:].mean() + 0.1  # near points land in hair far more often
    # explicit fields: the answer is exactly their nearest-voxel lookup, on every device
    e = sample_points((pts, off), GRID, 3000, 1000, 0.005, seed=42,
                      orientation=vf.orientation.to(device), occupancy=vf.occupancy.to(device))
    assert torch.equal(e.points, a.points)
    np.testing.assert_array_equal(e.orientation.cpu().numpy(), ref_d)


def test_random_occupied_seeds(device):
    occ = torch.zeros(GRID.shape, dtype=torch.uint8)
    cells = [(10, 20, 30), (50, 60, 70), (90, 100, 110)]  # (iz, iy, ix)
    for c in cells:
        occ[c] = 1
    seeds = random_occupied_seeds(occ.to(device), GRID, 3000, seed=5)
    assert seeds.shape == (3000, 3) and seeds.device.type == device
    again = random_occupied_seeds(occ.to(device), GRID, 3000, seed=5)
    assert torch.equal(seeds, again)
    idx = GRID.voxel_index(seeds.cpu().numpy())
    keys = [tuple(v) for v in idx[:, ::-1]]
    assert set(keys) == set(cells)
    counts = np.array([keys.count(c) for c in cells])
    assert np.all(np.abs(counts - 1000) < 150)
    frac = GRID.world_to_voxel(seeds.cpu().numpy().astype(np.float64)) % 1.0
    assert _ks(frac[:, 0], lambda x: np.clip(x, 0, 1)) < 1.95 / math.sqrt(3000)


def test_bad_input():
    s = _strands()
    with pytest.raises(ValueError, match="sigma"):
        sample_points(s, GRID, 10, 10, -1.0, 0)
    with pytest.raises(ValueError, match="n_near"):
        sample_points(s, GRID, -1, 10, 0.01, 0)
    with pytest.raises(ValueError, match="both"):
        sample_points(s, GRID, 1, 1, 0.01, 0, occupancy=torch.zeros(GRID.shape))
    with pytest.raises(ValueError, match="no occupied"):
        random_occupied_seeds(torch.zeros(GRID.shape), GRID, 5, 0)
