"""kernels.fill against a brute-force numpy neighbourhood reference."""
import numpy as np
import pytest
import torch

from kernels.fill import fill_holes


def reference_fill(ori, occ, max_iters=16, min_neighbors=14):
    ori = ori.astype(np.float64).copy()
    occ = (occ != 0).astype(np.uint8)
    D, H, W = occ.shape
    for _ in range(max_iters):
        po = np.pad(occ, 1)
        pv = np.pad(ori, ((1, 1), (1, 1), (1, 1), (0, 0)))
        count = np.zeros(occ.shape, int)
        acc = np.zeros(ori.shape)
        for dz in (-1, 0, 1):
            for dy in (-1, 0, 1):
                for dx in (-1, 0, 1):
                    if dx == dy == dz == 0:
                        continue
                    sl = (slice(1 + dz, 1 + dz + D), slice(1 + dy, 1 + dy + H), slice(1 + dx, 1 + dx + W))
                    m = po[sl]
                    w = (1 - abs(dx) / 2) * (1 - abs(dy) / 2) * (1 - abs(dz) / 2)
                    count += m
                    acc += w * m[..., None] * pv[sl]
        n = np.linalg.norm(acc, axis=-1)
        fill = (occ == 0) & (count >= min_neighbors) & (n > 1e-6)
        if not fill.any():
            break
        ori[fill] = acc[fill] / n[fill][:, None]
        occ = occ | fill.astype(np.uint8)
    return ori.astype(np.float32), occ


def _blob(seed, shape=(18, 20, 22), drop=0.25):
    """A ball of smoothly varying unit directions with random voxels removed."""
    rng = np.random.default_rng(seed)
    D, H, W = shape
    z, y, x = np.meshgrid(np.arange(D), np.arange(H), np.arange(W), indexing="ij")
    c = np.array(shape) / 2
    r = np.sqrt((z - c[0]) ** 2 + (y - c[1]) ** 2 + (x - c[2]) ** 2)
    occ = ((r < 7.5) & (rng.random(shape) > drop)).astype(np.uint8)
    v = np.stack([np.ones(shape), 0.1 * (y - c[1]), 0.05 * (z - c[0])], -1)
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    ori = (v * occ[..., None]).astype(np.float32)
    return ori, occ


@pytest.mark.parametrize("seed", [0, 1])
def test_matches_reference(device, seed):
    ori, occ = _blob(seed)
    ref_o, ref_c = reference_fill(ori, occ)
    out_o, out_c, iters = fill_holes(torch.from_numpy(ori).to(device), torch.from_numpy(occ).to(device),
                                     return_iterations=True)
    assert out_o.device.type == device and out_c.dtype == torch.uint8
    np.testing.assert_array_equal(out_c.cpu().numpy(), ref_c)
    np.testing.assert_allclose(out_o.cpu().numpy(), ref_o, atol=1e-5)
    assert ref_c.sum() > occ.sum() and iters >= 1
    # filled voxels are unit vectors, original voxels untouched
    filled = (ref_c == 1) & (occ == 0)
    np.testing.assert_allclose(np.linalg.norm(out_o.cpu().numpy()[filled], axis=-1), 1, atol=1e-5)
    np.testing.assert_array_equal(out_o.cpu().numpy()[occ == 1], ori[occ == 1])


def test_iteration_bound_and_threshold(device):
    ori, occ = _blob(3, drop=0.5)
    for it, k in [(1, 14), (2, 10), (0, 14)]:
        ref_o, ref_c = reference_fill(ori, occ, max_iters=it, min_neighbors=k)
        o, c = fill_holes(ori, occ, max_iters=it, min_neighbors=k)
        np.testing.assert_array_equal(c.numpy(), ref_c)
        np.testing.assert_allclose(o.numpy(), ref_o, atol=1e-5)


def test_single_hole_gets_block_direction_and_surfaces_do_not_grow(device):
    occ = np.zeros((10, 10, 10), np.uint8)
    occ[1:6, 2:7, 2:7] = 1
    occ[3, 4, 4] = 0  # the hole
    occ[8:10, :, :] = 1  # a flat slab on the boundary, 2 voxels from the cube: must not grow
    d = np.array([0.6, 0.0, 0.8], np.float32)
    ori = occ[..., None] * d
    o, c = fill_holes(torch.from_numpy(ori).to(device), torch.from_numpy(occ).to(device))
    c = c.cpu().numpy()
    assert c[3, 4, 4] == 1
    np.testing.assert_allclose(o.cpu().numpy()[3, 4, 4], d, atol=1e-6)
    expect = occ.copy()
    expect[3, 4, 4] = 1
    np.testing.assert_array_equal(c, expect)  # nothing else filled (cube, slab are convex)


def test_bad_input():
    with pytest.raises(ValueError, match="orientation"):
        fill_holes(np.zeros((4, 4, 4)), np.zeros((4, 4, 4)))
    with pytest.raises(ValueError, match="occupancy"):
        fill_holes(np.zeros((4, 4, 4, 3), np.float32), np.zeros((4, 4, 5)))
    with pytest.raises(ValueError, match="min_neighbors"):
        fill_holes(np.zeros((4, 4, 4, 3), np.float32), np.zeros((4, 4, 4)), min_neighbors=27)


def test_cavity_closes_over_many_iterations(device):
    # a 6^3 cavity inside a solid block closes from its corners inward over several
    # iterations: later iterations only look at the neighbours of the last fills
    occ = np.zeros((16, 16, 16), np.uint8)
    occ[2:14, 2:14, 2:14] = 1
    occ[5:11, 5:11, 5:11] = 0
    rng = np.random.default_rng(4)
    v = rng.normal(size=(16, 16, 16, 3)) + np.array([2.0, 0.0, 0.0])
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    ori = (v * occ[..., None]).astype(np.float32)
    ref_iters = 0
    prev = occ
    for it in range(1, 17):
        _, c = reference_fill(ori, occ, max_iters=it)
        if np.array_equal(c, prev):
            break
        ref_iters, prev = it, c
    ref_o, ref_c = reference_fill(ori, occ)
    o, c, iters = fill_holes(torch.from_numpy(ori).to(device), torch.from_numpy(occ).to(device),
                             return_iterations=True)
    assert ref_iters >= 3 and iters == ref_iters
    np.testing.assert_array_equal(c.cpu().numpy(), ref_c)
    np.testing.assert_allclose(o.cpu().numpy(), ref_o, atol=1e-5)
    assert ref_c[5:11, 5:11, 5:11].all()
