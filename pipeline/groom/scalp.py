"""Roots on the reference bust's scalp: the scalp patch mesh, random surface candidates,
and blue-noise roots over the part of the scalp the hair volume covers.

:func:`covered_scalp_roots` (the roots of a run):

1. ``candidates``: points drawn uniformly by area on the bust mesh's scalp triangles,
   projected onto the analytic surface (``pipeline.data.bust.snap_to_surface``, one
   Warp thread per point), kept where above the hairline; normals are the SDF gradient.
2. covered: an occupied voxel lies within ``gap`` metres along the normal
   (:func:`kernels.roots.covered_roots`): the hair layer starts there. The gap is the
   first of :data:`GAPS_M` that covers :data:`MIN_COVERED` of the scalp.
3. more candidates are drawn until at least ``oversample * n`` of them are covered
   (at least 20,000 are drawn), then ``n`` of them are chosen by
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
    triangles :func:`pipeline.data.bust.scalp_face_mask` keeps. Cached: do not mutate."""
    v, f = bust.bust_arrays()
    f = f[bust.scalp_face_mask(v, f)]
    used, inv = np.unique(f.reshape(-1), return_inverse=True)
    return v[used].astype(np.float32), inv.reshape(-1, 3).astype(np.int64)


@functools.lru_cache(maxsize=1)
def scalp_area() -> float:
    """Area (m^2) of the scalp patch :func:`scalp_mesh`."""
    v, f = scalp_mesh()
    tri = v[f].astype(np.float64)
    return float(0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum())


def scalp_candidates(m: int, seed) -> Tuple[np.ndarray, np.ndarray]:
    """About ``m`` random scalp points (area-uniform) and their outward normals, (M,3)
    float64 each, on the analytic surface (|sdf| < 0.1 mm) above the hairline.
    ``seed``: anything :func:`numpy.random.default_rng` takes."""
    v, f = scalp_mesh()
    p, nrm = bust.snap_to_surface(bust.sample_triangles(v[f], int(m), np.random.default_rng(seed)))
    keep = bust.in_scalp(p)
    return p[keep].astype(np.float64), nrm[keep].astype(np.float64)


def covered_scalp_roots(occupancy, grid, n: int, seed: int = 0, max_gap=GAPS_M,
                        oversample: int = 4, lift: float = ROOT_LIFT_M,
                        exclude=None) -> Tuple[np.ndarray, np.ndarray, float, float]:
    """``n`` blue-noise roots over the covered scalp (steps in the module docstring).

    Args:
        occupancy: (D,H,W) hair occupancy of ``grid`` (tensor, any device).
        n: number of roots; seed: candidate sampling seed.
        max_gap: metres, or increasing metres to try in turn: the first gap under which
            at least :data:`MIN_COVERED` of the scalp is covered is used (else the largest
            that covers any of it): a volume predicted off the head still gets roots.
        exclude: optional callable, (M,3) world points -> (M,) bool, root positions (lifted)
            that may not be roots (e.g. :class:`pipeline.fit.roots.SkinRoots`); they count as
            not covered.
    Returns:
        ``(roots (n,3) float32, normals (n,3) float32, covered_fraction, gap)``: world
        metres, the covered share of the scalp's area (from the candidates) and the gap.
    """
    from kernels.roots import blue_noise_subset, covered_roots

    n = int(n)
    if n < 1:
        raise RootingError(f"need at least one root, got {n}")

    gaps = [float(g) for g in np.atleast_1d(max_gap)]
    m0 = max(20000, 2 * n)
    p, nr = scalp_candidates(m0, seed)
    allowed = np.ones(len(p), bool) if exclude is None else ~np.asarray(exclude(p + lift * nr), bool)
    gap, c = gaps[-1], None
    for g in gaps:
        cg = covered_roots(occupancy, p, nr, grid, g).cpu().numpy() & allowed
        if cg.any():
            gap, c = g, cg
        if cg.mean() >= MIN_COVERED:
            break
    if c is None:
        raise RootingError(f"the predicted hair volume lies farther than {100 * gaps[-1]:.0f} cm from every "
                           "part of the scalp" + ("" if exclude is None else " the photo shows hair on")
                           + ": no root can be placed")
    frac = float(c.mean())
    want = oversample * n
    if c.sum() < want:  # draw the missing covered candidates at the rate just seen
        extra = int(np.ceil(1.1 * (want - c.sum()) * m0 / c.sum()))
        if m0 + extra > 4_000_000:
            raise RootingError(f"{n} roots over {100 * frac:.1f} % of the scalp need too many candidates "
                               f"({m0 + extra})")
        p2, nr2 = scalp_candidates(extra, [seed, 1])
        c2 = covered_roots(occupancy, p2, nr2, grid, gap).cpu().numpy()
        if exclude is not None:
            c2 &= ~np.asarray(exclude(p2 + lift * nr2), bool)
        p, nr, c = np.concatenate([p, p2]), np.concatenate([nr, nr2]), np.concatenate([c, c2])
    p, nr = p[c], nr[c]
    n_take = min(n, len(p))
    idx, _ = blue_noise_subset(p, n_take, seed=seed, area=frac * scalp_area())
    roots = p[idx] + lift * nr[idx]
    return roots.astype(np.float32), nr[idx].astype(np.float32), frac, gap
