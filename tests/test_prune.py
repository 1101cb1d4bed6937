"""kernels.prune against boolean-mask filtering in numpy."""
import numpy as np
import pytest
import torch

from kernels.grid import HairGrid
from kernels.prune import prune_strands
from kernels.strands import Strands

GRID = HairGrid.default()


def reference_prune(strands, occ, min_points, mode):
    idx = GRID.voxel_index(strands.points)
    ok = np.all((idx >= 0) & (idx < [GRID.W, GRID.H, GRID.D]), axis=1)
    ii = np.where(ok[:, None], idx, 0)
    keep = ok & (occ[ii[:, 2], ii[:, 1], ii[:, 0]] != 0)
    pieces = []
    for s in range(strands.num_strands):
        lo, hi = strands.offsets[s], strands.offsets[s + 1]
        k = keep[lo:hi]
        if mode == "cut":
            first_out = np.argmin(k) if not k.all() else len(k)
            runs = [(0, first_out)]
        else:
            edges = np.diff(np.concatenate([[0], k.astype(int), [0]]))
            runs = list(zip(np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]))
        for a, b in runs:
            if b - a >= min_points and b > a:
                pieces.append(strands.points[lo + a:lo + b])
    return Strands.from_list(pieces) if pieces else Strands.empty()


def _data(seed):
    rng = np.random.default_rng(seed)
    occ = np.zeros(GRID.shape, np.uint8)
    occ[10:80, 20:110, 15:115] = rng.random((70, 90, 100)) > 0.03  # box with sparse holes
    roots = GRID.voxel_to_world(rng.uniform([0, 10, 0], [128, 118, 96], (300, 3)))
    steps = rng.normal(0, 1.0, (300, 60, 3)) * GRID.voxel_size + [0, -0.6 * GRID.voxel_size, 0]
    pts = roots[:, None] + np.cumsum(steps, 1)
    counts = rng.integers(0, 61, 300)  # includes empty and single-point strands
    m = np.arange(60)[None] < counts[:, None]
    return Strands.from_lengths(pts[m].astype(np.float32), counts), occ


@pytest.mark.parametrize("mode", ["split", "cut"])
@pytest.mark.parametrize("min_points", [1, 2, 5])
def test_matches_numpy_mask_filtering(device, mode, min_points):
    s, occ = _data(0)
    ref = reference_prune(s, occ, min_points, mode)
    pts, off = prune_strands(s.to_torch(device), torch.from_numpy(occ).to(device), GRID,
                             min_points=min_points, mode=mode, return_tensors=True)
    assert pts.device.type == device
    out = Strands(pts.cpu().numpy(), off.cpu().numpy())
    assert out.equals(ref)
    assert 0 < out.num_points < s.num_points


def test_hand_made(device):
    occ = np.zeros(GRID.shape, np.uint8)
    occ[40, 50, 10:20] = 1
    occ[40, 50, 25:30] = 1
    vx = np.arange(8, 32) + 0.5  # crosses in, out (20..24), in, out
    pts = GRID.voxel_to_world(np.stack([vx, np.full_like(vx, 50.5), np.full_like(vx, 40.5)], 1))
    s = Strands.from_list([pts.astype(np.float32)])
    split = prune_strands(s, torch.from_numpy(occ).to(device), GRID, min_points=2)
    assert split.counts.tolist() == [10, 5]
    np.testing.assert_array_equal(split.points, s.points[np.r_[2:12, 17:22]])
    cut = prune_strands(s, torch.from_numpy(occ).to(device), GRID, mode="cut")
    assert cut.counts.tolist() == []  # the root (vx 8.5) is outside
    cut2 = prune_strands(Strands.from_list([pts[2:].astype(np.float32)]), occ, GRID, mode="cut")
    assert cut2.counts.tolist() == [10]
    assert prune_strands(s, occ, GRID, min_points=6).counts.tolist() == [10]


def test_bad_input():
    s, occ = _data(1)
    with pytest.raises(ValueError, match="mode"):
        prune_strands(s, occ, GRID, mode="chop")
    with pytest.raises(ValueError, match="min_points"):
        prune_strands(s, occ, GRID, min_points=0)
    with pytest.raises(ValueError, match="occupancy"):
        prune_strands(s, occ[:5], GRID)
