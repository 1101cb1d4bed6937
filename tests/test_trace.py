"""kernels.trace: analytic integral curves, stopping rules, a vectorised numpy reference."""
import math

import numpy as np
import pytest
import torch

import kernels.trace as trace_mod
from kernels.grid import HairGrid
from kernels.trace import trace_strands

GRID = HairGrid.default()
S = GRID.voxel_size
D, H, W = GRID.shape


# ----------------------------------------------------------------------------- numpy reference
def np_trilinear(field, v):
    """(D,H,W,C) field at voxel coords v (K,3) -> (K,C); zero padded, centres at i+0.5."""
    c = v - 0.5
    i0 = np.floor(c).astype(np.int64)
    f = c - i0
    out = np.zeros((len(v), field.shape[-1]))
    for k in range(8):
        d = np.array([k & 1, (k >> 1) & 1, (k >> 2) & 1])
        idx = i0 + d
        ok = np.all((idx >= 0) & (idx < [W, H, D]), axis=1)
        w = np.prod(np.where(d == 1, f, 1 - f), axis=1) * ok
        ii = np.where(ok[:, None], idx, 0)
        out += w[:, None] * field[ii[:, 2], ii[:, 1], ii[:, 0]]
    return out


def np_nearest_occ(occ, v):
    i = np.floor(v).astype(np.int64)
    ok = np.all((i >= 0) & (i < [W, H, D]), axis=1)
    ii = np.where(ok[:, None], i, 0)
    return ok & (occ[ii[:, 2], ii[:, 1], ii[:, 0]] != 0)


def numpy_trace(ori, occ, seeds, grid, step=0.5, max_steps=100, stop_angle=60.0, blend_angle=None,
                align=True, rk2=False):
    """Vectorised numpy tracer with the rules of kernels.trace (nearest occupancy test);
    returns a list of (n_i, 3) arrays (empty strands for seeds outside the volume)."""
    ori = ori.astype(np.float64)
    h = step * grid.voxel_size
    cs = math.cos(math.radians(stop_angle))
    cb = -2.0 if blend_angle is None else math.cos(math.radians(blend_angle))
    seeds = seeds.astype(np.float64)
    K = len(seeds)

    def fdir(p, ref, sign, use_align):
        d = sign * np_trilinear(ori, grid.world_to_voxel(p))
        if use_align:
            d = np.where((np.sum(d * ref, 1) < 0)[:, None], -d, d)
        n = np.linalg.norm(d, axis=1, keepdims=True)
        return np.where(n > 1e-6, d / np.maximum(n, 1e-30), 0.0)

    inside0 = np_nearest_occ(occ, grid.world_to_voxel(seeds))
    d0 = fdir(seeds, np.zeros_like(seeds), 1.0, False)
    halves = []
    for sign in (-1.0, 1.0):
        p = seeds.copy()
        prev = sign * d0
        alive = inside0 & (np.linalg.norm(d0, axis=1) > 0)
        pts = np.zeros((K, max_steps, 3))
        n = np.zeros(K, np.int64)
        for _ in range(max_steps):
            d = fdir(p, prev, sign, align)
            alive &= np.linalg.norm(d, axis=1) > 0
            if rk2:
                d2 = fdir(p + 0.5 * h * d, d, sign, align)
                alive &= np.linalg.norm(d2, axis=1) > 0
                d = d2
            c = np.sum(d * prev, 1)
            alive &= c >= cs
            m = d + prev
            mn = np.linalg.norm(m, axis=1, keepdims=True)
            blend = c < cb
            alive &= ~(blend & (mn[:, 0] < 1e-6))
            d = np.where(blend[:, None], m / np.maximum(mn, 1e-30), d)
            q = p + h * d
            alive &= np_nearest_occ(occ, grid.world_to_voxel(q))
            if not alive.any():
                break
            pts[alive, n[alive]] = q[alive]
            n += alive
            p = np.where(alive[:, None], q, p)
            prev = np.where(alive[:, None], d, prev)
        halves.append((pts, n))
    out = []
    (bp, bn), (fp, fn) = halves
    for i in range(K):
        if not inside0[i]:
            out.append(np.zeros((0, 3)))
            continue
        out.append(np.concatenate([bp[i, :bn[i]][::-1], seeds[i:i + 1], fp[i, :fn[i]]]))
    return out


