"""Root placement helpers (Warp): which surface points the hair volume covers, and
blue-noise subsets of candidate points.

- :func:`covered_roots`: one thread per candidate root; marches from the root along its
  outward normal in steps of half a voxel up to ``max_distance`` metres and reports
  whether any step lands in an occupied voxel (nearest-voxel test).
- :func:`poisson_disk_select`: dart throwing over the candidates at one radius, in
  parallel. Every candidate has a priority rank (a random permutation); the result is
  exactly what throwing the darts one by one in rank order gives (a candidate is kept
  when no kept candidate lies closer than ``radius``), computed in rounds of one Warp
  thread per candidate over a hash grid of cell size ``radius``: an undecided candidate
  is *kept* when no kept and no undecided higher-ranked candidate lies within
  ``radius``, *rejected* when a kept one does, and waits otherwise (states double
  buffered, so a round reads only the previous round's decisions). Each round decides
  at least the highest-ranked undecided candidate; ``O(M k)`` work per round for ``k``
  candidates per disk.
- :func:`blue_noise_subset`: exactly ``n`` of the candidates: the radius is searched
  (secant steps on log count against log radius, inside a bisection bracket) until a dart
  throw keeps ``n`` to ``n + n // 1000`` points, and its first ``n`` darts in rank
  order are returned (a prefix of the sequential throw: at most 0.1 % of the disks
  short of complete); after :data:`MAX_RADIUS_TRIALS` the largest radius that keeps
  more than ``n`` is used the same way.
- :func:`farthest_point_sampling`: greedy farthest-point subset (the first chosen point
  is ``start``; each next one is the candidate farthest from the chosen set, first
  maximum wins ties). One Warp thread on the CPU: ``O(n * M)`` work (the bust asset's
  fixed roots; runs use :func:`blue_noise_subset`, several times faster for 10,000 roots:
  ``bench/bench_rooting.py``).
"""
from __future__ import annotations

import math
from typing import Optional, Tuple

import numpy as np
import torch
import warp as wp

from .field import check_field, check_points, grid_args, nearest_u8, world_to_voxel
from .grid import HairGrid
from .interop import init, run_threads, to_warp, torch_stream_scope, warp_device

wp.set_module_options({"enable_backward": False})


@wp.kernel
def _covered_kernel(occ: wp.array3d(dtype=wp.uint8), roots: wp.array(dtype=wp.vec3),
                    normals: wp.array(dtype=wp.vec3), h: float, n_steps: int,
                    origin: wp.vec3, inv_s: float, D: int, H: int, W: int, out: wp.array(dtype=wp.uint8)):
    i = wp.tid()
    p = roots[i]
    nrm = normals[i]
    hit = wp.uint8(0)
    for k in range(n_steps + 1):
        q = p + (float(k) * h) * nrm
        if nearest_u8(occ, world_to_voxel(q, origin, inv_s, H, D), D, H, W) != 0:
            hit = wp.uint8(1)
            break
    out[i] = hit


def covered_roots(occupancy, roots, normals, grid: HairGrid, max_distance: float) -> torch.Tensor:
    """(K,) bool on the occupancy's device: True where an occupied voxel lies within
    ``max_distance`` metres of root k along its normal. ``occupancy`` (D,H,W) of
    ``grid.shape``; ``roots``/``normals`` (K,3) world."""
    occ = check_field(occupancy, grid, "occupancy")
    if occ.dim() != 3:
        raise ValueError(f"occupancy must be (D,H,W), got {tuple(occ.shape)}")
    dev = occ.device
    occ = (occ != 0).to(torch.uint8).contiguous()
    r = check_points(roots, dev, "roots")
    n = check_points(normals, dev, "normals")
    if n.shape != r.shape:
        raise ValueError(f"normals must match roots {tuple(r.shape)}, got {tuple(n.shape)}")
    if not (np.isfinite(max_distance) and max_distance >= 0):
        raise ValueError(f"max_distance must be a finite number >= 0, got {max_distance}")
    h = 0.5 * grid.voxel_size
    steps = int(np.ceil(max_distance / h))
    out = torch.zeros(r.shape[0], dtype=torch.uint8, device=dev)
    if r.shape[0]:
        origin, inv_s, D, H, W = grid_args(grid)
        with torch_stream_scope(dev):
            wp.launch(_covered_kernel, dim=r.shape[0],
                      inputs=[to_warp(occ, wp.uint8), to_warp(r, wp.vec3), to_warp(n, wp.vec3), float(h), steps,
                              origin, inv_s, D, H, W],
                      outputs=[to_warp(out, wp.uint8)], device=warp_device(dev))
    return out != 0


