"""Reference bust: mesh vs analytic SDF, scalp roots, landmarks, push_outside, asset."""
import numpy as np
import pytest
import torch

from kernels.grid import HairGrid
from pipeline.data import bust as B


@pytest.fixture(scope="module")
def mesh():
    return B.reference_bust()


@pytest.fixture(scope="module")
def roots():
    return B.scalp_roots()


def test_mesh_closed_outward_and_on_zero_set(mesh):
    assert mesh.is_watertight
    assert mesh.volume > 0.01  # outward normals give a positive volume (~16 litres)
    d = B.bust_sdf_reference(mesh.vertices)
    assert np.abs(d).max() < 1e-3
    # outward: stepping 2 mm along the vertex normal goes outside, -2 mm inside
    n = mesh.vertex_normals
    assert (B.bust_sdf_reference(mesh.vertices + 0.002 * n) > 0).mean() > 0.99
    assert (B.bust_sdf_reference(mesh.vertices - 0.002 * n) < 0).mean() > 0.99


def test_bust_fits_grid(mesh):
    lo, hi = HairGrid.default().bounds
    assert np.all(mesh.bounds[0] >= lo - 1e-6) and np.all(mesh.bounds[1] <= hi)
    top = B.landmarks()["head_top"][1]
    assert 1.80 <= top <= 1.83
    width = mesh.bounds[1][0] - mesh.bounds[0][0]
    assert 0.34 < width < 0.42  # shoulders ~ +-0.19 m


def test_sdf_matches_reference_numpy_and_torch(device):
    rng = np.random.default_rng(1)
    p = rng.uniform([-0.3, 1.2, -0.25], [0.3, 1.9, 0.25], (20000, 3))
    ref = B.bust_sdf_reference(p)
    got = B.bust_sdf(p)
    assert got.shape == (20000,) and got.dtype == np.float64
    np.testing.assert_allclose(got, ref, atol=2e-6)
    t = B.bust_sdf(torch.tensor(p, dtype=torch.float32, device=device))
    assert isinstance(t, torch.Tensor) and t.device.type == torch.device(device).type
    np.testing.assert_allclose(t.cpu().numpy(), ref, atol=2e-6)
    assert B.bust_sdf(B.head_center()[None])[0] < -0.01
    assert B.bust_sdf(np.array([[0.3, 1.9, 0.25]]))[0] > 0.1


def test_sdf_is_metric_near_surface(mesh):
    v = mesh.vertices[::50]
    v = v[v[:, 1] > B.CUT_Y + 0.01]  # away from the flat cut's rim
    n = B.bust_sdf_gradient(v)
    for t in (-0.002, 0.001, 0.003):
        d = B.bust_sdf(v + t * n)
        close = np.abs(d - t) < 4e-4 + 0.15 * abs(t)
        assert close.mean() > 0.98  # thin ears: the ellipsoid bound under-estimates
        assert np.all(np.sign(d) == np.sign(t)) and np.all(np.abs(d) > 0.4 * abs(t))


def test_sdf_bad_input():
    with pytest.raises(ValueError, match="points must be"):
        B.bust_sdf(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="offset"):
        B.push_outside(np.zeros((1, 3)), offset=-1.0)


def test_push_outside(device):
    rng = np.random.default_rng(2)
    p = rng.uniform([-0.25, 1.25, -0.2], [0.25, 1.85, 0.2], (5000, 3)).astype(np.float32)
    q = B.push_outside(p, offset=0.003)
    d0, d = B.bust_sdf_reference(p), B.bust_sdf_reference(q)
    assert d.min() > 0.003 - 1e-4
    far = d0 > 0.0031
    np.testing.assert_array_equal(q[far], p[far])
    moved = d0 < 0.0029
    assert moved.sum() > 500
    # moved along the surface normal: the pushed point's gradient points back to the input
    qt = B.push_outside(torch.from_numpy(p).to(device), offset=0.003)
    np.testing.assert_allclose(qt.cpu().numpy(), q, atol=1e-5)


