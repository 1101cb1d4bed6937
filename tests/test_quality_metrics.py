"""HairBench-3D style strand metrics (Chamfer, F-score, hidden-hair F, silhouette IoU,
export success) against brute-force numpy references and cases with known answers."""
import numpy as np
import pytest
import torch

from kernels.grid import HairGrid
from kernels.nearest import nearest_distances
from kernels.strands import Strands
from pipeline.data.bust import head_center
from pipeline.metrics.export import _compare, export_check
from pipeline.metrics.strands import StrandSamples, strand_chamfer_mm, strand_f_score, strand_fidelity
from pipeline.metrics.views import (
    front_surface_depth,
    hidden_points,
    invisible_f_score,
    mask_iou,
    silhouette,
    silhouette_iou,
    yaw_matrix,
)


def random_strands(seed, n=25, m=30, step=0.003, spread=0.04, drop=0.0):
    """Random-walk strands around the head centre (metres), ``drop`` metres lower."""
    rng = np.random.default_rng(seed)
    c = head_center() - [0.0, drop, 0.0]
    out = []
    for _ in range(n):
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        steps = d + 0.5 * rng.normal(size=(m, 3))
        steps *= step / np.linalg.norm(steps, axis=1, keepdims=True)
        out.append(c + rng.normal(scale=spread, size=3) + np.cumsum(steps, axis=0))
    return Strands.from_list([s.astype(np.float32) for s in out])


def combed_strands(seed, n=40, m=40, spread=0.006, noise=0.15):
    """Strands combed roughly one way (tangents within tens of degrees), 3 mm segments."""
    rng = np.random.default_rng(seed)
    c = head_center()
    out = []
    for _ in range(n):
        d = np.array([0.3, -1.0, 0.2]) + 0.3 * rng.normal(size=3)
        d /= np.linalg.norm(d)
        steps = d + noise * rng.normal(size=(m, 3))
        steps *= 0.003 / np.linalg.norm(steps, axis=1, keepdims=True)
        out.append(c + rng.normal(scale=spread, size=3) + np.cumsum(steps, axis=0))
    return Strands.from_list([s.astype(np.float32) for s in out])


def parallel_strands(n=8, gap=0.02, length=0.1):
    """Straight vertical strands along x, ``gap`` metres apart, 0.5 mm point spacing."""
    c = head_center()
    t = np.arange(0, length + 1e-9, 0.0005)
    return Strands.from_list([np.c_[np.full_like(t, c[0] + (i - n / 2) * gap), c[1] - t,
                                    np.full_like(t, c[2] + 0.12)].astype(np.float32) for i in range(n)])


def brute_nearest(q, r):
    return np.sqrt(((q[:, None, :].astype(np.float64) - r[None].astype(np.float64)) ** 2).sum(-1)).min(1)


def brute_match(q, qt, r, rt, d, a):
    dist = np.linalg.norm(q[:, None, :] - r[None, :, :], axis=-1)
    c = np.abs(qt @ rt.T)
    return ((dist <= d) & (c >= np.cos(np.radians(a)))).any(axis=1)


# ----------------------------------------------------------------------------- nearest / Chamfer
def test_nearest_distances_equals_brute_force(device):
    rng = np.random.default_rng(1)
    r = (rng.random((800, 3)) * 0.05).astype(np.float32)
    q = (rng.random((600, 3)) * 0.05).astype(np.float32)
    q[:20] += 0.4  # far from every reference point: found after the radius grows
    got = nearest_distances(torch.tensor(q, device=device), torch.tensor(r, device=device), radius=0.001)
    assert got.device.type == torch.device(device).type
    np.testing.assert_allclose(got.cpu().numpy(), brute_nearest(q, r), rtol=1e-5, atol=1e-7)