# ----------------------------------------------------------------------------- fields
def uniform_field(d, box=(20, 100, 20, 100, 15, 80)):
    """Constant world direction d inside the voxel box (x0,x1,y0,y1,z0,z1), zero outside."""
    x0, x1, y0, y1, z0, z1 = box
    occ = np.zeros(GRID.shape, np.uint8)
    occ[z0:z1, y0:y1, x0:x1] = 1
    ori = occ[..., None] * (np.asarray(d, np.float32) / np.linalg.norm(d))
    return ori.astype(np.float32), occ


def rotational_field(center_vox=(64.0, 64.0)):
    """Unit tangents of circles about the world z axis through the voxel (cx, cy)."""
    c = GRID.voxel_centers().astype(np.float64)
    cw = GRID.voxel_to_world(np.array([center_vox[0], center_vox[1], 48.0]))
    r = c - cw
    t = np.stack([-r[..., 1], r[..., 0], np.zeros_like(r[..., 0])], -1)
    t /= np.maximum(np.linalg.norm(t, axis=-1, keepdims=True), 1e-12)
    return t.astype(np.float32), np.ones(GRID.shape, np.uint8), cw


def smooth_field(seed):
    rng = np.random.default_rng(seed)
    c = GRID.voxel_centers().astype(np.float64)
    v = np.zeros(c.shape)
    for _ in range(3):
        k = rng.normal(0, 12, 3)
        v += np.sin(c @ k + rng.random() * 6.28)[..., None] * rng.normal(0, 1, 3) + rng.normal(0, 0.6, 3)
    v[..., 1] -= 1.5  # hair mostly hangs down
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    vox = GRID.world_to_voxel(c)
    occ = (np.linalg.norm((vox - [64, 60, 48]) / [45, 45, 35], axis=-1) < 1).astype(np.uint8)
    return (v * occ[..., None]).astype(np.float32), occ


def _seeds_in(occ, n, seed):
    rng = np.random.default_rng(seed)
    idx = np.argwhere(occ)[rng.integers(0, int(occ.sum()), n)]
    return GRID.voxel_to_world(idx[:, ::-1] + rng.random((n, 3))).astype(np.float32)


# ----------------------------------------------------------------------------- tests
def test_uniform_field_gives_straight_lines_that_stop_at_occupancy(device):
    d = np.array([0.6, -0.2, 0.8])
    ori, occ = uniform_field(d)
    seeds = _seeds_in(occ, 40, 0)
    st = trace_strands(torch.from_numpy(ori).to(device), torch.from_numpy(occ).to(device),
                       torch.from_numpy(seeds).to(device), GRID, max_steps=100)
    ref = numpy_trace(ori, occ, seeds, GRID)
    assert st.num_strands == 40
    u = d / np.linalg.norm(d)
    h = 0.5 * S
    for i in range(40):
        p = st[i].astype(np.float64)
        np.testing.assert_allclose(p, ref[i], atol=2e-5)  # float32 accumulation over 100 steps
        # straight line with exact step, root first (root = most negative along u)
        np.testing.assert_allclose(np.diff(p, axis=0), np.tile(h * u, (len(p) - 1, 1)), atol=2e-5)  # float32 accumulation over 100 steps
        # every point inside; one more step at either end would leave the volume (or hit max_steps)
        assert np.all(np_nearest_occ(occ, GRID.world_to_voxel(p)))
        k = int(np.argmin(np.linalg.norm(p - seeds[i], axis=1)))
        for end, extra, nsteps in ((p[0], -h * u, k), (p[-1], h * u, len(p) - 1 - k)):
            assert nsteps == 100 or not np_nearest_occ(occ, GRID.world_to_voxel((end + extra)[None]))[0]


