"""kernels.query_prune against plain numpy (odd grid sizes, so partial blocks occur)."""
import numpy as np
import pytest
import torch

from kernels.query_prune import active_blocks, block_samples, blocks_shape, refine_band, visual_hull

SHAPE = (13, 10, 11)


def _masks(seed):
    rng = np.random.default_rng(seed)
    cols = rng.random(SHAPE[1:]) > 0.5
    vox = rng.random(SHAPE) > 0.3
    return cols, vox


def ref_blocks(hull, s):
    B = blocks_shape(hull.shape, s)
    out = np.zeros(B, np.uint8)
    for bz in range(B[0]):
        for by in range(B[1]):
            for bx in range(B[2]):
                out[bz, by, bx] = hull[bz * s:(bz + 1) * s, by * s:(by + 1) * s, bx * s:(bx + 1) * s].any()
    return out


def ref_band(prob, hull, s, thr, r):
    hot = prob >= thr
    out = np.zeros(hull.shape, np.uint8)
    for z, y, x in zip(*np.nonzero(hull)):
        b = np.array([z, y, x]) // s
        lo, hi = np.maximum(b - r, 0), b + r + 1
        out[z, y, x] = hot[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]].any()
    return out


@pytest.mark.parametrize("seed", [0, 1])
def test_visual_hull_and_blocks(device, seed):
    cols, vox = _masks(seed)
    h = visual_hull(torch.from_numpy(cols).to(device), SHAPE[0], torch.from_numpy(vox).to(device))
    ref = (cols[None] & vox).astype(np.uint8)
    assert h.device.type == device and h.dtype == torch.uint8
    np.testing.assert_array_equal(h.cpu().numpy(), ref)
    np.testing.assert_array_equal(visual_hull(torch.from_numpy(cols).to(device), SHAPE[0]).cpu().numpy(),
                                  np.broadcast_to(cols, SHAPE).astype(np.uint8))
    for s in (1, 2, 3):
        b = active_blocks(h, s)
        np.testing.assert_array_equal(b.cpu().numpy(), ref_blocks(ref, s))
        smp = block_samples(b, s, SHAPE).cpu().numpy()
        ref_idx = np.minimum(np.argwhere(ref_blocks(ref, s)) * s + s // 2, np.array(SHAPE) - 1)
        np.testing.assert_array_equal(smp, ref_idx)


@pytest.mark.parametrize("stride,radius", [(2, 1), (3, 0), (2, 2)])
def test_refine_band(device, stride, radius):
    cols, vox = _masks(3)
    hull = (cols[None] & vox).astype(np.uint8)
    rng = np.random.default_rng(stride + radius)
    prob = (rng.random(blocks_shape(SHAPE, stride)) ** 4).astype(np.float32)
    thr = 0.5 if radius < 2 else 0.97
    out = refine_band(torch.from_numpy(prob).to(device), torch.from_numpy(hull).to(device), stride, thr, radius)
    ref = ref_band(prob, hull, stride, thr, radius)
    assert 0 < ref.sum() < hull.sum()  # the case is not trivial
    np.testing.assert_array_equal(out.cpu().numpy(), ref)


def test_errors():
    with pytest.raises(ValueError, match="voxel_mask"):
        visual_hull(torch.ones(4, 4, dtype=torch.bool), 3, torch.ones(2, 4, 4, dtype=torch.bool))
    with pytest.raises(ValueError, match="block_prob"):
        refine_band(torch.zeros(2, 2, 2), torch.ones(5, 4, 4, dtype=torch.uint8), 2, 0.5)