def test_nearest_distances_edges():
    assert torch.isinf(nearest_distances(np.zeros((3, 3), np.float32), np.zeros((0, 3), np.float32))).all()
    assert nearest_distances(np.zeros((0, 3), np.float32), np.zeros((2, 3), np.float32)).numel() == 0
    with pytest.raises(ValueError, match="radius"):
        nearest_distances(np.zeros((1, 3), np.float32), np.zeros((1, 3), np.float32), radius=0.0)
    with pytest.raises(ValueError, match="NaN"):
        nearest_distances(np.full((1, 3), np.nan, np.float32), np.zeros((1, 3), np.float32))


def test_chamfer_equals_brute_force(device):
    a, b = random_strands(2), random_strands(3)
    sa, sb = StrandSamples.of(a, 0.001), StrandSamples.of(b, 0.001)
    assert len(sa) > 1000 and len(sb) > 1000
    # 1 mm samples: about the strands' length in mm
    assert abs(len(sa) - a.lengths().sum() * 1000) < 1.5 * a.num_strands
    ref = 0.5 * (brute_nearest(sa.points, sb.points).mean() + brute_nearest(sb.points, sa.points).mean()) * 1000
    got = strand_chamfer_mm(a, b, parts=True, device=device)
    assert got["chamfer_mm"] == pytest.approx(ref, rel=1e-5)
    assert got["pred_to_gt_mm"] == pytest.approx(brute_nearest(sa.points, sb.points).mean() * 1000, rel=1e-5)
    assert strand_chamfer_mm(sa, sb, device=device) == pytest.approx(ref, rel=1e-5)


def test_chamfer_known_answers():
    a = parallel_strands()
    assert strand_chamfer_mm(a, a) == pytest.approx(0.0, abs=1e-6)
    shifted = a.similarity(translation=(0.0, 0.0, 0.005))  # 5 mm, perpendicular to the strands
    assert strand_chamfer_mm(shifted, a) == pytest.approx(5.0, abs=1e-3)
    assert strand_chamfer_mm(Strands.empty(), a) == float("inf")


# ----------------------------------------------------------------------------- F-score
def test_f_score_equals_brute_force(device):
    a, b = combed_strands(4), combed_strands(5)
    sa, sb = StrandSamples.of(a, 0.001), StrandSamples.of(b, 0.001)
    for d, ang in ((0.002, 20.0), (0.003, 30.0), (0.004, 40.0)):
        p = brute_match(sa.points, sa.tangents, sb.points, sb.tangents, d, ang).mean()
        r = brute_match(sb.points, sb.tangents, sa.points, sa.tangents, d, ang).mean()
        assert 0.02 < p < 0.98 and 0.02 < r < 0.98  # a non-trivial case
        got = strand_f_score(a, b, d, ang, device=device)
        assert got["precision"] == pytest.approx(p) and got["recall"] == pytest.approx(r)
        assert got["f"] == pytest.approx(2 * p * r / (p + r))


def test_f_score_select_equals_brute_force():
    a, b = combed_strands(6), combed_strands(7)
    sa, sb = StrandSamples.of(a, 0.001), StrandSamples.of(b, 0.001)
    cx = head_center()[0]
    sel = lambda p: p[:, 0] > cx
    pa = brute_match(sa.points, sa.tangents, sb.points, sb.tangents, 0.004, 40)[sel(sa.points)]
    rb = brute_match(sb.points, sb.tangents, sa.points, sa.tangents, 0.004, 40)[sel(sb.points)]
    got = strand_f_score(sa, sb, select=sel)
    assert got["counted_pred"] == len(pa) and got["counted_gt"] == len(rb)
    assert got["precision"] == pytest.approx(pa.mean()) and got["recall"] == pytest.approx(rb.mean())


def test_f_score_known_answers():
    a = parallel_strands()
    for d, ang in ((0.002, 20.0), (0.003, 30.0), (0.004, 40.0)):
        s = strand_f_score(a, a, d, ang)
        assert s["precision"] == s["recall"] == s["f"] == 1.0
    shifted = a.similarity(translation=(0.0, 0.0, 0.005))
    for d, ang in ((0.002, 20.0), (0.003, 30.0), (0.004, 40.0)):
        assert strand_f_score(shifted, a, d, ang)["f"] == 0.0
    # undirected: reversed strands still match; turned by 90 degrees they do not
    assert strand_f_score(Strands.from_list([s[::-1] for s in a]), a)["f"] == 1.0
    assert strand_f_score(Strands.empty(), a) == {"precision": 0.0, "recall": 0.0, "f": 0.0,
                                                  "counted_pred": 0, "counted_gt": len(StrandSamples.of(a, 0.001))}


