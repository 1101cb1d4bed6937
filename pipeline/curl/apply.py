"""The curl operator: grown strands -> strands that curl about their smooth paths.

Per clump (the groom's clump ids, :func:`pipeline.groom.structure.guides_and_clumps`):
a period ``P_c = P exp(N(0, PERIOD_JITTER))``, radius ``r_c = r exp(N(0, RADIUS_JITTER))``
and phase ``U(0, 2 pi)`` drawn from ``seed`` (clumps curl together); each strand adds a
small phase jitter. ``P`` / ``r`` / ellipticity (1 a helix, 0 a planar wave) are the
estimate of the photo region the strand's lower half falls in
(:class:`pipeline.curl.estimate.CurlEstimate`), or fixed values (a helix).

Smooth path: each strand resampled at :data:`PATH_STEP_M` and box-filtered over one curl
period of arc (:func:`kernels.curl.smooth_paths`; roots and tips stay), so waves the growth
already followed at the curl's scale are not curled twice.
Geometry (:func:`kernels.curl.curl_paths`): the path is resampled at
``min(SPACING_M, P_c / POINTS_PER_TURN)``; the first ``STRAIGHT_M`` at the root stay on
the path, the radius ramps in over ``RAMP_M`` and grows by ``GROWTH`` to the tip.
Lengths (``length``): ``"keep"`` (default) keeps each strand's arc length: the helix
covers only the first ``straight + (L - straight) / f`` of the path, ``f`` the helix
length factor (curly hair shrinks, as in the generator); ``"path"`` keeps the whole
path (arc length grows by ``f``).
No point inside the head: every point but the root is pushed ``COLLISION_OFFSET_M``
out of the bust's SDF grid (:class:`kernels.sdf_grid.SdfGridTable`), and points the
exact SDF still finds inside are moved out by :func:`pipeline.data.bust.push_outside`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np
import torch

from kernels.strands import Strands

STRAIGHT_M = 0.01
RAMP_M = 0.01
GROWTH = 0.3
SPACING_M = 0.003
#: the smooth path's point spacing (m) before the box filter
PATH_STEP_M = 0.002
POINTS_PER_TURN = 12
PERIOD_JITTER = 0.08
RADIUS_JITTER = 0.15
STRAND_PHASE_JITTER = 0.4
COLLISION_OFFSET_M = 0.001
#: points closer to the skin than this (the SDF grid's distance) are pushed and checked exactly
NEAR_SKIN_M = 0.004
#: a curl tighter than this radius (m) is not applied
MIN_RADIUS_M = 0.0005
LENGTH_MODES = ("keep", "path")


@dataclass
class CurlParams:
    """Per-strand curl: radius, period, phase (S,) float32 (metres, radians) and
    ellipticity (S,) float32 (1 a helix, 0 a planar wave; :func:`kernels.curl.curl_paths`)."""

    radius: np.ndarray
    period: np.ndarray
    phase: np.ndarray
    ellipticity: Optional[np.ndarray] = None

    def ellip(self) -> np.ndarray:
        return np.ones_like(self.radius) if self.ellipticity is None else self.ellipticity


def clump_params(group_id, radius, period, seed: int, ellipticity=1.0) -> CurlParams:
    """Per-strand curl of strands in clumps ``group_id`` (S,) with base ``radius`` /
    ``period`` / ``ellipticity`` (scalars or (S,) per strand, e.g. by region): per-clump
    jitter and phase (module docstring), deterministic for ``seed``."""
    g = np.asarray(group_id, np.int64).reshape(-1)
    S = len(g)
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 0xC0C1])
    C = int(g.max()) + 1 if S else 0
    pj = np.exp(rng.normal(0, PERIOD_JITTER, C))
    rj = np.exp(rng.normal(0, RADIUS_JITTER, C))
    ph = rng.uniform(0, 2 * np.pi, C)
    sj = rng.normal(0, STRAND_PHASE_JITTER, S)
    r = np.broadcast_to(np.asarray(radius, np.float64), (S,)) * rj[g]
    P = np.broadcast_to(np.asarray(period, np.float64), (S,)) * pj[g]
    e = np.clip(np.broadcast_to(np.asarray(ellipticity, np.float64), (S,)), 0.0, 1.0)
    return CurlParams(r.astype(np.float32), P.astype(np.float32), (ph[g] + sj).astype(np.float32),
                      e.astype(np.float32))


def _grid_distance(collider, p: np.ndarray) -> np.ndarray:
    """(N,) the SDF grid's distance of points (N, 3) (capped at :data:`NEAR_SKIN_M`), in two
    halves on two threads on CPU (a Warp CPU launch runs on its calling thread)."""
    from kernels.interop import run_threads

    t = torch.from_numpy(p)
    cuts = [0, len(p) // 2, len(p)] if collider.device.type == "cpu" and len(p) >= 4096 else [0, len(p)]
    parts = run_threads([lambda a=a, b=b: collider.query(t[a:b], cutoff=NEAR_SKIN_M)[0]
                         for a, b in zip(cuts[:-1], cuts[1:])], max_workers=2)
    return torch.cat(parts).cpu().numpy()


def _bust_push(points: np.ndarray, keep_root: np.ndarray, collider) -> np.ndarray:
    from pipeline.data.bust import bust_sdf, push_outside

    p = np.ascontiguousarray(points, np.float32).copy()
    move = ~keep_root
    idx = np.nonzero(move)[0]
    if collider is not None and move.any():
        # only points near the skin move (a Lipschitz test on the grid): push those, and
        # check them with the exact SDF
        idx = np.nonzero(move & (_grid_distance(collider, p) < NEAR_SKIN_M))[0]
        if idx.size:
            p[idx] = collider.push(torch.from_numpy(p[idx]), COLLISION_OFFSET_M).cpu().numpy()
    if idx.size:
        d = np.asarray(bust_sdf(p[idx].astype(np.float64)))
        bad = idx[d < 0]
        if bad.size:
            p[bad] = push_outside(p[bad].astype(np.float64), offset=COLLISION_OFFSET_M).astype(np.float32)
    return p


def curl_strands(strands: Strands, params: CurlParams, *, length: str = "keep", straight_m: float = STRAIGHT_M,
                 collide: bool = True, collider=None, device=None) -> Strands:
    """Strands curled by ``params`` (module docstring); roots unchanged. Strands whose
    radius is below :data:`MIN_RADIUS_M` come back as they were (same points)."""
    from kernels.curl import curl_paths, helix_length_factor

    if length not in LENGTH_MODES:
        raise ValueError(f"length must be one of {LENGTH_MODES}, got {length!r}")
    S = strands.num_strands
    for name in ("radius", "period", "phase", "ellipticity"):
        v = getattr(params, name) if name != "ellipticity" else params.ellip()
        if np.shape(v) != (S,) or not np.all(np.isfinite(v)):
            raise ValueError(f"curl {name} must be ({S},) finite values, got shape {np.shape(v)}")
    if S == 0:
        return strands
    if np.any(params.period <= 0) or np.any(params.radius < 0):
        raise ValueError("curl period must be > 0 and radius >= 0")
    L = strands.lengths().astype(np.float64)
    on = (params.radius >= MIN_RADIUS_M) & (L > straight_m) & (strands.counts >= 2)
    if not on.any():
        return strands
    r, P, ph, e = params.radius[on], params.period[on], params.phase[on], params.ellip()[on]
    sub = _smooth(strands.subset(np.nonzero(on)[0]), P)
    Ls = sub.lengths().astype(np.float64)
    # the helix length factor averaged along the strand (the radius grows by GROWTH to the tip)
    u = np.linspace(0.0, 1.0, 9)[None, :]
    f = helix_length_factor(r[:, None] * (1.0 + GROWTH * u), P[:, None], e[:, None]).mean(1)
    # "keep": the strand's own (grown) length; the helix uses at most the smooth path's length
    use = Ls if length == "path" else np.minimum(Ls, straight_m + (L[on] - straight_m) / f)
    arc_out = straight_m + (use - straight_m) * f  # about the new arc length
    step = np.minimum(SPACING_M, P / POINTS_PER_TURN)
    n_out = np.maximum(np.ceil(arc_out / step).astype(np.int64) + 1, 2)
    ref = _root_normals(sub)
    dev = torch.device(device) if device is not None else torch.device("cpu")
    pts, off = curl_paths(torch.from_numpy(sub.points).to(dev), torch.from_numpy(sub.offsets).to(dev), n_out,
                          use.astype(np.float32), r, P, ph, np.float32(straight_m), ref, ramp=RAMP_M,
                          growth=GROWTH, device=dev, ellipticity=e)
    pts, off = pts.cpu().numpy(), off.cpu().numpy()
    if collide:
        root = np.zeros(len(pts), bool)
        root[off[:-1]] = True
        if collider is None:
            from pipeline.groom.grow import bust_collider

            collider = bust_collider("cpu")
        pts = _bust_push(pts, root, collider)
    curled = Strands(pts, off)
    return _merge(strands, on, curled)


#: where some strand's longest step exceeds its mean step by this factor, the strands are
#: resampled before smoothing
UNIFORM_STEP_RATIO = 1.5


def _smooth(strands: Strands, period: np.ndarray) -> Strands:
    """The smooth paths the curl winds about: each strand box-filtered over one curl
    period of arc (:func:`kernels.curl.smooth_paths`), so waviness the growth already
    followed at the curl's scale is not curled twice. Grown strands have one step per
    strand (the growers' fixed step): the window is counted in that strand's mean steps;
    where some strand's longest step is over :data:`UNIFORM_STEP_RATIO` times its mean,
    all are first resampled at :data:`PATH_STEP_M`."""
    from kernels.curl import smooth_paths

    seg = strands.segment_lengths()
    c = strands.counts
    multi = c >= 2
    step = np.full(strands.num_strands, PATH_STEP_M)
    if seg.size and multi.any():
        seg = seg.copy()
        ends = strands.offsets[1:-1] - 1
        seg[ends[(ends >= 0) & (ends < seg.size)]] = np.nan  # the joins between strands
        seg = np.append(seg, np.nan)
        starts = strands.offsets[:-1][multi]
        hi = np.fmax.reduceat(seg, starts)
        mean = strands.lengths()[multi] / (c[multi] - 1)
        if np.all(hi <= UNIFORM_STEP_RATIO * np.maximum(mean, 1e-12)):
            step[multi] = np.maximum(mean, 1e-6)
            rs = strands
        else:
            rs = strands.resample(step=PATH_STEP_M, smooth=False)
            step[:] = PATH_STEP_M
    else:
        rs = strands
    half = np.maximum(np.round(0.5 * np.asarray(period, np.float64) / step), 0).astype(np.int32)
    return rs.with_points(smooth_paths(rs.points, rs.offsets, half).numpy())


def _root_normals(strands: Strands) -> np.ndarray:
    """(S, 3) first-normal hints: the direction from the head centre to the root."""
    from pipeline.data.bust import head_center

    v = strands.roots().astype(np.float64) - np.asarray(head_center(), np.float64)
    n = np.linalg.norm(v, axis=1, keepdims=True)
    return (v / np.maximum(n, 1e-9)).astype(np.float32)


def _merge(base: Strands, on: np.ndarray, curled: Strands) -> Strands:
    """``base`` with the strands where ``on`` replaced by ``curled`` (in order)."""
    counts = base.counts.copy()
    counts[on] = curled.counts
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    pts = np.empty((int(offsets[-1]), 3), np.float32)
    sid = np.repeat(np.arange(base.num_strands), counts)
    keep = ~on[sid]
    # unchanged strands: copy their points in order
    src_keep = ~np.repeat(on, base.counts)
    pts[keep] = base.points[src_keep]
    pts[~keep] = curled.points
    return Strands(pts, offsets)


def arc_chord_ratio(strands: Strands, min_chord_m: float = 0.0, min_length_m: float = 0.04) -> np.ndarray:
    """(K,) arc length / root-to-tip distance of strands longer than ``min_length_m``."""
    L = strands.lengths()
    if strands.num_strands == 0:
        return np.zeros(0)
    chord = np.linalg.norm(strands.tips() - strands.roots(), axis=1)
    ok = (L > min_length_m) & (chord > max(min_chord_m, 1e-6))
    return L[ok] / chord[ok]


def curvature_histogram(strands: Strands, step_m: float = 0.002, bins=None) -> np.ndarray:
    """Normalised histogram of the discrete curvature (1/m) of the strands resampled at
    ``step_m``; ``bins`` default: 0 to 600 1/m in 30 bins (radius 1.7 mm and up)."""
    bins = np.linspace(0.0, 600.0, 31) if bins is None else np.asarray(bins)
    rs = strands.resample(step=step_m, smooth=False)
    p = rs.points.astype(np.float64)
    o = rs.offsets
    idx = np.arange(1, len(p) - 1)
    sid = rs.strand_ids()
    ok = (sid[idx - 1] == sid[idx]) & (sid[idx + 1] == sid[idx])
    idx = idx[ok]
    a, b = p[idx] - p[idx - 1], p[idx + 1] - p[idx]
    la, lb = np.linalg.norm(a, axis=1), np.linalg.norm(b, axis=1)
    good = (la > 1e-9) & (lb > 1e-9)
    cosang = np.clip((a[good] * b[good]).sum(1) / (la[good] * lb[good]), -1, 1)
    k = np.arccos(cosang) / (0.5 * (la[good] + lb[good]))
    h, _ = np.histogram(np.clip(k, bins[0], bins[-1] - 1e-9), bins=bins)
    del o
    return h / max(h.sum(), 1)


def histogram_distance(h1, h2) -> float:
    """Earth mover's distance between two normalised histograms of the same bins, in bins."""
    return float(np.abs(np.cumsum(np.asarray(h1) - np.asarray(h2))).sum())