@wp.kernel
def _fps_kernel(x: wp.array(dtype=wp.vec3), dist: wp.array(dtype=float), n: int, start: int,
                idx: wp.array(dtype=wp.int32)):
    m = x.shape[0]
    j = start
    for i in range(n):
        idx[i] = j
        c = x[j]
        best = float(-1.0)
        bj = int(0)
        for k in range(m):
            d = wp.length_sq(x[k] - c)
            if d < dist[k]:
                dist[k] = d
            if dist[k] > best:
                best = dist[k]
                bj = k
        j = bj


def farthest_point_sampling(points, n: int, start: int = 0) -> np.ndarray:
    """Indices (n,) int64 of a greedy farthest-point subset of ``points`` (M,3) (numpy or
    torch; computed on the CPU), starting from index ``start``."""
    init()
    x = points.detach().cpu().numpy() if isinstance(points, torch.Tensor) else np.asarray(points)
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"points must be (M, 3), got {x.shape}")
    m = len(x)
    if not 0 <= int(n) <= m:
        raise ValueError(f"cannot choose {n} of {m} points")
    if n == 0:
        return np.zeros(0, np.int64)
    if not 0 <= int(start) < m:
        raise ValueError(f"start index {start} outside [0, {m})")
    xa = wp.array(np.ascontiguousarray(x, np.float32), dtype=wp.vec3, device="cpu")
    dist = wp.array(np.full(m, np.inf, np.float32), dtype=float, device="cpu")
    idx = wp.zeros(int(n), dtype=wp.int32, device="cpu")
    wp.launch(_fps_kernel, dim=1, inputs=[xa, dist, int(n), int(start)], outputs=[idx], device="cpu")
    return idx.numpy().astype(np.int64)


# dart states
_UNDECIDED, _KEPT, _REJECTED = 0, 1, 2


@wp.kernel
def _dart_round_kernel(grid: wp.uint64, x: wp.array(dtype=wp.vec3), rank: wp.array(dtype=wp.int32),
                       radius: float, start: int, slot: int, state_in: wp.array(dtype=wp.int32),
                       state_out: wp.array(dtype=wp.int32), undecided: wp.array(dtype=wp.int32)):
    k = wp.tid() + start
    s = state_in[k]
    if s == 0:
        p = x[k]
        rk = rank[k]
        r2 = radius * radius
        wait = int(0)
        it = wp.hash_grid_query(grid, p, radius)
        j = int(0)
        while wp.hash_grid_query_next(it, j):
            if j != k:
                d = x[j] - p
                if wp.dot(d, d) < r2:
                    sj = state_in[j]
                    if sj == 1:
                        s = 2
                        break
                    if sj == 0 and rank[j] < rk:
                        wait = 1
        if s == 0:
            if wait == 0:
                s = 1
            else:
                wp.atomic_add(undecided, slot, 1)
    state_out[k] = s


def _prepare(points, seed: int):
    x = torch.as_tensor(points.detach() if isinstance(points, torch.Tensor) else np.asarray(points))
    if x.dim() != 2 or x.shape[1] != 3:
        raise ValueError(f"points must be (M, 3), got {tuple(x.shape)}")
    x = x.to(torch.float32).contiguous()
    if not bool(torch.isfinite(x).all()):
        raise ValueError("points contain NaN or inf")
    m = x.shape[0]
    rank = np.empty(m, np.int32)
    rank[np.random.default_rng(int(seed)).permutation(m)] = np.arange(m, dtype=np.int32)
    return x, torch.from_numpy(rank).to(x.device)