def test_fidelity_and_f_score_share_matching():
    """strand_fidelity at the 1 mm step gives the same numbers as strand_f_score."""
    a, b = combed_strands(8), combed_strands(9)
    fid = strand_fidelity(a, b, step=0.001)
    for key, (d, ang) in (("2mm_20deg", (0.002, 20.0)), ("4mm_40deg", (0.004, 40.0))):
        f = strand_f_score(a, b, d, ang)
        assert (fid[key]["precision"], fid[key]["recall"], fid[key]["f1"]) == (f["precision"], f["recall"], f["f"])
    with pytest.raises(ValueError, match="step"):
        strand_f_score(StrandSamples.of(a, 0.002), b)


# ----------------------------------------------------------------------------- hidden hair
def brute_surface(gt: Strands, grid, size, bust_depth):
    """Z-buffer of densely sampled ground-truth points (0.1 px apart) and the bust."""
    dense = gt.resample(step=grid.pixel_size(size) * 0.1, smooth=False)
    q = np.asarray(grid.world_to_pixel(dense.points.astype(np.float64), size))
    ix, iy = np.floor(q[:, 0]).astype(int), np.floor(q[:, 1]).astype(int)
    ok = (ix >= 0) & (ix < size) & (iy >= 0) & (iy < size)
    depth = np.full((size, size), np.inf)
    np.minimum.at(depth, (iy[ok], ix[ok]), q[ok, 2])
    depth = np.minimum(depth, bust_depth)
    return np.minimum(depth, grid.D)


def test_hidden_points_against_numpy_zbuffer():
    from pipeline.data.bust import bust_depth_map

    grid = HairGrid.default()
    gt = random_strands(10, n=60, m=60, step=0.004, spread=0.1)
    surf = front_surface_depth(gt, grid, 256)
    ref = brute_surface(gt, grid, 256, bust_depth_map(256, grid)[0])
    probe = StrandSamples.of(random_strands(11, n=60, m=60, step=0.004, spread=0.1), 0.001).points
    got = hidden_points(probe, surf, grid)
    want = hidden_points(probe, ref, grid)
    assert 0.1 < want.mean() < 0.9
    assert (got == want).mean() > 0.99  # splat footprints differ at a few silhouette pixels


def test_hidden_known_answer():
    grid = HairGrid.default()
    c = head_center()
    t = np.linspace(0, 0.06, 121)[:, None]
    front = np.c_[c[0] + t * 0, c[1] - t, np.full_like(t, c[2] + 0.15)]
    behind = front - [0, 0, 0.03]  # straight behind the front strand (3 cm deeper)
    back = np.c_[c[0] + 0.03 + t * 0, c[1] - t, np.full_like(t, c[2] - 0.15)]  # behind the head
    gt = Strands.from_list([s.astype(np.float32) for s in (front, behind, back)])
    surf = front_surface_depth(gt, grid)
    h = hidden_points(gt.points, surf, grid)
    sid = gt.strand_ids()
    assert not h[sid == 0].any() and h[sid == 1].all() and h[sid == 2].all()
    assert front_surface_depth(gt, grid, bust=False)[surf < grid.D].max() <= grid.D
    # invisible F: a prediction holding only the front strand sees none of the hidden hair
    only_front = gt.subset(np.array([True, False, False]))
    f = invisible_f_score(only_front, gt, grid=grid, surface_depth=surf)
    assert f["recall"] == 0.0 and f["counted_pred"] == 0 and 0.6 < f["hidden_gt_share"] < 0.7
    full = invisible_f_score(gt, gt, grid=grid, surface_depth=surf)
    assert full["recall"] == full["precision"] == full["f"] == 1.0


