"""kernels.field: trilinear / nearest lookups against grid_sample and numpy; interop sharing."""
import numpy as np
import pytest
import torch
import torch.nn.functional as F

from kernels.field import nearest_field, sample_field
from kernels.grid import HairGrid
from kernels.interop import to_torch, to_warp

GRID = HairGrid.default()


def _points(n, seed, margin=0.05):
    rng = np.random.default_rng(seed)
    lo, hi = GRID.bounds
    ext = hi - lo
    return (lo - margin * ext + rng.random((n, 3)) * ext * (1 + 2 * margin)).astype(np.float32)


def _grid_sample(field, pts):
    f = field.unsqueeze(-1) if field.dim() == 3 else field
    f = f.permute(3, 0, 1, 2).unsqueeze(0)  # (1,C,D,H,W)
    g = GRID.world_to_normalized(torch.from_numpy(pts)).view(1, 1, 1, -1, 3)
    out = F.grid_sample(f, g, mode="bilinear", align_corners=False, padding_mode="zeros")
    out = out.view(f.shape[1], -1).T
    return out[:, 0] if field.dim() == 3 else out


@pytest.mark.parametrize("channels", [None, 3, 5])
def test_trilinear_matches_grid_sample(device, channels):
    torch.manual_seed(0)
    shape = GRID.shape if channels is None else GRID.shape + (channels,)
    field = torch.randn(shape)
    pts = _points(4000, 1)
    ref = _grid_sample(field, pts)
    out = sample_field(field.to(device), torch.from_numpy(pts).to(device), GRID)
    assert out.device.type == device
    np.testing.assert_allclose(out.cpu().numpy(), ref.numpy(), atol=3e-4, rtol=0)  # float32 coordinate rounding differs


def test_trilinear_reproduces_linear_function_and_zero_outside(device):
    # a linear function of the voxel-centre coordinates is reproduced exactly inside the
    # centre hull; far outside the box the value is zero
    c = GRID.voxel_centers().astype(np.float64)
    field = torch.from_numpy((2.0 * c[..., 0] - 3.0 * c[..., 1] + 0.5 * c[..., 2]).astype(np.float32))
    lo, hi = GRID.bounds
    rng = np.random.default_rng(2)
    s = GRID.voxel_size
    pts = (lo + s + rng.random((500, 3)) * (hi - lo - 2 * s)).astype(np.float32)
    out = sample_field(field.to(device), pts, GRID).cpu().numpy()
    p = pts.astype(np.float64)
    np.testing.assert_allclose(out, 2 * p[:, 0] - 3 * p[:, 1] + 0.5 * p[:, 2], atol=1e-5)
    far = np.array([[5.0, 5.0, 5.0], [-5.0, 1.5, 0.0]], np.float32)
    assert np.all(sample_field(field.to(device), far, GRID).cpu().numpy() == 0)


def test_nearest_matches_numpy(device):
    rng = np.random.default_rng(3)
    field = rng.standard_normal(GRID.shape + (3,)).astype(np.float32)
    pts = _points(3000, 4)
    idx = GRID.voxel_index(pts)
    inside = GRID.contains_world(pts)
    ref = np.zeros((len(pts), 3), np.float32)
    ix, iy, iz = idx[inside].T
    ref[inside] = field[iz, iy, ix]
    out = nearest_field(torch.from_numpy(field).to(device), torch.from_numpy(pts).to(device), GRID)
    np.testing.assert_array_equal(out.cpu().numpy(), ref)


def test_bad_inputs():
    with pytest.raises(ValueError, match="field"):
        sample_field(torch.zeros(4, 4, 4), np.zeros((1, 3), np.float32), GRID)
    with pytest.raises(ValueError, match="points"):
        sample_field(torch.zeros(GRID.shape), np.zeros((4, 2), np.float32), GRID)
    with pytest.raises(ValueError, match="NaN"):
        sample_field(torch.zeros(GRID.shape), np.full((2, 3), np.nan, np.float32), GRID)


def test_warp_view_shares_memory(device):
    import warp as wp

    t = torch.zeros((7, 3), dtype=torch.float32, device=device)
    a = to_warp(t, wp.vec3)
    assert a.ptr == t.data_ptr()
    t[2, 1] = 4.5  # write through torch, seen by warp
    assert a.numpy()[2, 1] == 4.5
    a.fill_(wp.vec3(1.0, 2.0, 3.0))  # write through warp, seen by torch
    assert torch.equal(t.cpu(), torch.tensor([[1.0, 2.0, 3.0]]).repeat(7, 1))
    back = to_torch(a)
    assert back.data_ptr() == t.data_ptr()


def test_run_threads_keeps_order_and_reraises():
    from kernels.interop import run_threads

    def job(i):
        return lambda: i * i

    assert run_threads([job(i) for i in range(5)], max_workers=2) == [0, 1, 4, 9, 16]
    assert run_threads([job(3)]) == [9]

    def boom():
        raise ValueError("job failed")

    with pytest.raises(ValueError, match="job failed"):
        run_threads([job(1), boom])
