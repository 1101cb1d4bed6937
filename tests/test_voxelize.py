"""kernels.voxelize against an exact numpy traversal reference."""
import numpy as np
import pytest
import torch

from kernels.grid import HairGrid
from kernels.strands import Strands
from kernels.voxelize import voxelize

GRID = HairGrid.default()


def reference_voxelize(strands: Strands, grid: HairGrid):
    """Numpy reference: for each segment, all parameters where it crosses an integer
    plane; the midpoint of every sub-interval names the voxel it lies in."""
    D, H, W = grid.shape
    acc = np.zeros((D, H, W, 3))
    length = np.zeros((D, H, W))
    o = grid.origin.astype(np.float32)
    inv_s = np.float32(1.0 / grid.voxel_size)
    P = strands.points
    v = np.stack([(P[:, 0] - o[0]) * inv_s, (o[1] - P[:, 1]) * inv_s + np.float32(H),
                  (o[2] - P[:, 2]) * inv_s + np.float32(D)], axis=1).astype(np.float64)
    seg = strands.segment_mask()
    for i in np.nonzero(seg)[0]:
        tw = P[i + 1].astype(np.float64) - P[i]
        if not np.any(tw):
            continue
        tangent = tw / np.linalg.norm(tw)
        a, d = v[i], v[i + 1] - v[i]
        ts = [0.0, 1.0]
        for ax in range(3):
            if d[ax] != 0:
                lo, hi = sorted((a[ax], a[ax] + d[ax]))
                ks = np.arange(np.ceil(lo), np.floor(hi) + 1)
                ts.extend(((ks - a[ax]) / d[ax]).tolist())
        ts = np.unique(np.clip(ts, 0, 1))
        dt = np.diff(ts)
        mid = a + d * ((ts[:-1] + ts[1:]) / 2)[:, None]
        idx = np.floor(mid).astype(int)
        ok = (dt > 1e-9) & np.all((idx >= 0) & (idx < [W, H, D]), axis=1)
        wl = dt[ok] * np.linalg.norm(d)
        ix, iy, iz = idx[ok].T
        np.add.at(acc, (iz, iy, ix), tangent * wl[:, None])
        np.add.at(length, (iz, iy, ix), wl)
    occ = (length > 0).astype(np.uint8)
    n = np.linalg.norm(acc, axis=-1, keepdims=True)
    ori = np.where(n > 0, acc / np.maximum(n, 1e-30), 0.0)
    return ori.astype(np.float32), occ, length.astype(np.float32)


def random_strands(n_strands, n_points, seed, step_vox=1.5, margin=0.1):
    """Random-walk strands; some leave the grid box (tests clipping)."""
    rng = np.random.default_rng(seed)
    lo, hi = GRID.bounds
    roots = lo - margin * (hi - lo) + rng.random((n_strands, 3)) * (hi - lo) * (1 + 2 * margin)
    steps = rng.standard_normal((n_strands, n_points - 1, 3))
    steps *= step_vox * GRID.voxel_size * rng.random((n_strands, n_points - 1, 1)) * 1.5
    pts = roots[:, None, :] + np.concatenate([np.zeros((n_strands, 1, 3)), np.cumsum(steps, 1)], 1)
    counts = rng.integers(1, n_points + 1, n_strands)  # includes single-point strands
    keep = np.arange(n_points)[None, :] < counts[:, None]
    return Strands.from_lengths(pts[keep].astype(np.float32), counts)


def _check(strands, device, density=True):
    ref_o, ref_c, ref_l = reference_voxelize(strands, GRID)
    pts, off = strands.to_torch(device)
    out = voxelize((pts, off), GRID, density=density)
    assert out.orientation.shape == GRID.shape + (3,) and out.orientation.device.type == device
    assert out.occupancy.dtype == torch.uint8
    np.testing.assert_array_equal(out.occupancy.cpu().numpy(), ref_c)
    ori = out.orientation.cpu().numpy()
    # voxels clipped by a sliver of hair have float32-sensitive directions
    np.testing.assert_allclose(ori, ref_o, atol=2e-3)
    solid = ref_l > 0.05
    # CUDA sums float32 atomics in arbitrary order and contracts to FMA: seen 3.4e-4 on an H200
    np.testing.assert_allclose(ori[solid], ref_o[solid], atol=1e-4 if device == "cpu" else 1e-3)
    if density:
        np.testing.assert_allclose(out.density.cpu().numpy(), ref_l, atol=2e-4)
    return out


