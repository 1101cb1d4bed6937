"""HairGrid against hand-computed values from docs/CONVENTIONS.md section 1."""
import numpy as np
import pytest
import torch

from kernels.grid import BASE_ORIGIN, BASE_VOXEL_SIZE, HairGrid

S = 0.00567194
O = np.array([-0.3700396, 1.22352, -0.261034])


def test_default_constants():
    g = HairGrid.default()
    assert g.shape == (96, 128, 128)
    assert g.voxel_size == S == BASE_VOXEL_SIZE
    np.testing.assert_allclose(g.origin, BASE_ORIGIN)
    # world box from docs/CONVENTIONS.md: x in [-0.370, 0.356], y in [1.2235, 1.9495], z in [-0.261, 0.2835]
    np.testing.assert_allclose(g.bounds, [[-0.3700396, 1.22352, -0.261034],
                                          [-0.3700396 + 128 * S, 1.22352 + 128 * S, -0.261034 + 96 * S]])
    np.testing.assert_allclose(g.bounds, [[-0.370, 1.2235, -0.261], [0.356, 1.9495, 0.2835]], atol=6e-4)


@pytest.mark.parametrize("scale,shape", [(1, (96, 128, 128)), (2, (192, 256, 256)), (4, (384, 512, 512))])
def test_scales_share_the_box(scale, shape):
    g = HairGrid(scale)
    assert g.shape == shape
    np.testing.assert_allclose(g.voxel_size * np.array(shape[::-1]), HairGrid().extent)
    np.testing.assert_allclose(g.bounds, HairGrid().bounds)


def test_bad_scale():
    with pytest.raises(ValueError, match="scale"):
        HairGrid(3)


def test_corners_hand_computed():
    g = HairGrid.default()
    # origin corner (min x, min y, min z) is voxel (0, H, D): bottom row, far slice
    np.testing.assert_allclose(g.world_to_voxel(O), [0, 128, 96], atol=1e-9)
    # top-front corner (min x, max y, max z) is voxel (0, 0, 0)
    p = O + np.array([0, 128 * S, 96 * S])
    np.testing.assert_allclose(g.world_to_voxel(p), [0, 0, 0], atol=1e-9)
    # centre of voxel (ix=10, iy=20, iz=30)
    c = g.voxel_to_world(np.array([10.5, 20.5, 30.5]))
    np.testing.assert_allclose(c, [O[0] + 10.5 * S, O[1] + (128 - 20.5) * S, O[2] + (96 - 30.5) * S])
    # x2 grid: same corner maps to (0, 256, 192)
    np.testing.assert_allclose(HairGrid(2).world_to_voxel(O), [0, 256, 192], atol=1e-9)


def test_round_trip_numpy_and_torch():
    g = HairGrid(2)
    rng = np.random.default_rng(0)
    p = g.origin + rng.random((1000, 3)) * g.extent
    np.testing.assert_allclose(g.voxel_to_world(g.world_to_voxel(p)), p, atol=1e-12)
    t = torch.tensor(p, dtype=torch.float64)
    v = g.world_to_voxel(t)
    assert isinstance(v, torch.Tensor) and v.dtype == torch.float64
    np.testing.assert_allclose(v.numpy(), g.world_to_voxel(p), atol=1e-9)
    np.testing.assert_allclose(g.voxel_to_world(v).numpy(), p, atol=1e-9)
    t32 = torch.tensor(p, dtype=torch.float32)
    assert g.world_to_voxel(t32).dtype == torch.float32


def test_contains_and_index():
    g = HairGrid.default()
    inside = np.array([[0.0, 1.6, 0.0]])
    outside = np.array([[0.0, 2.5, 0.0], [0.4, 1.6, 0.0], [0.0, 1.6, 0.3]])
    assert g.contains_world(inside).all()
    assert not g.contains_world(outside).any()
    assert bool(g.contains_world(torch.tensor(inside)).all())
    ix = g.voxel_index(inside)[0]
    np.testing.assert_array_equal(ix, np.floor(g.world_to_voxel(inside)[0]).astype(int))
    assert 0 <= ix[0] < 128 and 0 <= ix[1] < 128 and 0 <= ix[2] < 96


def test_grid_sample_normalisation_matches_voxel_centres():
    """Trilinear sampling at a voxel centre through grid_sample returns that voxel."""
    g = HairGrid.default()
    field = torch.rand(1, 1, *g.shape)
    idx = np.array([[5, 7, 9], [127, 0, 95], [64, 100, 3]])  # (ix, iy, iz)
    centres = g.voxel_to_world(idx + 0.5)
    coords = g.world_to_normalized(torch.tensor(centres, dtype=torch.float32))
    out = torch.nn.functional.grid_sample(field, coords.view(1, 1, 1, -1, 3), align_corners=False)
    expect = field[0, 0, idx[:, 2], idx[:, 1], idx[:, 0]]
    np.testing.assert_allclose(out.view(-1).numpy(), expect.numpy(), atol=1e-5)


@pytest.mark.parametrize("size", [256, 512, 1024])
def test_pixel_mapping_consistent_with_voxels(size):
    g = HairGrid.default()
    f = size / 128
    v = np.array([[10.0, 20.0, 30.0], [0.0, 0.0, 0.0], [128.0, 128.0, 96.0]])
    q = g.voxel_to_pixel(v, size)
    np.testing.assert_allclose(q, v * [f, f, 1])
    np.testing.assert_allclose(g.pixel_to_voxel(q, size), v)
    # pixel size times pixel count covers the grid width
    assert g.pixel_size(size) * size == pytest.approx(128 * S)
    # the centre of pixel (0, 0) lies half a pixel inside the top-left (min x, max y) corner
    xy = g.pixel_centers_world(size)
    np.testing.assert_allclose(xy[0, 0], [O[0] + 0.5 * g.pixel_size(size), O[1] + 128 * S - 0.5 * g.pixel_size(size)])
    # rows grow downward: row index increases as world y decreases
    assert xy[1, 0, 1] < xy[0, 0, 1] and xy[0, 1, 0] > xy[0, 0, 0]


def test_pixel_size_validation():
    with pytest.raises(ValueError):
        HairGrid.default().voxel_to_pixel(np.zeros(3), 300)


def test_direction_flip_is_involution():
    g = HairGrid.default()
    d = np.array([[0.3, 0.4, 0.5]])
    np.testing.assert_allclose(g.direction_world_to_voxel(d), [[0.3, -0.4, -0.5]])
    np.testing.assert_allclose(g.direction_voxel_to_world(g.direction_world_to_voxel(d)), d)
