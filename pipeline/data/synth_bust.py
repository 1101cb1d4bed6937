"""The bust side of the procedural generator, shared by :mod:`pipeline.data.synth` and
:mod:`pipeline.data.synth_tied`: the head geometry and the keep-out zone over the face,
the scalp roots, the collisions with the bust, and the common last step (final collision
pass, the inside-the-bust test the cuts use, equal-spacing resample).

Curves are padded ``(S, M, 3)`` float arrays (world metres, root first).
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from kernels.grid import HairGrid
from kernels.strands import Strands
from pipeline.data import bust
from pipeline.data import synth_ops as ops

BOX_MARGIN = 0.001  # strands end at least 1 mm inside the grid box
FINAL_OFFSET = 0.002  # child distance from the skin after the final pass (m)


# ---------------------------------------------------------------------- bust geometry
@dataclass(frozen=True)
class Geometry:
    """Where the bust is, for the generator (world metres; :func:`geometry`)."""

    center: np.ndarray  # head centre (3,)
    cx: float  # mid-plane x
    face_top: float  # keep-out zone: below this height ...
    face_yc: float  # ... an ellipse in (x, y) of centre (cx, face_yc)
    face_hy: float
    face_wx: float
    face_z: float  # ... in front of this z
    front_hairline_y: float
    lo: np.ndarray  # grid box shrunk by the margin
    hi: np.ndarray


@functools.lru_cache(maxsize=1)
def geometry() -> Geometry:
    """The reference bust's :class:`Geometry` (computed once)."""
    lm = bust.landmarks()
    c = bust.head_center()
    eyes = 0.5 * (lm["eye_image_left"] + lm["eye_image_right"])
    eye_gap = abs(lm["eye_image_right"][0] - lm["eye_image_left"][0])
    top = float(eyes[1] + 0.025)
    bot = float(lm["chin"][1] - 0.015)
    b = HairGrid.default().bounds
    return Geometry(center=c, cx=float(c[0]), face_top=top, face_yc=0.5 * (top + bot) + 0.005,
                    face_hy=0.5 * (top - bot) + 0.012, face_wx=float(eye_gap), face_z=float(c[2] + 0.01),
                    front_hairline_y=float(lm["forehead"][1]),
                    lo=b[0] + BOX_MARGIN, hi=b[1] - BOX_MARGIN)


def face_push(p: np.ndarray, side: np.ndarray, geo: Geometry) -> np.ndarray:
    """Move points (N, 3) out of the keep-out zone over the face sideways, toward the
    side ``side`` (N,) (+-1) of their strand, so no strand crosses the face (new array)."""
    p = np.array(p, np.float32)
    ry = (p[:, 1] - geo.face_yc) / geo.face_hy
    hw = geo.face_wx * np.sqrt(np.clip(1.0 - ry * ry, 0.0, 1.0))
    dx = p[:, 0] - geo.cx
    m = (p[:, 1] < geo.face_top) & (p[:, 2] > geo.face_z) & (np.abs(dx) < hw)
    if m.any():
        p[m, 0] = geo.cx + side[m] * hw[m]
    return p


def collide(p: np.ndarray, offset, side: np.ndarray, geo: Geometry) -> np.ndarray:
    """Push points (N, 3) ``offset`` (m) out of the bust and out of the face zone."""
    grid = ops.bust_sdf_grid()
    return grid.push(face_push(grid.push(p, offset), side, geo), offset)


@functools.lru_cache(maxsize=4)
def scalp_roots(n: int):
    """``n`` evenly spaced scalp roots and their normals, float64 ``(n, 3)`` each: the bust's
    shipped roots (``bust.scalp_roots``) at ``n >= 10000``, else their farthest-point subset
    from the top of the head."""
    if n == 10000 or n > 10000:
        r, nr = bust.scalp_roots(n, 0)
        return r.astype(np.float64), nr.astype(np.float64)
    r, nr = bust.scalp_roots(10000, 0)
    top = int(np.argmax(r[:, 1]))
    idx = np.sort(ops.farthest_point_sampling(r, n, start=top))
    return r[idx].astype(np.float64), nr[idx].astype(np.float64)


