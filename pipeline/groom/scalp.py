"""Roots on the reference bust's scalp: the scalp patch mesh, random surface candidates,
and blue-noise roots over the part of the scalp the hair volume covers.

:func:`covered_scalp_roots` (the roots of a run):

1. ``candidates``: points drawn uniformly by area on the bust mesh's scalp triangles,
   projected onto the analytic surface (``pipeline.data.bust.bust_sdf``), kept where
   above the hairline; normals are the SDF gradient.
2. covered: an occupied voxel lies within ``max_gap`` metres along the normal
   (:func:`kernels.roots.covered_roots`): the hair layer starts there.
3. the candidate count is raised until at least ``oversample * n`` candidates are
   covered, then ``n`` of them are chosen by farthest-point sampling (blue noise) starting
   from the covered candidate nearest the crown; roots are lifted ``lift`` metres off
   the surface along the normal (so they read SDF > 0).
"""
from __future__ import annotations

import functools
from typing import Tuple

import numpy as np

from pipeline.data import bust

#: metres a root sits above the scalp surface (within the 2 mm of a valid root)
ROOT_LIFT_M = 0.0005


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


def covered_scalp_roots(occupancy, grid, n: int, seed: int = 0, max_gap: float = 0.03,
                        oversample: int = 4, lift: float = ROOT_LIFT_M) -> Tuple[np.ndarray, np.ndarray, float]:
    """``n`` blue-noise roots over the covered scalp (steps in the module docstring).

    Args:
        occupancy: (D,H,W) hair occupancy of ``grid`` (tensor, any device).
        n: number of roots; seed: candidate sampling seed; max_gap: metres.
    Returns:
        ``(roots (n,3) float32, normals (n,3) float32, covered_fraction)``: world metres,
        and the covered share of the scalp's area (from the candidates).
    """
    from kernels.roots import covered_roots, farthest_point_sampling

    n = int(n)
    if n < 1:
        raise RootingError(f"need at least one root, got {n}")

    def covered(m, s):
        p, nr = scalp_candidates(m, s)
        c = covered_roots(occupancy, p, nr, grid, max_gap).cpu().numpy()
        return p, nr, c

    p, nr, c = covered(max(20000, 2 * n), seed)
    frac = float(c.mean()) if len(c) else 0.0
    if not c.any():
        raise RootingError("the predicted hair volume covers no part of the scalp: no root can be placed")
    want = oversample * n
    if c.sum() < want:
        m = int(np.ceil(1.1 * want / frac))
        if m > 4_000_000:
            raise RootingError(f"{n} roots over {100 * frac:.1f} % of the scalp need too many candidates ({m})")
        p, nr, c = covered(m, seed)
    p, nr = p[c], nr[c]
    n_take = min(n, len(p))
    idx = farthest_point_sampling(p, n_take, int(np.argmax(p[:, 1])))
    roots = p[idx] + lift * nr[idx]
    return roots.astype(np.float32), nr[idx].astype(np.float32), frac
