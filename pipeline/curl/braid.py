"""Three-strand braids and locks from grown strands, with the generator's braid geometry.

Grouping (:func:`group_braids`): strands are clustered into ``n_braids`` braids by the
position of their path at :data:`GROUP_AT` of their length (k-means from a farthest-point
start, seeded); in each
braid the strands are split into three bundles, contiguous thirds of their roots' angle
about the braid's root centroid (as ``pipeline.data.synth_tied`` splits a tie's strands),
and get an offset inside their bundle (uniform in a disk of :data:`BUNDLE_RADIUS` times
the braid's half-width). Each braid's centreline is the mean of its strands' paths at
equal arc fractions (:data:`CENTRE_POINTS` points), pushed out of the bust by the braid's
reach.

Geometry (:func:`kernels.curl.braid_paths`): past :data:`GATHER_AT` of its length (blended
in over :data:`GATHER_M`), every strand follows its braid's centreline at the same arc
fraction on the figure eight ``w (sin phi N + 0.5 sin 2 phi B)``,
``phi = 2 pi t / period + 2 pi k / 3`` of bundle ``k`` (the generator's braid); no two
bundle centres come closer than ``0.87 w``. Locks (``width = 0``): the strands of a group
gather into one rope of radius ``lock_radius`` about the centreline.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from kernels.strands import Strands

GROUP_AT = 0.6
GATHER_AT = 0.2
GATHER_M = 0.02
CENTRE_POINTS = 64
BUNDLE_RADIUS = 0.4
#: the generator's braid ranges (``synth._sample_tied``): half-width and period, metres
BRAID_WIDTH_M = 0.01
BRAID_PERIOD_M = 0.055
LOCK_RADIUS_M = 0.004


@dataclass
class BraidGroups:
    """Braid of every strand (S,) int32, bundle (S,) int32 in {0, 1, 2}, offset in its
    bundle (S, 2) metres, centrelines (Bn, CENTRE_POINTS, 3) float32."""

    braid: np.ndarray
    bundle: np.ndarray
    inner: np.ndarray
    centre: np.ndarray


def _kmeans(x: np.ndarray, k: int, seed: int, iters: int = 20) -> np.ndarray:
    """Labels (N,) of k-means on points (N, 3), started from a farthest-point subset
    (from a point drawn with ``seed``)."""
    from pipeline.data.synth_ops import farthest_point_sampling

    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 0xB4A1])
    c = x[farthest_point_sampling(x, k, start=int(rng.integers(len(x))))].copy()
    lab = np.zeros(len(x), np.int64)
    for _ in range(iters):
        d = ((x[:, None, :] - c[None]) ** 2).sum(-1)
        lab = d.argmin(1)
        for j in range(k):
            m = lab == j
            c[j] = x[m].mean(0) if m.any() else x[rng.integers(len(x))]
    return lab


def _thirds(ang: np.ndarray) -> np.ndarray:
    """Bundle 0, 1, 2 per strand: contiguous thirds of the angles, from the widest gap."""
    n = len(ang)
    a = np.mod(ang, 2 * np.pi)
    order = np.argsort(a, kind="stable")
    gaps = np.diff(np.concatenate([a[order], a[order[:1]] + 2 * np.pi]))
    order = np.roll(order, -(int(np.argmax(gaps)) + 1))
    out = np.zeros(n, np.int64)
    out[order] = np.minimum(3 * np.arange(n) // max(n, 1), 2)
    return out


def _at_fraction(strands: Strands, u: np.ndarray) -> np.ndarray:
    """(S, len(u), 3) points at arc fractions ``u`` of every strand."""
    rs = strands.resample(n=len(u), smooth=False)
    pad, _ = rs.to_padded(len(u))
    return pad


def group_braids(strands: Strands, n_braids: int, width: float = BRAID_WIDTH_M, seed: int = 0,
                 reach_m: float = None) -> BraidGroups:
    """Group strands into ``n_braids`` three-strand braids (module docstring)."""
    S = strands.num_strands
    if not 1 <= int(n_braids) <= max(S // 3, 1):
        raise ValueError(f"n_braids must be in [1, {max(S // 3, 1)}] for {S} strands, got {n_braids}")
    u = np.linspace(0.0, 1.0, CENTRE_POINTS)
    paths = _at_fraction(strands, u).astype(np.float64)  # (S, M, 3)
    j = int(round(GROUP_AT * (CENTRE_POINTS - 1)))
    braid = _kmeans(paths[:, j], int(n_braids), seed) if n_braids > 1 else np.zeros(S, np.int64)
    # re-label braids by size order for determinism, drop empty ones
    labels, braid = np.unique(braid, return_inverse=True)
    Bn = len(labels)
    bundle = np.zeros(S, np.int64)
    centre = np.zeros((Bn, CENTRE_POINTS, 3))
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 0xB4A2])
    for b in range(Bn):
        m = np.nonzero(braid == b)[0]
        centre[b] = paths[m].mean(0)
        r0 = paths[m, 0]
        c0 = r0.mean(0)
        t0 = centre[b, min(8, CENTRE_POINTS - 1)] - centre[b, 0]
        t0 /= max(np.linalg.norm(t0), 1e-9)
        e1 = np.cross(t0, [0.0, 0.0, 1.0])
        if np.linalg.norm(e1) < 1e-6:
            e1 = np.cross(t0, [1.0, 0.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(t0, e1)
        rel = r0 - c0
        bundle[m] = _thirds(np.arctan2(rel @ e2, rel @ e1))
    rho = BUNDLE_RADIUS * width * np.sqrt(rng.uniform(0, 1, S))
    a = rng.uniform(0, 2 * np.pi, S)
    inner = np.stack([rho * np.cos(a), rho * np.sin(a)], 1)
    centre = _push_centres(centre, (1 + BUNDLE_RADIUS) * width + 0.003 if reach_m is None else reach_m)
    return BraidGroups(braid.astype(np.int32), bundle.astype(np.int32), inner.astype(np.float32),
                       centre.astype(np.float32))


def _push_centres(centre: np.ndarray, offset: float) -> np.ndarray:
    from pipeline.data.synth_ops import bust_sdf_grid

    c = centre.reshape(-1, 3)
    return bust_sdf_grid().push(c, offset).reshape(centre.shape) if len(c) else centre


def braid_strands(strands: Strands, groups: BraidGroups, *, width: float = BRAID_WIDTH_M,
                  period: float = BRAID_PERIOD_M, spacing_m: float = 0.002, collide: bool = True) -> Strands:
    """Strands woven into their braids (``width = 0``: gathered into locks), roots unchanged."""
    from kernels.curl import braid_paths
    from pipeline.curl.apply import _bust_push, _root_normals

    S = strands.num_strands
    if S == 0:
        return strands
    L = strands.lengths().astype(np.float64)
    # a woven strand is longer than its braid: the figure eight's speed (synth_tied)
    ph = np.linspace(0.0, 2 * np.pi, 721)
    om = 2 * np.pi / period
    weave = float(np.mean(np.sqrt(1.0 + (om * width) ** 2 * (np.cos(ph) ** 2 + np.cos(2 * ph) ** 2))))
    n_out = np.maximum(np.ceil(L * weave / spacing_m).astype(np.int64) + 1, 2)
    cref = _root_normals(Strands(groups.centre.reshape(-1, 3), np.arange(len(groups.centre) + 1) * CENTRE_POINTS))
    pts, off = braid_paths(torch.from_numpy(strands.points), torch.from_numpy(strands.offsets), n_out,
                           L.astype(np.float32), groups.centre, np.full(len(groups.centre), CENTRE_POINTS, np.int32),
                           cref, groups.braid, groups.bundle, groups.inner, (GATHER_AT * L).astype(np.float32),
                           GATHER_M, width, period)
    pts, off = pts.numpy(), off.numpy()
    if collide:
        from pipeline.groom.grow import bust_collider

        root = np.zeros(len(pts), bool)
        root[off[:-1]] = True
        pts = _bust_push(pts, root, bust_collider("cpu"))
    return Strands(pts, off)


def lock_strands(strands: Strands, n_locks: int, radius: float = LOCK_RADIUS_M, seed: int = 0) -> Strands:
    """Strands gathered into ``n_locks`` rope-like locks (dreadlocks) of ``radius``."""
    g = group_braids(strands, n_locks, width=radius / BUNDLE_RADIUS, seed=seed, reach_m=radius + 0.003)
    return braid_strands(strands, g, width=0.0, period=BRAID_PERIOD_M)