# ---------------------------------------------------------------------- small helpers
def smooth_noise(dirs: np.ndarray, rng: np.random.Generator, terms: int = 4, freq: float = 3.0) -> np.ndarray:
    """A smooth random function of unit directions (N, 3), roughly in [-1, 1]."""
    k = rng.normal(size=(terms, 3)) * freq
    ph = rng.uniform(0, 2 * np.pi, terms)
    arg = dirs[:, 0:1] * k[:, 0] + dirs[:, 1:2] * k[:, 1] + dirs[:, 2:3] * k[:, 2]  # dirs @ k.T, no BLAS
    return np.cos(arg + ph).sum(axis=1) / np.sqrt(terms / 2.0)


def unit(v: np.ndarray) -> np.ndarray:
    """Vectors ``v`` (..., 3) scaled to unit length (zero vectors stay ~zero)."""
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


# ---------------------------------------------------------------------- the shared last step
def final_collision(curves: np.ndarray, face_side: np.ndarray, geo: Geometry) -> np.ndarray:
    """Curves (S, M, 3) with every point but the root pushed ``FINAL_OFFSET`` out of the
    bust and the face zone (strand sides ``face_side`` (S,)), one smoothing pass between
    two collisions (new float32 array)."""
    S, M = curves.shape[:2]
    curves = np.array(curves, np.float32)
    pt_side = np.repeat(face_side, M - 1)
    curves[:, 1:] = collide(curves[:, 1:].reshape(-1, 3), FINAL_OFFSET, pt_side, geo).reshape(S, M - 1, 3)
    sm = curves.copy()
    sm[:, 1:-1] = 0.5 * curves[:, 1:-1] + 0.25 * (curves[:, :-2] + curves[:, 2:])
    curves = sm
    curves[:, 1:] = collide(curves[:, 1:].reshape(-1, 3), FINAL_OFFSET, pt_side, geo).reshape(S, M - 1, 3)
    return curves


def inside_bust(curves: np.ndarray) -> np.ndarray:
    """(S, M) bool: points of the curves (S, M, 3), or the midpoints of the segments ending
    there, inside the analytic bust (exact check where the SDF grid says "near the
    skin"), so a strand cut before its first True point never jumps through the bust."""
    S, M = curves.shape[:2]
    grid = ops.bust_sdf_grid()
    inside = np.zeros((S, M), bool)
    for probe, sl in ((curves, slice(0, M)), (0.5 * (curves[:, 1:] + curves[:, :-1]), slice(1, M))):
        flat = probe.reshape(-1, 3)
        d_grid, _ = grid.query(flat, cutoff=0.004)
        near = np.nonzero(d_grid < 0.004)[0]
        hit = np.zeros(len(flat), bool)
        if near.size:
            hit[near] = bust.bust_sdf(flat[near].astype(np.float64)) < 0.0
        inside[:, sl] |= hit.reshape(S, -1)
    return inside


def resample_outside(curves: np.ndarray, keep: np.ndarray, pps: int) -> Strands:
    """Cut the curves (S, M, 3) at arc length ``keep`` (S,) (floored at 0.1 mm), resample
    each to ``pps`` equally spaced points and push the rare resampled point that dips
    into a concave spot of the bust out to 0.2 mm -> Strands."""
    S = len(curves)
    grid = ops.bust_sdf_grid()
    keep = np.maximum(keep, 1e-4)
    out = ops.resample_curves(curves, keep, pps)

    # resampled points lie on segments between outside points; fix the rare point that
    # dips into a concave spot (moves well below a millimetre)
    flat = out[:, 1:].reshape(-1, 3)
    d_grid, _ = grid.query(flat, cutoff=0.003)
    near = np.nonzero(d_grid < 0.003)[0]
    if near.size:
        bad = near[bust.bust_sdf(flat[near].astype(np.float64)) < 0.0]
        if bad.size:
            flat[bad] = bust.push_outside(flat[bad].astype(np.float64), offset=0.0002).astype(np.float32)
            out[:, 1:] = flat.reshape(S, pps - 1, 3)
    return Strands(out.reshape(-1, 3), np.arange(S + 1, dtype=np.int64) * pps)
