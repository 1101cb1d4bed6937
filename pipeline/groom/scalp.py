"""Roots on the reference bust's scalp: the scalp patch mesh, random surface candidates,
and blue-noise roots over the part of the scalp the hair volume covers.

:func:`covered_scalp_roots` (the roots of a run):

1. ``candidates``: points drawn uniformly by area on the bust mesh's scalp triangles,
   projected onto the analytic surface (``pipeline.data.bust.bust_sdf``), kept where
   above the hairline; normals are the SDF gradient.
2. covered: an occupied voxel lies within ``gap`` metres along the normal
   (:func:`kernels.roots.covered_roots`): the hair layer starts there. The gap is the
   first of :data:`GAPS_M` that covers :data:`MIN_COVERED` of the scalp.
3. the candidate count is raised until at least ``oversample * n`` candidates are
   covered (at least 20,000 candidates are drawn), then ``n`` of them are chosen by
   parallel dart throwing (Poisson-disk blue noise,
   :func:`kernels.roots.blue_noise_subset`, seeded by ``seed``); roots are lifted
   ``lift`` metres off the surface along the normal (so they read SDF > 0).
"""
from __future__ import annotations

import functools
from typing import Tuple

import numpy as np

from pipeline.data import bust

#: metres a root sits above the scalp surface (within the 2 mm of a valid root)
ROOT_LIFT_M = 0.0005
#: gaps (metres) between scalp and hair layer tried in turn (the bust prior's shell is 12 cm)
GAPS_M = (0.03, 0.06, 0.12)
#: share of the scalp that must be covered before a larger gap is tried
MIN_COVERED = 0.1


class RootingError(ValueError):
    """No part of the scalp is covered by the hair volume, or bad rooting parameters."""


@functools.lru_cache(maxsize=1)
def scalp_mesh() -> Tuple[np.ndarray, np.ndarray]:
    """The bust mesh's scalp patch: ``(vertices (V,3) float32, faces (F,3) int64)``, the
    triangles whose centroid lies above the hairline. Cached: do not mutate."""
    m = bust.reference_bust()
    v = np.asarray(m.vertices, np.float64)
    f = np.asarray(m.faces, np.int64)
    c = v[f].mean(axis=1)
    keep = bust.in_scalp(c) & (c[:, 1] > bust.CUT_Y + 0.3)
    f = f[keep]
    used, inv = np.unique(f.reshape(-1), return_inverse=True)
    return v[used].astype(np.float32), inv.reshape(-1, 3).astype(np.int64)


@functools.lru_cache(maxsize=1)
def scalp_area() -> float:
    """Area (m^2) of the scalp patch :func:`scalp_mesh`."""
    v, f = scalp_mesh()
    tri = v[f].astype(np.float64)
    return float(0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum())


def _project(p: np.ndarray, iters: int = 6) -> np.ndarray:
    for _ in range(iters):
        p = p - bust.bust_sdf(p)[:, None] * bust.bust_sdf_gradient(p)
    return p


def scalp_candidates(m: int, seed: int) -> Tuple[np.ndarray, np.ndarray]:
    """About ``m`` random scalp points (area-uniform) and their outward normals, (M,3)
    float64 each, on the analytic surface (|sdf| < 0.1 mm) above the hairline."""
    v, f = scalp_mesh()
    tri = v[f].astype(np.float64)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    rng = np.random.default_rng(seed)
    t = rng.choice(len(tri), size=int(m), p=area / area.sum())
    r1, r2 = rng.random(int(m)), rng.random(int(m))
    s = np.sqrt(r1)
    bary = np.stack([1 - s, s * (1 - r2), s * r2], axis=1)
    p = _project(np.einsum("mk,mkj->mj", bary, tri[t]))
    p = p[bust.in_scalp(p)]
    return p, np.asarray(bust.bust_sdf_gradient(p), np.float64)


def covered_scalp_roots(occupancy, grid, n: int, seed: int = 0, max_gap=GAPS_M,
                        oversample: int = 4, lift: float = ROOT_LIFT_M) -> Tuple[np.ndarray, np.ndarray, float, float]:
    """``n`` blue-noise roots over the covered scalp (steps in the module docstring).

    Args:
        occupancy: (D,H,W) hair occupancy of ``grid`` (tensor, any device).
        n: number of roots; seed: candidate sampling seed.
        max_gap: metres, or increasing metres to try in turn: the first gap under which
            at least :data:`MIN_COVERED` of the scalp is covered is used (else the largest
            that covers any of it): a volume predicted off the head still gets roots.
    Returns:
        ``(roots (n,3) float32, normals (n,3) float32, covered_fraction, gap)``: world
        metres, the covered share of the scalp's area (from the candidates) and the gap.
    """
    from kernels.roots import blue_noise_subset, covered_roots

    n = int(n)
    if n < 1:
        raise RootingError(f"need at least one root, got {n}")

    def covered(m, s):
        p, nr = scalp_candidates(m, s)
        return p, nr, covered_roots(occupancy, p, nr, grid, gap).cpu().numpy()

    gaps = [float(g) for g in np.atleast_1d(max_gap)]
    p, nr = scalp_candidates(max(20000, 2 * n), seed)
    gap, c = gaps[-1], None
    for g in gaps:
        cg = covered_roots(occupancy, p, nr, grid, g).cpu().numpy()
        if cg.any():
            gap, c = g, cg
        if cg.mean() >= MIN_COVERED:
            break
    if c is None:
        raise RootingError(f"the predicted hair volume lies farther than {100 * gaps[-1]:.0f} cm from every "
                           "part of the scalp: no root can be placed")
    frac = float(c.mean())
    want = oversample * n
    if c.sum() < want:
        m = int(np.ceil(1.1 * want / frac))
        if m > 4_000_000:
            raise RootingError(f"{n} roots over {100 * frac:.1f} % of the scalp need too many candidates ({m})")
        p, nr, c = covered(m, seed)
    p, nr = p[c], nr[c]
    n_take = min(n, len(p))
    idx, _ = blue_noise_subset(p, n_take, seed=seed, area=frac * scalp_area())
    roots = p[idx] + lift * nr[idx]
    return roots.astype(np.float32), nr[idx].astype(np.float32), frac, gap