def test_random_strands_match_reference(device):
    s = random_strands(150, 30, seed=0)
    out = _check(s, device)
    assert int(out.occupancy.sum()) > 1000


def test_long_segments_cross_every_voxel(device):
    # segments many voxels long (sampling at vertices alone would skip voxels)
    s = random_strands(40, 4, seed=1, step_vox=12.0)
    _check(s, device)


def test_hand_made_strands(device):
    s = GRID.voxel_size
    c = GRID.voxel_to_world(np.array([[10.3, 20.6, 30.2]]))[0]
    # along +x for 3.0 voxels: voxels x=10..13 at (y=20, z=30); world +x tangent
    a = np.stack([c, c + [3.0 * s, 0, 0]])
    # straight down in world (-y) = +vy in voxel frame, 2 voxels, at another place
    c2 = GRID.voxel_to_world(np.array([[50.5, 60.5, 40.5]]))[0]
    b = np.stack([c2, c2 + [0, -1.0 * s, 0], c2 + [0, -2.0 * s, 0]])
    strands = Strands.from_list([a, b, c[None]])  # + a single-point strand (no deposit)
    out = _check(strands, device)
    occ = out.occupancy.cpu().numpy()
    assert occ.sum() == 4 + 3
    assert np.all(occ[30, 20, 10:14] == 1)
    np.testing.assert_allclose(out.orientation.cpu().numpy()[30, 20, 10:14], [[1, 0, 0]] * 4, atol=1e-6)
    np.testing.assert_allclose(out.density.cpu().numpy()[30, 20, 10:14], [0.7, 1, 1, 0.3], atol=1e-4)
    assert np.all(occ[40, 60:63, 50] == 1)
    np.testing.assert_allclose(out.orientation.cpu().numpy()[40, 60:63, 50], [[0, -1, 0]] * 3, atol=1e-6)


def test_opposite_tangents_average(device):
    # two strands crossing one voxel: the orientation is the length-weighted mean direction
    s = GRID.voxel_size
    c = GRID.voxel_to_world(np.array([[64.5, 64.5, 48.5]]))[0]
    a = np.stack([c - [0.5 * s, 0, 0], c + [0.49 * s, 0, 0]])
    b = np.stack([c - [0, 0, 0.4 * s], c + [0, 0, 0.4 * s]])
    out = _check(Strands.from_list([a, b]), device)
    o = out.orientation.cpu().numpy()[48, 64, 64]
    np.testing.assert_allclose(o, np.array([0.99, 0, 0.8]) / np.hypot(0.99, 0.8), atol=1e-4)


def test_density_optional_and_bad_input():
    s = random_strands(5, 5, seed=2)
    assert voxelize(s, GRID).density is None
    with pytest.raises(ValueError, match="NaN"):
        voxelize(Strands(np.full((2, 3), np.nan, np.float32), np.array([0, 2])), GRID)
    with pytest.raises(ValueError, match="offsets"):
        voxelize((torch.zeros(4, 3), torch.tensor([0, 5])), GRID)


def test_cpu_two_thread_split_equals_single_launch(monkeypatch):
    """Large inputs on CPU deposit on two threads, each into its own z blocks of one grid;
    every voxel sums its deposits in segment order, so the result equals one launch
    bit for bit."""
    import kernels.voxelize as V

    g = HairGrid.default()
    rng = np.random.default_rng(7)
    roots = g.origin + (0.2 + 0.6 * rng.random((500, 3))) * g.extent
    steps = rng.normal(size=(500, 60, 3)) * 0.004
    pts = (roots[:, None, :] + np.cumsum(steps, axis=1)).astype(np.float32)
    s = Strands.from_padded(pts, np.full(500, 60))
    assert s.num_points - s.num_strands >= V.CPU_SPLIT_MIN_SEGMENTS
    split = voxelize(s, g, density=True)
    monkeypatch.setattr(V, "CPU_SPLIT_MIN_SEGMENTS", 10 ** 12)
    single = voxelize(s, g, density=True)
    assert int(single.occupancy.sum()) > 1000
    assert torch.equal(split.occupancy, single.occupancy)
    assert torch.equal(split.orientation, single.orientation)
    assert torch.equal(split.density, single.density)