@pytest.mark.parametrize("radius", [12.0, 25.0])
def test_rotational_field_gives_circles_rk2_drifts_less(device, radius):
    ori, occ, cw = rotational_field()
    ang = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    seeds = cw + radius * S * np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], 1)
    drift = {}
    for integ in ("euler", "rk2"):
        st = trace_strands(torch.from_numpy(ori).to(device), torch.from_numpy(occ).to(device),
                           torch.from_numpy(seeds.astype(np.float32)).to(device), GRID, step=0.5,
                           max_steps=100, integrator=integ)
        assert st.num_strands == 8 and np.all(st.counts == 201)
        r = np.hypot(st.points[:, 0] - cw[0], st.points[:, 1] - cw[1]) / S
        drift[integ] = np.abs(r - radius).max()
        np.testing.assert_allclose(st.points[:, 2], cw[2], atol=1e-6)  # stays in its plane
        if integ == "rk2":
            ref = numpy_trace(ori, occ, seeds.astype(np.float32), GRID, rk2=True)
            np.testing.assert_allclose(st.points, np.concatenate(ref), atol=1e-5)
    euler_bound = 100 * 0.5 ** 2 / (2 * radius) * 1.5 + 0.05  # r_k^2 = r^2 + k h^2 per step
    assert drift["euler"] < euler_bound
    assert drift["rk2"] < 0.1 and drift["rk2"] < 0.5 * drift["euler"]


def test_smooth_field_matches_numpy_reference(device):
    ori, occ = smooth_field(1)
    seeds = _seeds_in(occ, 300, 2)
    for integ, kw in (("euler", {}), ("rk2", dict(blend_angle=30.0, stop_angle=80.0))):
        st = trace_strands(torch.from_numpy(ori).to(device), torch.from_numpy(occ).to(device),
                           torch.from_numpy(seeds).to(device), GRID, integrator=integ, min_points=1,
                           max_steps=60, **kw)
        ref = numpy_trace(ori, occ, seeds, GRID, max_steps=60, rk2=integ == "rk2", **kw)
        assert st.num_strands == sum(len(r) > 0 for r in ref)
        ref = [r for r in ref if len(r)]
        same = [len(st[i]) == len(ref[i]) for i in range(len(ref))]
        assert np.mean(same) > 0.97  # float32 vs float64 may flip a boundary decision
        for i in np.nonzero(same)[0]:
            np.testing.assert_allclose(st[i], ref[i], atol=2e-5)
        assert np.mean(st.counts) > 20


def test_sign_alignment_and_sharp_turns(device):
    # undirected field: +x in the left half, -x in the right half
    ori, occ = uniform_field([1.0, 0.0, 0.0])
    ori[:, :, 60:] *= -1
    seeds = GRID.voxel_to_world(np.array([[40.3, 50.5, 40.5]])).astype(np.float32)
    aligned = trace_strands(ori, occ, seeds, GRID, max_steps=200)
    assert aligned.counts[0] == 160  # crosses the flip: 20 <= vx < 100 at half-voxel steps
    directed = trace_strands(ori, occ, seeds, GRID, max_steps=200, rule="deepsketchhair",
                             step=0.5, min_length_ratio=0.0)
    vx = GRID.world_to_voxel(directed.points.astype(np.float64))[:, 0]
    assert vx.max() < 60.5 and directed.counts[0] < 90  # stops at the reversal
    # a 90 degree turn of the field at vx = 60: trilinear lookup spreads it over ~1 voxel
    ori2, occ2 = uniform_field([1.0, 0.0, 0.0])
    ori2[:, :, 60:] = [0.0, -1.0, 0.0]
    st = trace_strands(ori2, occ2, seeds, GRID, max_steps=200, stop_angle=20.0)
    vx = GRID.world_to_voxel(st.points.astype(np.float64))[:, 0]
    assert 59.0 < vx.max() < 60.0 and np.all(np.abs(np.diff(st.points[:, 1])) < 1e-6)
    st = trace_strands(ori2, occ2, seeds, GRID, max_steps=200)  # 60 deg: turns and goes down
    v = GRID.world_to_voxel(st.points.astype(np.float64))
    assert v[:, 1].max() > 95 and v[:, 0].max() < 61.5


