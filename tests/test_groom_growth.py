"""Scalp-rooted growth with collisions on constructed fields where the answer is known:
straight hair hanging from a sphere's top, and a field pointing into the head."""
import math

import numpy as np
import pytest
import torch

from kernels.grid import HairGrid
from kernels.sdf_grid import SdfGridTable

GRID = HairGrid(1)
C = np.array([0.0, 1.70, 0.0])
R = 0.08
OFFSET = 0.001


def sphere_sdf(p):
    return np.linalg.norm(np.asarray(p, np.float64) - C, axis=-1) - R


def sphere_collider(device):
    h = 0.004
    lo = C - 0.2
    n = int(round(0.4 / h)) + 1
    ax = [lo[i] + h * np.arange(n) for i in range(3)]
    X, Y, Z = np.meshgrid(*ax, indexing="ij")
    q = np.stack([X, Y, Z], -1) - C
    r = np.linalg.norm(q, axis=-1, keepdims=True)
    table = np.concatenate([r - R, q / np.maximum(r, 1e-9)], -1).astype(np.float32)
    return SdfGridTable(table, lo, h, 0.05, torch.device(device))


def fields(direction):
    """Occupancy = every voxel reaching outside the sphere (centre less than a voxel
    inside: what the run's one-voxel dilation gives at the scalp); orientation from
    ``direction`` (world points (N,3) -> unit vectors (N,3))."""
    c = GRID.voxel_centers().reshape(-1, 3)
    occ = (sphere_sdf(c) > -GRID.voxel_size).reshape(GRID.shape).astype(np.uint8)
    ori = direction(c).reshape(GRID.shape + (3,)).astype(np.float32)
    return torch.from_numpy(ori), torch.from_numpy(occ)


def cap_roots(n=40, polar=(20.0, 60.0), seed=0):
    rng = np.random.default_rng(seed)
    th = np.radians(rng.uniform(*polar, n))
    ph = rng.uniform(-math.pi, math.pi, n)
    nrm = np.stack([np.sin(th) * np.sin(ph), np.cos(th), np.sin(th) * np.cos(ph)], 1)
    return (C + (R + 0.0005) * nrm).astype(np.float32), nrm.astype(np.float32)


def _grow(grower, ori, occ, roots, normals, device):
    from pipeline.groom.grow import grow_from_roots
    from pipeline.job.run import GROWTH_REACH_M

    net = None
    if grower == "net":
        from nets.growingnet import load_growingnet
        from pipeline.job.run import WEIGHTS_DIR

        net = load_growingnet(WEIGHTS_DIR / "growingnet.pt", device)
    return grow_from_roots(ori.to(device), occ.to(device), GRID, roots, normals, grower=grower,
                           reach_m=2 * GROWTH_REACH_M, net=net, device=device, collider=sphere_collider(device))


@pytest.mark.parametrize("grower", ["trace", "net"])
def test_straight_hair_hangs_from_a_sphere(grower, device):
    """Field -y everywhere: each strand slides down over the sphere (never inside it) and
    hangs vertically below the equator at the sphere's radius + offset, at its root's
    azimuth, down to the bottom of the grid."""
    ori, occ = fields(lambda c: np.tile([0.0, -1.0, 0.0], (len(c), 1)))
    roots, normals = cap_roots()
    strands, reached = _grow(grower, ori, occ, roots, normals, device)
    assert reached.all() and strands.num_strands == len(roots)
    np.testing.assert_allclose(strands.roots(), roots, atol=1e-6)  # the root is the first point
    d = sphere_sdf(strands.points)
    not_root = np.ones(strands.num_points, bool)
    not_root[strands.offsets[:-1]] = False
    assert d[not_root].min() > OFFSET - 2e-4, d[not_root].min()  # the grid's interpolation error
    assert d.min() > 0.0004  # roots sit 0.5 mm off the surface
    bottom = GRID.origin[1]  # the grid's lowest y
    for k in range(strands.num_strands):
        s = strands[k]
        low = s[s[:, 1] < C[1] - 0.03]
        assert len(low) > 20
        rh = np.hypot(low[:, 0] - C[0], low[:, 2] - C[2])
        # at the silhouette: R + offset, plus the outward drift of tangent steps (each
        # half-voxel chord leaves the sphere by h^2 / 2R; over the quarter arc < pi h / 4)
        # (GrowingNet: a learned 1-voxel step, which also wanders by < 1 mm per 10 cm)
        h = (0.5 if grower == "trace" else 1.0) * GRID.voxel_size
        assert rh.min() > R + OFFSET - 2e-4 and rh.max() < R + OFFSET + math.pi * h / 4, (rh.min(), rh.max())
        assert np.ptp(rh) < (1e-4 if grower == "trace" else 1e-3)  # vertical below the equator
        az_root = math.atan2(roots[k, 0] - C[0], roots[k, 2] - C[2])
        az_tip = math.atan2(s[-1, 0] - C[0], s[-1, 2] - C[2])
        assert abs((az_tip - az_root + math.pi) % (2 * math.pi) - math.pi) < math.radians(1.0)
        assert s[-1, 1] < bottom + 0.01  # it hangs to the bottom of the hair volume
        assert np.all(np.diff(s[1:, 1]) <= 1e-6)  # always downward after the root


