"""Benchmark the Warp geometry kernels against vectorised numpy and torch versions.

    python bench/bench_kernels.py --device cpu --json out/bench_kernels_cpu.json [--quick]

Median wall time of several runs per op (after one warm-up run that includes Warp's
kernel compilation). Inputs are procedural: curved strands hanging from a hemisphere of
roots inside the grid box. The numpy/torch versions implement the same op vectorised over
all items (voxelize: half-voxel point sampling instead of exact traversal).
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import statistics
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
os.environ.setdefault("WARP_CACHE_PATH", str(ROOT / ".warp-cache"))
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

import numpy as np  # noqa: E402
import torch  # noqa: E402
import torch.nn.functional as F  # noqa: E402
from test_fill import reference_fill  # noqa: E402  (vectorised numpy fill)
from test_trace import np_trilinear, numpy_trace  # noqa: E402  (vectorised numpy tracer)

from kernels.field import sample_field  # noqa: E402
from kernels.fill import fill_holes  # noqa: E402
from kernels.grid import HairGrid  # noqa: E402
from kernels.prune import prune_strands  # noqa: E402
from kernels.sampling import sample_points  # noqa: E402
from kernels.strands import Strands  # noqa: E402
from kernels.trace import trace_strands  # noqa: E402
from kernels.voxelize import voxelize  # noqa: E402


def make_strands(grid: HairGrid, n: int, L: int, seed: int = 0) -> Strands:
    """Curved strands (L points, ~1.5 mm steps) hanging from a hemisphere of roots."""
    rng = np.random.default_rng(seed)
    th = rng.random(n) * 2 * np.pi
    ph = rng.random(n) * np.pi / 2.2
    c = np.array([-0.007, 1.62, 0.01])
    r = 0.1
    roots = c + r * np.stack([np.cos(th) * np.sin(ph), np.cos(ph), np.sin(th) * np.sin(ph)], 1)
    out = roots + 0.004 * rng.standard_normal((n, 3))
    t = np.linspace(0, 1, L)[None, :]
    rad = (r + 0.03 + 0.06 * t) * np.sin(ph)[:, None] + 0.01
    pts = np.stack([c[0] + rad * np.cos(th)[:, None], roots[:, 1:2] - 0.15 * t * (1 + 0.5 * rng.random((n, 1))),
                    c[2] + rad * np.sin(th)[:, None]], -1)
    pts[:, :, 1] += 0.01 * np.sin(12 * t + rng.random((n, 1)) * 6)
    pts += out[:, None, :] - pts[:, :1]
    return Strands.from_lengths(pts.reshape(-1, 3).astype(np.float32), np.full(n, L))


def timeit(fn, reps):
    fn()
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts) * 1e3


# ----------------------------------------------------------------------------- numpy / torch versions
def np_voxelize(strands, grid):
    P = strands.points.astype(np.float64)
    seg = strands.segment_mask()
    a, b = P[:-1][seg], P[1:][seg]
    v0, v1 = grid.world_to_voxel(a), grid.world_to_voxel(b)
    n = np.maximum(np.ceil(np.linalg.norm(v1 - v0, axis=1) / 0.5).astype(int), 1)
    sid = np.repeat(np.arange(len(a)), n)
    t = (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n) + 0.5) / n[sid]
    v = v0[sid] + (v1 - v0)[sid] * t[:, None]
    tan = b - a
    tan /= np.maximum(np.linalg.norm(tan, axis=1, keepdims=True), 1e-12)
    i = np.floor(v).astype(np.int64)
    ok = np.all((i >= 0) & (i < [grid.W, grid.H, grid.D]), axis=1)
    flat = (i[ok, 2] * grid.H + i[ok, 1]) * grid.W + i[ok, 0]
    N = grid.D * grid.H * grid.W
    acc = np.stack([np.bincount(flat, tan[sid[ok], k], N) for k in range(3)], 1)
    nrm = np.linalg.norm(acc, axis=1, keepdims=True)
    return (acc / np.maximum(nrm, 1e-12)).reshape(grid.shape + (3,)), (nrm[:, 0] > 0).reshape(grid.shape)


def torch_voxelize(pts, seg, grid):
    a, b = pts[:-1][seg], pts[1:][seg]
    v0, v1 = grid.world_to_voxel(a), grid.world_to_voxel(b)
    n = torch.clamp(torch.ceil((v1 - v0).norm(dim=1) / 0.5).long(), min=1)
    sid = torch.repeat_interleave(torch.arange(len(a)), n)
    t = (torch.arange(int(n.sum())) - torch.repeat_interleave(torch.cumsum(n, 0) - n, n) + 0.5) / n[sid]
    v = v0[sid] + (v1 - v0)[sid] * t[:, None]
    tan = F.normalize(b - a, dim=1)
    i = torch.floor(v).long()
    ok = ((i >= 0) & (i < torch.tensor([grid.W, grid.H, grid.D]))).all(1)
    flat = (i[ok, 2] * grid.H + i[ok, 1]) * grid.W + i[ok, 0]
    acc = torch.zeros(grid.D * grid.H * grid.W, 3).index_add_(0, flat, tan[sid[ok]])
    nrm = acc.norm(dim=1, keepdim=True)
    return (acc / nrm.clamp_min(1e-12)).view(grid.shape + (3,)), (nrm[:, 0] > 0).view(grid.shape)


def torch_fill(ori, occ, iters=16, k=14):
    w1 = torch.tensor([0.5, 1.0, 0.5])
    w = (w1[:, None, None] * w1[None, :, None] * w1[None, None, :])
    ones = torch.ones(1, 1, 3, 3, 3)
    ones[0, 0, 1, 1, 1] = 0
    wk = (w * ones[0, 0]).expand(3, 1, 3, 3, 3).contiguous()
    o = ori.permute(3, 0, 1, 2)[None].clone()
    c = occ.float()[None, None]
    for _ in range(iters):
        cnt = F.conv3d(c, ones, padding=1)
        acc = F.conv3d(o * c, wk, padding=1, groups=3)
        nrm = acc.norm(dim=1, keepdim=True)
        fill = (c == 0) & (cnt >= k) & (nrm > 1e-6)
        if not bool(fill.any()):
            break
        o = torch.where(fill, acc / nrm.clamp_min(1e-12), o)
        c = torch.where(fill, torch.ones_like(c), c)
    return o[0].permute(1, 2, 3, 0), c[0, 0]


def np_sample(pts, grid, n_near, n_uni, sigma, seed, ori, occ):
    rng = np.random.default_rng(seed)
    near = pts[rng.integers(0, len(pts), n_near)] + sigma * rng.standard_normal((n_near, 3))
    lo, hi = grid.bounds
    q = np.concatenate([near, lo + rng.random((n_uni, 3)) * (hi - lo)])
    i = grid.voxel_index(q)
    ok = np.all((i >= 0) & (i < [grid.W, grid.H, grid.D]), axis=1)
    ii = np.where(ok[:, None], i, 0)
    return q, occ[ii[:, 2], ii[:, 1], ii[:, 0]] * ok, ori[ii[:, 2], ii[:, 1], ii[:, 0]] * ok[:, None]


def torch_sample(pts, grid, n_near, n_uni, sigma, seed, ori, occ):
    g = torch.Generator().manual_seed(seed)
    near = pts[torch.randint(0, len(pts), (n_near,), generator=g)] + sigma * torch.randn(n_near, 3, generator=g)
    lo, hi = (torch.from_numpy(b.astype(np.float32)) for b in grid.bounds)
    q = torch.cat([near, lo + torch.rand(n_uni, 3, generator=g) * (hi - lo)])
    i = grid.voxel_index(q)
    ok = ((i >= 0) & (i < torch.tensor([grid.W, grid.H, grid.D]))).all(1)
    ii = torch.where(ok[:, None], i, 0)
    return q, occ[ii[:, 2], ii[:, 1], ii[:, 0]] * ok, ori[ii[:, 2], ii[:, 1], ii[:, 0]] * ok[:, None]


def torch_trace(ori, occ, seeds, grid, step=0.5, max_steps=100):
    """Euler tracer in torch with grid_sample lookups (default rule, nearest occupancy)."""
    f = ori.permute(3, 0, 1, 2)[None]
    h = step * grid.voxel_size
    cs = 0.5
    K = len(seeds)
    size = torch.tensor([grid.W, grid.H, grid.D])

    def look(p):
        g = grid.world_to_normalized(p).view(1, 1, 1, -1, 3)
        return F.grid_sample(f, g, align_corners=False).view(3, -1).T

    def inside(p):
        i = grid.voxel_index(p)
        ok = ((i >= 0) & (i < size)).all(1)
        ii = torch.where(ok[:, None], i, 0)
        return ok & (occ[ii[:, 2], ii[:, 1], ii[:, 0]] != 0)

    d0 = F.normalize(look(seeds), dim=1)
    ok0 = inside(seeds)
    out = []
    for sign in (-1.0, 1.0):
        p, prev = seeds.clone(), sign * d0
        alive = ok0.clone()
        buf = torch.zeros(K, max_steps, 3)
        n = torch.zeros(K, dtype=torch.long)
        for _ in range(max_steps):
            d = sign * look(p)
            d = torch.where(((d * prev).sum(1) < 0)[:, None], -d, d)
            nd = d.norm(dim=1, keepdim=True)
            d = d / nd.clamp_min(1e-12)
            q = p + h * d
            alive &= (nd[:, 0] > 1e-6) & ((d * prev).sum(1) >= cs) & inside(q)
            if not bool(alive.any()):
                break
            buf[alive, n[alive]] = q[alive]
            n += alive
            p = torch.where(alive[:, None], q, p)
            prev = torch.where(alive[:, None], d, prev)
        out.append((buf, n))
    return out


def np_prune(strands, occ, grid, min_points=2):
    """Split-mode pruning, vectorised: keep mask, run ids by cumsum, run lengths by bincount."""
    i = grid.voxel_index(strands.points)
    ok = np.all((i >= 0) & (i < [grid.W, grid.H, grid.D]), axis=1)
    ii = np.where(ok[:, None], i, 0)
    keep = ok & (occ[ii[:, 2], ii[:, 1], ii[:, 0]] != 0)
    first = np.zeros(len(keep), bool)
    first[strands.offsets[:-1][strands.counts > 0]] = True
    start = keep & (first | ~np.concatenate([[False], keep[:-1]]))
    run = np.cumsum(start) - 1
    rl = np.bincount(run[keep], minlength=int(start.sum()))
    good = rl >= min_points
    sel = keep & good[np.where(keep, run, 0)]
    return strands.points[sel], rl[good]


def torch_prune(pts, offsets, counts, occ, grid, min_points=2):
    i = grid.voxel_index(pts)
    ok = ((i >= 0) & (i < torch.tensor([grid.W, grid.H, grid.D]))).all(1)
    ii = torch.where(ok[:, None], i, 0)
    keep = ok & (occ[ii[:, 2], ii[:, 1], ii[:, 0]] != 0)
    first = torch.zeros(len(keep), dtype=torch.bool)
    first[offsets[:-1][counts > 0]] = True
    prev = torch.cat([torch.zeros(1, dtype=torch.bool), keep[:-1]])
    start = keep & (first | ~prev)
    run = torch.cumsum(start.long(), 0) - 1
    rl = torch.bincount(run[keep], minlength=int(start.sum()))
    good = rl >= min_points
    sel = keep & good[torch.where(keep, run, 0)]
    return pts[sel], rl[good]


# ----------------------------------------------------------------------------- main
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    ap.add_argument("--json", required=True)
    ap.add_argument("--quick", action="store_true", help="small sizes, 3 runs (smoke test)")
    ap.add_argument("--reps", type=int, default=None)
    a = ap.parse_args(argv)
    dev = torch.device(a.device)
    reps = a.reps or (3 if a.quick else 5)
    S, L = (1000, 100) if a.quick else (10000, 100)
    n_seeds = (2000,) if a.quick else (10000, 50000)
    n_query = 100_000 if a.quick else 1_000_000
    cpu_ref = a.device == "cpu"  # numpy / torch-CPU baselines only next to CPU runs
    res = {"device": a.device, "torch": torch.__version__, "platform": platform.platform(),
           "cpu_count": os.cpu_count(), "load_avg": os.getloadavg(), "reps": reps, "quick": a.quick,
           "results": []}

    def rec(op, sizes, **times):
        row = {"op": op, "sizes": sizes, **{k + "_ms": round(v, 3) for k, v in times.items()}}
        print(json.dumps(row), flush=True)
        res["results"].append(row)

    sync = (lambda: torch.cuda.synchronize()) if dev.type == "cuda" else (lambda: None)
    strands = make_strands(HairGrid.default(), S, L)
    pts_c, off_c = strands.to_torch("cpu")
    pts_d, off_d = pts_c.to(dev), off_c.to(dev)
    for scale in (1, 2):
        g = HairGrid(scale)
        t_w = timeit(lambda: (voxelize((pts_d, off_d), g), sync()), reps)
        kw = {}
        if cpu_ref:
            seg = torch.from_numpy(strands.segment_mask())
            kw = dict(numpy=timeit(lambda: np_voxelize(strands, g), max(1, reps // 2)),
                      torch=timeit(lambda: torch_voxelize(pts_c, seg, g), max(1, reps // 2)))
        rec("voxelize", dict(strands=S, points_per_strand=L, grid=list(g.shape)), warp=t_w, **kw)

    g = HairGrid.default()
    vf = voxelize((pts_d, off_d), g)
    ori_d, occ_d = vf.orientation, vf.occupancy
    ori_c, occ_c = ori_d.cpu(), occ_d.cpu()
    ori_n, occ_n = ori_c.numpy(), occ_c.numpy()

    q = torch.from_numpy(np.random.default_rng(1).uniform(g.bounds[0], g.bounds[1], (n_query, 3)).astype(np.float32))
    qd = q.to(dev)
    kw = {}
    if cpu_ref:
        kw = dict(numpy=timeit(lambda: np_trilinear(ori_n, g.world_to_voxel(q.numpy().astype(np.float64))), 1),
                  torch=timeit(lambda: F.grid_sample(ori_c.permute(3, 0, 1, 2)[None],
                                                     g.world_to_normalized(q).view(1, 1, 1, -1, 3),
                                                     align_corners=False), reps))
    rec("sample_field_vec3", dict(points=n_query, grid=list(g.shape)),
        warp=timeit(lambda: (sample_field(ori_d, qd, g), sync()), reps), **kw)

    kw = {}
    if cpu_ref:
        kw = dict(numpy=timeit(lambda: reference_fill(ori_n, occ_n, max_iters=4), 1),
                  torch=timeit(lambda: torch_fill(ori_c, occ_c, iters=4), 1))
    rec("fill_holes", dict(grid=list(g.shape), occupied=int(occ_c.sum()), max_iters=4, min_neighbors=14),
        warp=timeit(lambda: (fill_holes(ori_d, occ_d, max_iters=4), sync()), reps), **kw)

    nn_, nu = int(n_query * 0.8), n_query - int(n_query * 0.8)
    kw = {}
    if cpu_ref:
        kw = dict(numpy=timeit(lambda: np_sample(strands.points, g, nn_, nu, 0.005, 0, ori_n, occ_n), reps),
                  torch=timeit(lambda: torch_sample(pts_c, g, nn_, nu, 0.005, 0, ori_c, occ_c), reps))
    rec("sample_points", dict(n_near=nn_, n_uniform=nu, strand_points=strands.num_points),
        warp=timeit(lambda: (sample_points((pts_d, off_d), g, nn_, nu, 0.005, 0, ori_d, occ_d), sync()), reps),
        **kw)

    filled_o, filled_c = fill_holes(ori_d, occ_d)
    fo_c, fc_c = filled_o.cpu(), filled_c.cpu()
    for K in n_seeds:
        occ_idx = np.argwhere(fc_c.numpy())
        rng = np.random.default_rng(K)
        sv = occ_idx[rng.integers(0, len(occ_idx), K)][:, ::-1] + rng.random((K, 3))
        seeds = torch.from_numpy(g.voxel_to_world(sv).astype(np.float32))
        sd = seeds.to(dev)
        for integ in ("euler", "rk2"):
            kw = {}
            if cpu_ref and integ == "euler" and K <= 10000:
                kw = dict(numpy=timeit(lambda: numpy_trace(fo_c.numpy(), fc_c.numpy(), seeds.numpy(), g), 1),
                          torch=timeit(lambda: torch_trace(fo_c, fc_c, seeds, g), 1))
            holder = {}

            def run_w():
                holder["s"] = trace_strands(filled_o, filled_c, sd, g, step=0.5, max_steps=100,
                                            integrator=integ, return_tensors=True)
                sync()
            t_w = timeit(run_w, reps)
            pts_out = holder["s"][0]
            rec("trace_strands", dict(seeds=K, max_steps_each_way=100, step_vox=0.5, integrator=integ,
                                      out_points=int(pts_out.shape[0]),
                                      mean_points=round(float(pts_out.shape[0]) / max(len(holder["s"][2]), 1), 1)),
                warp=t_w, **kw)

    kw = {}
    if cpu_ref:
        kw = dict(numpy=timeit(lambda: np_prune(strands, fc_c.numpy(), g), reps),
                  torch=timeit(lambda: torch_prune(pts_c, off_c, torch.diff(off_c), fc_c, g), reps))
    rec("prune_strands", dict(strands=S, points=strands.num_points, mode="split"),
        warp=timeit(lambda: (prune_strands((pts_d, off_d), filled_c, g, return_tensors=True), sync()), reps), **kw)

    out = pathlib.Path(a.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(out.suffix + ".tmp")
    tmp.write_text(json.dumps(res, indent=1))
    os.replace(tmp, out)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
