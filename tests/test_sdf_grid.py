"""kernels.sdf_grid against a plain numpy trilinear lookup and push loop."""
import numpy as np
import pytest
import torch

from kernels.sdf_grid import sdf_grid_push, sdf_grid_query

H = 0.01
MARGIN = 0.05


def sphere_table(n=(24, 26, 22), radius=0.07):
    """Sampled SDF of a sphere centred in the box, gradient by central differences."""
    lo = np.array([-0.12, -0.13, -0.11])
    axes = [lo[i] + H * np.arange(n[i]) for i in range(3)]
    X, Y, Z = np.meshgrid(*axes, indexing="ij")
    vol = (np.sqrt(X ** 2 + Y ** 2 + Z ** 2) - radius).astype(np.float32)
    g = np.stack(np.gradient(vol, H), axis=-1)
    return np.concatenate([vol[..., None], g], axis=-1).astype(np.float32), lo


def reference_query(table, lo, p, cutoff=np.inf):
    n = np.array(table.shape[:3])
    v = (p.astype(np.float32) - lo.astype(np.float32)) / np.float32(H)
    out = np.zeros((len(p), 4), np.float64)
    out[:, 0] = MARGIN
    for i, vi in enumerate(v):
        if not np.all((vi >= 0) & (vi < n - 1)):
            continue
        if np.isfinite(cutoff):
            dn = table[tuple(np.rint(vi).astype(int))][0]
            if dn >= cutoff + 0.87 * H:
                out[i, 0] = dn
                continue
        i0 = np.floor(vi).astype(int)
        f = vi - i0
        acc = np.zeros(4)
        for dx in (0, 1):
            for dy in (0, 1):
                for dz in (0, 1):
                    w = (f[0] if dx else 1 - f[0]) * (f[1] if dy else 1 - f[1]) * (f[2] if dz else 1 - f[2])
                    acc += w * table[i0[0] + dx, i0[1] + dy, i0[2] + dz]
        out[i] = acc
    return out[:, 0], out[:, 1:]


def reference_push(table, lo, p, offset, iters=6):
    p = p.astype(np.float64).copy()
    cutoff = float(offset.max())
    for i in range(len(p)):
        for _ in range(iters):
            d, g = reference_query(table, lo, p[i:i + 1], cutoff)
            if d[0] >= offset[i] - 1e-5:
                break
            p[i] += (offset[i] - d[0]) * g[0] / max(np.linalg.norm(g[0]), 1e-12)
    return p


@pytest.fixture(scope="module")
def grid():
    return sphere_table()


def _points(seed, n=400):
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    r = rng.uniform(0.0, 0.16, (n, 1))  # inside, near, far and outside the box
    return (u * r).astype(np.float32)


@pytest.mark.parametrize("cutoff", [np.inf, 0.004])
def test_query_matches_reference(grid, device, cutoff):
    table, lo = grid
    p = _points(0)
    ref_d, ref_g = reference_query(table, lo, p, cutoff)
    d, g = sdf_grid_query(torch.from_numpy(table).to(device), lo, H, MARGIN, torch.from_numpy(p).to(device),
                          cutoff=cutoff)
    assert d.device.type == device and d.shape == (len(p),) and g.shape == (len(p), 3)
    np.testing.assert_allclose(d.cpu().numpy(), ref_d, atol=1e-6)
    np.testing.assert_allclose(g.cpu().numpy(), ref_g, atol=1e-5)
    hi = lo + H * (np.array(table.shape[:3]) - 1)
    outside = np.any((p < lo) | (p >= hi), axis=1)
    assert outside.any() and np.all(d.cpu().numpy()[outside] == np.float32(MARGIN))
    if np.isfinite(cutoff):  # far points read the nearest sample, zero gradient
        skipped = ~outside & np.all(ref_g == 0, axis=1)
        assert skipped.any() and np.all(d.cpu().numpy()[skipped] > cutoff)


def test_push_matches_reference(grid, device):
    table, lo = grid
    p = _points(1)
    off = np.random.default_rng(2).uniform(0.002, 0.012, len(p)).astype(np.float32)
    ref = reference_push(table, lo, p, off)
    out = sdf_grid_push(torch.from_numpy(table).to(device), lo, H, MARGIN, torch.from_numpy(p).to(device),
                        torch.from_numpy(off).to(device))
    assert out.device.type == device
    np.testing.assert_allclose(out.cpu().numpy(), ref, atol=1e-5)
    # every point ends at least ~its offset from the sphere, and far points do not move
    r = np.linalg.norm(out.cpu().numpy(), axis=1) - 0.07
    assert np.all(r > off - 2e-3)
    far = np.linalg.norm(p, axis=1) - 0.07 > 0.02
    np.testing.assert_array_equal(out.cpu().numpy()[far], p[far])
    # a scalar offset broadcasts
    s = sdf_grid_push(table, lo, H, MARGIN, p, 0.005)
    np.testing.assert_allclose(s.numpy(), reference_push(table, lo, p, np.full(len(p), 0.005, np.float32)),
                               atol=1e-5)


def test_bad_input(grid):
    table, lo = grid
    p = np.zeros((3, 3), np.float32)
    with pytest.raises(ValueError, match="table"):
        sdf_grid_query(table[..., :3], lo, H, MARGIN, p)
    with pytest.raises(ValueError, match="points"):
        sdf_grid_query(table, lo, H, MARGIN, np.zeros((3, 2), np.float32))
    with pytest.raises(ValueError, match="spacing"):
        sdf_grid_query(table, lo, 0.0, MARGIN, p)
    with pytest.raises(ValueError, match="offset"):
        sdf_grid_push(table, lo, H, MARGIN, p, np.zeros(2, np.float32))
    d, g = sdf_grid_query(table, lo, H, MARGIN, np.zeros((0, 3), np.float32))
    assert d.shape == (0,) and g.shape == (0, 3)