@pytest.mark.parametrize("grower", ["trace", "net"])
def test_field_into_the_head_never_enters_it(grower, device):
    """Field pointing at the sphere's centre everywhere: collisions keep every point
    outside (the strand cannot follow the field into the head); the strands lie on the
    surface instead."""
    ori, occ = fields(lambda c: -(c - C) / np.linalg.norm(c - C, axis=1, keepdims=True))
    roots, normals = cap_roots(polar=(10.0, 80.0))
    strands, reached = _grow(grower, ori, occ, roots, normals, device)
    assert strands.num_strands == int(reached.sum()) >= 0.9 * len(roots)
    d = sphere_sdf(strands.points)
    assert d.min() > 0.0004, d.min()
    r = strands.roots()
    rd = np.abs(sphere_sdf(r))
    assert rd.max() < 0.002
    tip = strands.tips()
    assert np.median(strands.lengths()) > 0.05
    # the strands keep following the field's (inward) heading, so the collider makes them
    # slide over the surface, within a few mm of it, instead of entering it
    assert np.median(np.linalg.norm(tip - C, axis=1)) < R + 0.01


def test_net_growth_without_compaction_grows_the_same_strands():
    """GrowingNet's loop without the per-step gather of the growing strands (the CUDA
    default: all strands every step, the stopped ones masked, no host synchronisation in
    the loop) gives the compacting loop's strands bit for bit, on a swirling field where
    strands stop at many different steps."""
    from nets.growingnet import load_growingnet
    from pipeline.groom.grow import _grow_net
    from pipeline.job.run import GROWTH_REACH_M, WEIGHTS_DIR

    def swirl(c):
        q = c - C
        v = np.cross(q, [0.0, 1.0, 0.0]) * 8 + np.array([0.0, -1.0, 0.0]) + 3 * np.sin(40 * q[:, [1, 2, 0]])
        return v / np.linalg.norm(v, axis=1, keepdims=True)

    ori, occ = fields(swirl)
    shell = sphere_sdf(GRID.voxel_centers().reshape(-1, 3)) < 0.05  # a 5 cm layer: strands leave it
    occ = occ * torch.from_numpy(shell.reshape(GRID.shape).astype(np.uint8))
    roots, normals = cap_roots(n=60, polar=(10.0, 85.0), seed=2)
    net = load_growingnet(WEIGHTS_DIR / "growingnet.pt", "cpu")
    out = [_grow_net(net, ori, occ, GRID, roots, normals, sphere_collider("cpu"), 2 * GROWTH_REACH_M, 0.03,
                     compact=c) for c in (True, False)]
    counts = out[0][1].numpy()
    assert len(np.unique(counts)) > 10 and counts.max() > 20  # strands of many lengths
    for a, b in zip(*out):
        assert torch.equal(a, b)


def test_example_portrait_is_groom_ready():
    """End to end on the shipped portrait at the default 10,000 strands: every root on the
    scalp and (almost) no point inside the head, checked with the bust's plain numpy SDF."""
    from pipeline.data.bust import bust_sdf_reference
    from pipeline.job.run import EXAMPLE_IMAGE, run

    res = run(EXAMPLE_IMAGE, grower="trace", n_strands=10000, device="cpu", previews=False)
    a = res.report["asset"]
    assert a["num_strands"] >= 9950 and a["roots_placed"] == 10000
    assert a["valid_roots"] >= 0.995
    d = bust_sdf_reference(res.strands.points)
    assert np.mean(d < -0.0005) <= 0.005 and a["penetration_points_0p5mm"] <= 0.005
    assert 100 <= a["guides"] <= 400 and a["clumps"] == a["guides"]
    g = res.groom
    assert g.widths.shape == (res.strands.num_points,) and g.color.shape == (res.strands.num_strands, 3)
    # a brown-haired portrait: the colour is darker than mid-grey and warm (R > B)
    c = np.asarray(a["hair_color_srgb"])
    assert c.mean() < 0.6 and c[0] > c[2]


def test_covered_scalp_roots_blue_noise_and_gap():
    """Hair layer 5-9 cm off the head: a 3 cm gap covers nothing, so the 6 cm gap is used;
    the roots lie on the scalp, 0.5 mm off the surface, evenly spread (Poisson-disk blue
    noise: no two roots closer than 0.75 of the mean spacing, the mean nearest-neighbour
    distance above 0.85 of it; measured 0.82 / 0.89 here, farthest-point sampling of the
    same candidates gave 0.80 / 0.92)."""
    from scipy.spatial import cKDTree

    from pipeline.data.bust import bust_sdf, bust_sdf_reference, in_scalp
    from pipeline.groom.scalp import RootingError, covered_scalp_roots, scalp_mesh

    c = GRID.voxel_centers().reshape(-1, 3)
    d = np.asarray(bust_sdf(c)).reshape(GRID.shape)
    occ = torch.from_numpy(((d > 0.05) & (d < 0.09)).astype(np.uint8))
    roots, normals, frac, gap = covered_scalp_roots(occ, GRID, 300, seed=0)
    assert gap == 0.06 and frac > 0.5 and roots.shape == (300, 3)
    assert in_scalp(roots - 0.0005 * normals).all()  # on the scalp before the lift
    np.testing.assert_allclose(bust_sdf_reference(roots), 0.0005, atol=1e-4)
    v, f = scalp_mesh()
    tri = v[f].astype(np.float64)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
    nn = cKDTree(roots).query(roots, k=2)[0][:, 1]
    spacing = np.sqrt(frac * area / 300)
    assert nn.min() > 0.75 * spacing and nn.mean() > 0.85 * spacing, (nn.min() / spacing, nn.mean() / spacing)
    with pytest.raises(RootingError, match="farther than 12 cm"):
        covered_scalp_roots(torch.zeros(GRID.shape, dtype=torch.uint8), GRID, 10)