def _block_edge_strands():
    """Strands running along and across the CPU partition's z-block planes (vz = 8k),
    and along the grid's faces."""
    D = GRID.D
    rng = np.random.default_rng(11)
    out = []
    for z in (0.0, 0.004, 7.996, 8.0, 8.003, 16.0, 23.999, 88.0, D - 0.002, float(D)):
        v = np.stack([np.linspace(5, 100, 40), np.linspace(3, 90, 40), np.full(40, z)], 1)
        v[:, 2] += rng.normal(scale=0.002, size=40)  # wiggle around the plane
        out.append(GRID.voxel_to_world(v))
    # steep strands crossing many block planes, some ending on them
    for k in range(6):
        v = np.stack([np.full(20, 30.0 + k), np.full(20, 40.5), np.linspace(-2.0, D + 2.0, 20)], 1)
        out.append(GRID.voxel_to_world(v))
    return Strands.from_list([a.astype(np.float32) for a in out])


def test_cpu_split_skip_margin(monkeypatch):
    """A segment found by a random search: it ends ~1e-6 voxel above the block plane
    vz = 56, and float32 rounding in the walk deposits a sliver into the voxel below it
    (block 6). The split's per-thread skip test must keep it (its 0.01-voxel margin):
    split == one launch, bit for bit. (The float64 reference has no such sliver, so this
    one is compared with the single launch only.)"""
    import kernels.voxelize as V

    bits = np.array([[1049429572, 1071282279, 3171675793], [1049427181, 1071281511, 3171674007]], np.uint32)
    s = Strands.from_list([bits.view(np.float32)])
    monkeypatch.setattr(V, "CPU_SPLIT_MIN_SEGMENTS", 10 ** 12)
    single = voxelize(s, GRID, density=True)
    assert int(single.occupancy[55].sum()) == 1 and int(single.occupancy[56].sum()) == 1
    monkeypatch.setattr(V, "CPU_SPLIT_MIN_SEGMENTS", 0)
    for n in (2, 3):
        monkeypatch.setattr(V, "CPU_THREADS", n)
        split = voxelize(s, GRID, density=True)
        assert torch.equal(split.occupancy, single.occupancy)
        assert torch.equal(split.density, single.density)
        assert torch.equal(split.orientation, single.orientation)


@pytest.mark.parametrize("mode", ["split2", "split3", "segments"])
def test_cpu_paths_match_reference(monkeypatch, mode):
    """Every code path on CPU, small inputs: the z-block split forced on (2 and 3 threads)
    and the CUDA plan (per-segment deposit, per-voxel normalise)."""
    import kernels.voxelize as V

    if mode == "segments":
        monkeypatch.setattr(V, "_CPU_USE_CUDA_PLAN", True)
    else:
        monkeypatch.setattr(V, "CPU_SPLIT_MIN_SEGMENTS", 0)
        monkeypatch.setattr(V, "CPU_THREADS", int(mode[-1]))
    cases = [random_strands(150, 30, seed=0), random_strands(40, 4, seed=1, step_vox=12.0),
             random_strands(300, 20, seed=5, step_vox=0.3), _block_edge_strands()]
    for s in cases:
        out = _check(s, "cpu")
        monkeypatch.setattr(V, "_CPU_USE_CUDA_PLAN", False)
        monkeypatch.setattr(V, "CPU_SPLIT_MIN_SEGMENTS", 10 ** 12)
        single = voxelize(s, GRID, density=True)
        assert torch.equal(out.occupancy, single.occupancy)
        # one grid, each voxel sums its deposits in segment order: bitwise one launch
        assert torch.equal(out.orientation, single.orientation) and torch.equal(out.density, single.density)
        if mode == "segments":
            monkeypatch.setattr(V, "_CPU_USE_CUDA_PLAN", True)
        else:
            monkeypatch.setattr(V, "CPU_SPLIT_MIN_SEGMENTS", 0)
    with pytest.raises(ValueError, match="NaN"):
        bad = random_strands(20, 10, seed=3)
        bad.points[bad.num_points // 2] = np.inf
        voxelize(bad, GRID)