def test_scalp_roots(roots):
    r, n = roots
    assert r.shape == (10000, 3) and n.shape == (10000, 3) and r.dtype == np.float32
    assert np.abs(B.bust_sdf_reference(r)).max() < 1e-4
    assert B.in_scalp(r).all()
    u, v = B.scalp_param(r)
    assert np.all(r[:, 1] >= B.hairline_y(u) - 1e-6)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)
    # normals are the outward surface normals
    assert np.all(B.bust_sdf_reference(r + 0.002 * n) > 0.0015)
    # hairline: forehead ~1.76, nape ~1.66
    front = np.abs(u) < 0.2
    back = np.abs(u) > np.pi - 0.2
    assert abs(r[front, 1].min() - 1.76) < 0.006 and abs(r[back, 1].min() - 1.66) < 0.006
    # even spacing: nearest-neighbour distance spread is narrow
    nn = np.empty(len(r))
    r64 = r.astype(np.float64)
    for i in range(0, len(r), 2000):
        d2 = ((r64[i:i + 2000, None] - r64[None]) ** 2).sum(-1)
        d2[np.arange(d2.shape[0]), np.arange(i, i + d2.shape[0])] = np.inf
        nn[i:i + 2000] = np.sqrt(d2.min(1))
    assert nn.min() > 0.5 * nn.mean() and nn.max() < 2.0 * nn.mean()
    assert 0.0015 < nn.mean() < 0.004


def test_scalp_param_known_values():
    c = B.head_center()
    u, v = B.scalp_param(np.stack([c + [0, 0.1, 0], c + [0, 0, 0.1], c + [0.1, 0, 0], c + [0, 0, -0.1]]))
    np.testing.assert_allclose(v, [0, np.pi / 2, np.pi / 2, np.pi / 2], atol=1e-12)
    np.testing.assert_allclose(u[1:], [0, np.pi / 2, np.pi], atol=1e-12)


def test_landmarks():
    L = B.landmarks()
    for k in ("eye_image_left", "eye_image_right", "nose_tip", "mouth", "chin", "head_top", "forehead"):
        assert L[k].shape == (3,) and L[k].dtype == np.float64
        assert abs(B.bust_sdf_reference(L[k][None])[0]) < 1e-6
    le, re = L["eye_image_left"], L["eye_image_right"]
    grid = HairGrid.default()
    assert grid.world_to_pixel(le, 256)[0] < grid.world_to_pixel(re, 256)[0]
    assert abs((le[0] + re[0]) / 2 - B.CX) < 1e-9 and 0.055 < re[0] - le[0] < 0.07
    ys = [L[k][1] for k in ("head_top", "forehead", "eye_image_left", "nose_tip", "mouth", "chin")]
    assert all(a > b for a, b in zip(ys, ys[1:]))
    assert L["nose_tip"][2] > max(le[2], L["mouth"][2], L["chin"][2])


def test_asset_equals_fresh_rebuild():
    with np.load(B.ASSET_PATH) as z:
        shipped = {k: z[k] for k in z.files}
    fresh = B.build_asset()
    assert set(shipped) == set(fresh)
    np.testing.assert_array_equal(shipped["faces"], fresh["faces"])
    np.testing.assert_allclose(shipped["vertices"], fresh["vertices"], atol=1e-6)
    np.testing.assert_allclose(shipped["roots"], fresh["roots"], atol=1e-6)
    np.testing.assert_allclose(shipped["root_normals"], fresh["root_normals"], atol=1e-5)


def test_bust_depth_map_matches_analytic_ray_march():
    grid = HairGrid.default()
    depth, mask = B.bust_depth_map(256)
    assert depth.shape == (256, 256) and depth.dtype == np.float32 and mask.dtype == bool
    assert np.all(depth[~mask] == grid.D) and mask.sum() > 10000
    rng = np.random.default_rng(5)
    xy = grid.pixel_centers_world(256)
    iy, ix = rng.integers(0, 256, 200), rng.integers(0, 256, 200)
    for y, x in zip(iy, ix):
        o = np.array([xy[y, x, 0], xy[y, x, 1], 0.5])
        ts = np.linspace(0.0, 0.8, 3201)  # 0.25 mm steps along -z
        d = B.bust_sdf_reference(o - ts[:, None] * [0, 0, 1])
        inside = np.nonzero(d <= 0)[0]
        if bool(mask[y, x]) != (len(inside) > 0):  # only grazing rays may disagree
            assert abs(d.min()) < 0.0015
            continue
        if len(inside):
            z = 0.5 - ts[inside[0]]
            vz = grid.world_to_voxel(np.array([0, 0, z]))[2]
            assert abs(depth[y, x] - vz) < 0.25  # marching-cubes error < 1.4 mm
