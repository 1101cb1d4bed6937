"""Asset metrics (and the Warp kernels behind them and the rooting) against brute-force
numpy references on a known mesh: an icosphere whose upper cap is the "scalp"."""
import numpy as np
import pytest
import torch

from kernels.strands import Strands
from pipeline.metrics.asset import asset_metrics

C = np.array([0.0, 1.7, 0.0])
R = 0.08


def _point_triangle_distance(p, a, b, c):
    """Exact distance from points p (N,3) to every triangle (a,b,c) (F,3) -> (N,F):
    projection onto the plane if it falls inside, else the nearest of the three edges."""
    p = p[:, None, :]
    n = np.cross(b - a, c - a)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    dplane = ((p - a) * n).sum(-1)
    q = p - dplane[..., None] * n
    def inside(u, v, w):
        return (np.cross(v - u, q - u) * n).sum(-1) >= 0
    ins = inside(a, b, c) & inside(b, c, a) & inside(c, a, b)

    def seg(u, v):
        t = np.clip(((p - u) * (v - u)).sum(-1) / ((v - u) ** 2).sum(-1), 0, 1)
        return np.linalg.norm(p - (u + t[..., None] * (v - u)), axis=-1)
    edge = np.minimum(np.minimum(seg(a, b), seg(b, c)), seg(c, a))
    return np.where(ins, np.abs(dplane), edge)


def _sphere_scalp():
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=3, radius=R)
    v = np.asarray(m.vertices) + C
    f = np.asarray(m.faces)
    cap = f[v[f].mean(1)[:, 1] > C[1] + 0.3 * R]
    return v, cap


def _strands(seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for k in range(300):
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        root = C + (R + rng.uniform(-0.004, 0.006)) * d  # some roots off the surface or below the cap
        t = np.linspace(0, rng.uniform(0.02, 0.2), rng.integers(2, 30))
        dirn = d if k % 3 else -d  # every third strand dives into the sphere
        out.append(root + t[:, None] * dirn)
    return Strands.from_list(out)


def brute_force(strands, v, f):
    d = np.linalg.norm(strands.points - C, axis=1) - R
    S = strands.num_strands
    sid = strands.strand_ids()
    rd = _point_triangle_distance(strands.roots().astype(np.float64), v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]).min(1)
    L = strands.lengths()
    return {
        "penetration_points": np.mean(d < 0),
        "penetration_points_0p5mm": np.mean(d < -0.0005),
        "penetration_strands": np.mean([np.any(d[sid == k] < 0) for k in range(S)]),
        "valid_roots": np.mean(rd <= 0.002),
        "root_distance_mm": {"median": np.median(rd) * 1e3, "p95": np.percentile(rd, 95) * 1e3},
        "length_m": {"p5": np.percentile(L, 5), "p50": np.median(L), "p95": np.percentile(L, 95), "mean": L.mean()},
        "num_strands": S,
    }


def test_asset_metrics_match_brute_force_on_a_sphere():
    v, f = _sphere_scalp()
    s = _strands()
    sdf = lambda p: np.linalg.norm(np.asarray(p, np.float64) - C, axis=1) - R
    got = asset_metrics(s, sdf=sdf, scalp=(v, f))
    ref = brute_force(s, v, f)
    assert 0.1 < ref["valid_roots"] < 0.9 and 0.1 < ref["penetration_strands"] < 0.9  # the case tells
    for k in ("penetration_points", "penetration_points_0p5mm", "penetration_strands", "valid_roots"):
        assert got[k] == pytest.approx(ref[k], abs=1e-12), k
    for k in ("median", "p95"):
        assert got["root_distance_mm"][k] == pytest.approx(ref["root_distance_mm"][k], abs=1e-3)
    for k in ref["length_m"]:
        assert got["length_m"][k] == pytest.approx(ref["length_m"][k], rel=1e-6)
    assert got["num_strands"] == ref["num_strands"]


def test_surface_distance_kernel_matches_brute_force(device):
    from kernels.surface import SurfaceMesh

    v, f = _sphere_scalp()
    rng = np.random.default_rng(2)
    p = C + rng.normal(size=(500, 3)) * 0.06
    got = SurfaceMesh(v, f, device).distance(torch.tensor(p, dtype=torch.float32), max_distance=1.0)
    assert got.device.type == torch.device(device).type
    ref = _point_triangle_distance(p, v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]).min(1)
    np.testing.assert_allclose(got.cpu().numpy(), ref, atol=2e-6)


def test_reference_bust_defaults():
    """Default sdf/scalp = the reference bust: roots on its scalp are valid, roots on the
    face are not, points inside the head count."""
    from pipeline.data.bust import bust_sdf_reference, landmarks, scalp_roots

    r, n = scalp_roots(50)
    nose = landmarks()["nose_tip"]
    out = [np.stack([r[k] + 0.0005 * n[k], r[k] + 0.05 * n[k]]) for k in range(50)]
    out.append(np.stack([nose + [0, 0, 0.0005], nose + [0, 0, 0.05]]))
    inside = r[0] - 0.01 * n[0]
    out.append(np.stack([r[1] + 0.0005 * n[1], inside]))
    got = asset_metrics(Strands.from_list(out))
    assert got["valid_roots"] == pytest.approx(51 / 52)
    assert bust_sdf_reference(inside[None])[0] < -0.005
    assert got["penetration_points"] == pytest.approx(1 / 104) and got["penetration_strands"] == pytest.approx(1 / 52)


def test_covered_roots_and_farthest_points_match_numpy(device):
    from kernels.grid import HairGrid
    from kernels.roots import covered_roots, farthest_point_sampling

    g = HairGrid(1)
    rng = np.random.default_rng(0)
    occ = (rng.random(g.shape) < 0.02).astype(np.uint8)
    roots = g.voxel_centers().reshape(-1, 3)[rng.choice(np.prod(g.shape), 400)] + rng.normal(0, 0.002, (400, 3))
    nrm = rng.normal(size=(400, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    got = covered_roots(torch.from_numpy(occ).to(device), roots, nrm, g, 0.02).cpu().numpy()
    h = 0.5 * g.voxel_size
    ref = np.zeros(400, bool)
    for k in range(int(np.ceil(0.02 / h)) + 1):
        q = roots + k * h * nrm
        ix = np.floor(g.world_to_voxel(q)).astype(int)
        ok = np.all((ix >= 0) & (ix < [g.W, g.H, g.D]), axis=1)
        ixc = np.clip(ix, 0, [g.W - 1, g.H - 1, g.D - 1])
        ref |= ok & (occ[ixc[:, 2], ixc[:, 1], ixc[:, 0]] != 0)
    assert 0.05 < ref.mean() < 0.95
    np.testing.assert_array_equal(got, ref)
    x = rng.random((300, 3))
    idx = farthest_point_sampling(x, 40, start=7)
    dist = np.full(300, np.inf)
    j, want = 7, []
    for _ in range(40):
        want.append(j)
        dist = np.minimum(dist, ((x - x[j]) ** 2).sum(1))
        j = int(np.argmax(dist))
    np.testing.assert_array_equal(idx, want)