# ----------------------------------------------------------------------------- silhouettes
def brute_silhouette(strands, yaw, grid, size):
    """The rasterizer's documented rule in numpy: each segment sampled at <= 0.5 px
    (``ceil(L / 0.5) + 1`` samples), each sample covering its own pixel and every pixel
    centre within half a pixel."""
    s = strands.transformed(yaw_matrix(yaw, head_center()))
    q = np.asarray(grid.world_to_pixel(s.points.astype(np.float64), size))[:, :2]
    seg = s.segment_mask()
    a, b = q[:-1][seg], q[1:][seg]
    n = np.ceil(np.linalg.norm(b - a, axis=1) / 0.5).astype(int) + 1
    k = np.repeat(np.arange(len(a)), n)
    j = np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)
    t = (j / np.maximum(n[k] - 1, 1))[:, None]
    pts = a[k] + t * (b[k] - a[k])
    m = np.zeros((size, size), bool)
    fx, fy = np.floor(pts[:, 0]).astype(int), np.floor(pts[:, 1]).astype(int)
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            ix, iy = fx + dx, fy + dy
            near = (ix + 0.5 - pts[:, 0]) ** 2 + (iy + 0.5 - pts[:, 1]) ** 2 <= 0.25
            ok = (near | ((dx == 0) & (dy == 0))) & (ix >= 0) & (ix < size) & (iy >= 0) & (iy < size)
            m[iy[ok], ix[ok]] = True
    return m


def test_silhouette_against_numpy_projection():
    grid = HairGrid.default()
    a = random_strands(12, n=80, m=60, step=0.004, spread=0.06, drop=0.1)
    for yaw in (90.0, -90.0, 180.0):
        got, ref = silhouette(a, yaw, grid), brute_silhouette(a, yaw, grid, 256)
        assert ref.sum() > 500
        assert mask_iou(got, ref) > 0.999
    b = random_strands(13, n=80, m=60, step=0.004, spread=0.06, drop=0.1)
    iou = silhouette_iou(a, b, grid=grid)
    refs = [mask_iou(brute_silhouette(a, y, grid, 256), brute_silhouette(b, y, grid, 256))
            for y in (90.0, -90.0, 180.0)]
    assert iou["mean"] == pytest.approx(np.mean([iou["side_left"], iou["side_right"], iou["back"]]))
    np.testing.assert_allclose([iou["side_left"], iou["side_right"], iou["back"]], refs, atol=1e-3)


def test_silhouette_known_answers():
    a = random_strands(14, n=40)
    assert silhouette_iou(a, a) == {"side_left": 1.0, "side_right": 1.0, "back": 1.0, "mean": 1.0}
    far = a.similarity(translation=(0.0, 0.25, 0.0))  # 25 cm up: no pixel in common
    assert silhouette_iou(far, a)["mean"] == 0.0
    assert mask_iou(np.zeros((4, 4), bool), np.zeros((4, 4), bool)) == 1.0


# ----------------------------------------------------------------------------- export
def test_export_check_round_trips():
    a = random_strands(15, n=30)
    r = export_check(a)
    assert r["checked"] >= 5  # data, hair, ply, obj, npz always; usd / abc with their extras
    for f in ("data", "hair", "ply", "obj", "npz"):
        assert r["formats"][f]["ok"], r["formats"][f]
        assert r["formats"][f]["bytes"] > 12 * a.num_points
    assert r["success"] == 1.0 and r["succeeded"] == r["checked"]
    for v in r["formats"].values():
        assert "ok" in v or "skipped" in v


def test_export_compare_finds_differences():
    a = random_strands(16, n=5)
    assert _compare(a, a, 1e-5) is None
    assert "strands read back" in _compare(a, a.subset(np.arange(4)), 1e-5)
    assert "differ" in _compare(a, a.similarity(translation=(0.0, 1e-4, 0.0)), 1e-5)
    assert "points read back" in _compare(a, Strands.from_list([s[:-1] for s in a]), 1e-5)