def _select(x: torch.Tensor, rank: torch.Tensor, radius: float) -> torch.Tensor:
    """Kept indices (K,) int64 in rank order of one dart throw at ``radius`` (module docstring)."""
    m = x.shape[0]
    dev = x.device
    wdev = warp_device(dev)
    if m == 0:
        return torch.zeros(0, dtype=torch.int64, device=dev)
    xw, rw = to_warp(x, wp.vec3), to_warp(rank)
    grid = wp.HashGrid(*_hash_dims(x, radius), device=wdev)
    with torch_stream_scope(dev):
        grid.build(xw, float(radius))
    bufs = [torch.zeros(m, dtype=torch.int32, device=dev), torch.empty(m, dtype=torch.int32, device=dev)]
    wbufs = [to_warp(t) for t in bufs]
    # CPU: two launches on two threads, each with its own counter slot (CPU atomics are
    # not atomic across concurrent launches)
    cut = [0, m // 2, m] if dev.type == "cpu" and m >= 8192 else [0, m]
    count = torch.zeros(len(cut) - 1, dtype=torch.int32, device=dev)
    wcount = to_warp(count)
    cur = 0
    for _round in range(m):  # each round decides at least the best-ranked undecided candidate
        count.zero_()

        def job(c: int, src=wbufs[cur], dst=wbufs[1 - cur]):
            with torch_stream_scope(dev):
                wp.launch(_dart_round_kernel, dim=cut[c + 1] - cut[c], device=wdev,
                          inputs=[grid.id, xw, rw, float(radius), cut[c], c, src], outputs=[dst, wcount])

        run_threads([lambda c=c: job(c) for c in range(len(cut) - 1)], max_workers=2)
        cur = 1 - cur
        if int(count.sum()) == 0:
            break
    state = bufs[cur]
    kept = torch.nonzero(state == _KEPT).reshape(-1)
    return kept[torch.argsort(rank[kept])]


def _hash_dims(x: torch.Tensor, radius: float) -> Tuple[int, int, int]:
    """Hash-grid dimensions: the points' box in cells of ``radius``, each axis in [1, 128]."""
    ext = (x.max(0).values - x.min(0).values).cpu().numpy().astype(np.float64)
    return tuple(int(min(128, max(1, math.ceil(e / radius) + 1))) for e in ext)


def poisson_disk_select(points, radius: float, seed: int = 0) -> torch.Tensor:
    """Dart throwing at one ``radius`` (metres, or the points' unit) over ``points`` (M,3)
    (numpy or torch, CPU or CUDA) in the priority order drawn with ``seed`` -> kept
    indices (K,) int64 tensor on the points' device, in throwing order: no two kept
    points closer than ``radius``, every rejected point closer than it to a kept one."""
    if not (math.isfinite(radius) and radius > 0):
        raise ValueError(f"radius must be a finite number > 0, got {radius}")
    init()
    x, rank = _prepare(points, seed)
    return _select(x, rank, float(radius))


#: radius trials of :func:`blue_noise_subset` before it settles for a prefix
MAX_RADIUS_TRIALS = 40


#: first radius guess, in units of sqrt(area / n): a dart throw keeps n of 4n-70n
#: area-uniform scalp candidates at 0.69-0.82 of it (measured, 300-10,000 roots)
RADIUS_FACTOR = 0.7


def blue_noise_subset(points, n: int, seed: int = 0, area: Optional[float] = None) -> Tuple[np.ndarray, float]:
    """Exactly ``n`` blue-noise (Poisson-disk) points of ``points`` (M,3) (numpy or torch):
    ``(indices (n,) int64 numpy, radius)``, the indices in throwing order and the dart
    radius they keep (module docstring). Deterministic for a given ``seed``. ``area``
    (m^2, optional): the surface the points cover, for the first radius guess
    (:data:`RADIUS_FACTOR` ``* sqrt(area / n)``; without it, from the bounding box)."""
    init()
    x, rank = _prepare(points, seed)
    m = x.shape[0]
    if not 0 <= int(n) <= m:
        raise ValueError(f"cannot choose {n} of {m} points")
    n = int(n)
    order = torch.argsort(rank)
    if n == 0 or n == m:
        return order[:n].cpu().numpy().astype(np.int64), 0.0
    if area is None:  # a dome over the two largest bounding-box extents
        ext = np.sort((x.max(0).values - x.min(0).values).cpu().numpy().astype(np.float64))[::-1]
        area = 2.0 * ext[0] * max(ext[1], 1e-3 * ext[0])
    if not (math.isfinite(area) and area >= 0):
        raise ValueError(f"area must be a finite number >= 0, got {area}")
    r = RADIUS_FACTOR * math.sqrt(max(area, 1e-12) / n)
    lo, hi = 0.0, math.inf  # keeps >= n at lo (all points at radius 0), < n at hi
    best = order
    seen = []  # (log r, log count) of the trials
    for _trial in range(MAX_RADIUS_TRIALS):
        sel = _select(x, rank, r)
        k = int(sel.numel())
        if n <= k <= n + n // 1000:
            return sel[:n].cpu().numpy().astype(np.int64), r
        if k > n:
            lo, best = r, sel
        else:
            hi = r
        if math.isfinite(hi) and hi - lo <= 1e-7 * hi:
            break
        seen.append((math.log(r), math.log(max(k, 1))))
        slope = -2.0  # count ~ r^-2 until two trials measure the local slope
        if len(seen) >= 2 and seen[-1][0] != seen[-2][0]:
            slope = min(-0.25, (seen[-1][1] - seen[-2][1]) / (seen[-1][0] - seen[-2][0]))
        nxt = r * math.exp((math.log(n + n // 2000) - math.log(max(k, 1))) / slope)
        if not lo < nxt < hi:
            nxt = 0.5 * (lo + hi) if math.isfinite(hi) else 2.0 * r
        r = nxt
    return best[:n].cpu().numpy().astype(np.int64), lo