def test_rules_min_points_seed_order_and_outside_seeds(device):
    ori, occ = uniform_field([0.0, -1.0, 0.0], box=(20, 100, 20, 100, 15, 80))
    occ[40, 110:112, 110] = 1  # a two-voxel island
    ori[40, 110:112, 110] = [0.0, -1.0, 0.0]
    # seed 1 is outside the volume; seeds 2, 3 sit at the box edges; seed 4 on the island
    vox = np.array([[30.5, 50.5, 40.5], [5.5, 5.5, 5.5], [70.5, 20.9, 30.5], [90.5, 99.2, 60.5],
                    [110.5, 110.2, 40.5]])
    seeds = torch.from_numpy(GRID.voxel_to_world(vox).astype(np.float32)).to(device)
    fo, fc = torch.from_numpy(ori).to(device), torch.from_numpy(occ).to(device)
    pts, off, idx = trace_strands(fo, fc, seeds, GRID, rule="monohair", return_tensors=True)
    assert idx.cpu().tolist() == [0, 2, 3]  # seed order kept; the island strand has 2 < 5 points
    counts = np.diff(off.cpu().numpy())
    # MonoHair: one-voxel steps; vy 50.5 -> 20.5 (30 back) and -> 99.5 (49 forward)
    assert counts.tolist() == [80, 80, 80]
    # root first: world -y is +vy, so the root has the smallest vy
    vy = GRID.world_to_voxel(pts.cpu().numpy().astype(np.float64))[:, 1]
    assert vy[0] == pytest.approx(20.5, abs=1e-3) and vy[off[1].item() - 1] == pytest.approx(99.5, abs=1e-3)
    st = trace_strands(fo, fc, seeds, GRID, rule="monohair", max_steps=40, min_points=50)
    assert st.num_strands == 1 and st.counts[0] == 71
    # DeepSketchHair: 0.006 m steps; lengths 10, 5, 5, 1 steps: the island strand is shorter
    # than 0.3 x mean (1.575 steps) and is dropped
    p2, o2, i2 = trace_strands(fo, fc, seeds, GRID, rule="deepsketchhair", max_steps=5, return_tensors=True)
    assert i2.cpu().tolist() == [0, 2, 3] and np.diff(o2.cpu().numpy()).tolist() == [11, 6, 6]
    np.testing.assert_allclose(np.diff(p2[:11].cpu().numpy(), axis=0)[:, 1], -0.006, atol=1e-6)
    p3, o3, i3 = trace_strands(fo, fc, seeds, GRID, rule="deepsketchhair", max_steps=5,
                               min_length_ratio=0.0, return_tensors=True)
    assert i3.cpu().tolist() == [0, 2, 3, 4]


def test_chunked_two_thread_trace_equals_single_chunk(monkeypatch):
    ori, occ = smooth_field(3)
    seeds = _seeds_in(occ, 500, 4)
    whole = trace_strands(ori, occ, seeds, GRID, max_steps=50)
    monkeypatch.setattr(trace_mod, "CHUNK_BYTES", 101 * 12 * 37)  # 37 seeds per chunk
    chunked = trace_strands(ori, occ, seeds, GRID, max_steps=50)
    assert whole.equals(chunked)


def test_bad_input():
    ori, occ = uniform_field([1.0, 0.0, 0.0])
    seeds = np.zeros((2, 3), np.float32)
    with pytest.raises(ValueError, match="rule"):
        trace_strands(ori, occ, seeds, GRID, rule="nope")
    with pytest.raises(ValueError, match="integrator"):
        trace_strands(ori, occ, seeds, GRID, integrator="rk4")
    with pytest.raises(ValueError, match="seeds"):
        trace_strands(ori, occ, np.zeros((2, 2), np.float32), GRID)
    with pytest.raises(ValueError, match="step"):
        trace_strands(ori, occ, seeds, GRID, step=-1.0)
    with pytest.raises(ValueError, match="orientation"):
        trace_strands(ori[:10], occ, seeds, GRID)
    empty = trace_strands(ori, occ, np.zeros((0, 3), np.float32), GRID)
    assert empty.num_strands == 0
