"""Tied-up hairstyles of the procedural generator: ``ponytail``, ``bun`` and ``braids``.

:func:`generate_tied` is what :func:`pipeline.data.synth.generate_from_params` runs for
the styles of :data:`TIED_STYLES`; same output contract (world metres, root first,
equal spacing, inside the grid, outside the bust). Method, vectorised over strands:

1. Ties: one point (two, behind the ears, for twin braids) where the direction of
   elevation ``tie_elevation`` and azimuth ``tie_azimuth`` from the head centre meets
   the cranium, lifted off the skin by the bundle radius ``tie_radius`` + 3 mm. Every
   strand goes to the tie of its side of the head.
2. Bundle centreline from the tie: ``ponytail`` and ``braids`` leave the tie outward and
   fall under gravity (follow-the-leader with the synth curvature law, held straight over
   the first 3 cm by the elastic, pushed the bundle radius out of the bust); ``bun``
   coils in a flat spiral about the scalp normal at the tie (outer radius ``bun_radius``,
   each turn smaller and higher: a dome). Parallel-transport frames ``(T, N, B)`` along it.
3. Scalp part: from the root to the strand's point of the tie's cross-section disk
   (radius ``tie_radius * sqrt(u)``, angle = the root's own angle about the tie, so
   strands keep their order), along the head: directions from the head centre
   interpolated on the sphere (over the crown when root and tie are far apart), each
   point put on the skin (SDF ray march) plus a 2-5 mm layer rising to the tie; combed flat.
4. The free part: every strand keeps its disk offset in the centreline's frame;
   ponytail: the offset grows by ``tail_spread`` toward the tips; bun: as it is;
   braids: the centre of one of three bundles (a third of the strands, contiguous in
   their angle about the tie) on the
   three-strand figure eight ``w (sin phi N + 0.5 sin 2phi B)``,
   ``phi = 2 pi t / braid_period + 2 pi k / 3`` (no two bundle centres come closer than
   ``0.87 w``; bundle radius ``0.4 w``), plus the strand's offset inside its bundle;
   after the braid (``braid_end_cm`` before the tips) the bundles merge and fan out.
5. Waves and frizz on the loose hair, the shared final collision, cut (own length past
   the tie + scalp part, bust, grid box), equal-spacing resample
   (:mod:`pipeline.data.synth_bust`).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Tuple

import numpy as np

from kernels.strands import Strands
from pipeline.data import bust
from pipeline.data import synth_ops as ops
from pipeline.data.synth_bust import (
    final_collision,
    geometry,
    inside_bust,
    resample_outside,
    scalp_roots,
    smooth_noise,
    unit,
)

#: the tied-up families of :data:`pipeline.data.synth.STYLES`, gathered at a tie point
TIED_STYLES = ("ponytail", "bun", "braids")

_SCALP_POINTS = 40  # points of the scalp part (root to tie)
_STEP = 0.002  # arc step of the free part's centreline (m) ...
_MAX_STEPS = 200  # ... longer free parts get fewer, longer steps (memory at 10k strands)
_HOLD = 0.03  # the elastic holds the tail straight over this length (m)
_GATHER = 0.015  # braids: length over which the disk offsets turn into the three bundles (m)
_BUNDLE_RADIUS = 0.4  # braids: bundle radius / braid half-width (centres stay >= 0.87 w apart)


def _rotate_toward(d: np.ndarray, target: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Unit directions ``d`` (K, 3) turned by ``angle`` (K,) toward unit ``target`` (3,)
    (at most onto it)."""
    cos_t = np.clip(d @ target, -1.0, 1.0)
    a = np.minimum(angle, np.arccos(cos_t))
    gp = target[None, :] - cos_t[:, None] * d
    gn = np.linalg.norm(gp, axis=1, keepdims=True)
    gp = np.where(gn > 1e-9, gp / np.maximum(gn, 1e-12), 0.0)
    return unit(np.cos(a)[:, None] * d + np.sin(a)[:, None] * gp)


def tie_points(prm) -> Tuple[np.ndarray, np.ndarray]:
    """The ties of a tied-up style: ``(centre (K, 3), scalp normal (K, 3))`` float64,
    world metres; K = 2 for twin braids (left then right), else 1."""
    c = bust.head_center()
    radii = np.asarray(bust.CRANIUM_RADII, np.float64)
    el = float(prm.tie_elevation)
    if prm.style == "braids" and int(prm.n_braids) == 2:
        azs = [-abs(float(prm.tie_azimuth)), abs(float(prm.tie_azimuth))]
    else:
        azs = [float(prm.tie_azimuth)]
    grid = ops.bust_sdf_grid()
    centres, normals = [], []
    for az in azs:
        u = np.array([np.sin(az) * np.cos(el), np.sin(el), -np.cos(az) * np.cos(el)])
        p = c + u / np.sqrt(np.sum((u / radii) ** 2))  # on the cranium ellipsoid
        lift = float(prm.tie_radius) + 0.003
        t = grid.push(p[None], lift)[0].astype(np.float64)
        _, g = grid.query(t[None])
        n = unit(g[0].astype(np.float64)) if np.linalg.norm(g[0]) > 1e-6 else unit(t - c)
        centres.append(t)
        normals.append(n)
    return np.array(centres), np.array(normals)


def _fall(start: np.ndarray, d0: np.ndarray, length: float, prm, offset: float) -> np.ndarray:
    """Centrelines (K, n+1, 3) from ``start`` (K, 3) along ``d0`` (K, 3), ``_STEP`` apart
    (at most ``_MAX_STEPS`` steps),
    bending toward gravity with the synth law ``gravity * (remaining / stiffness)^2``
    (none while the elastic holds it), kept ``offset`` (m) out of the bust."""
    grid = ops.bust_sdf_grid()
    n = int(np.clip(np.ceil(length / _STEP), 2, _MAX_STEPS))
    seg = length / n
    down = np.array([0.0, -1.0, 0.0])
    x, d = start.astype(np.float64).copy(), unit(d0.astype(np.float64))
    out = np.empty((len(x), n + 1, 3))
    out[:, 0] = x
    for k in range(n):
        s = k * seg
        kappa = min(prm.gravity * (max(length - s, 0.0) / prm.stiffness) ** 2, 400.0)
        kappa *= ops.smoothstep(np.asarray((s - 0.5 * _HOLD) / _HOLD))
        d = _rotate_toward(d, down, np.full(len(x), kappa * seg))
        xn = x + seg * d
        for _ in range(2):
            xn = grid.push(xn, offset).astype(np.float64)
            xn = x + seg * unit(xn - x)
        d = unit(xn - x)
        x = xn
        out[:, k + 1] = x
    return out


def _coil(centre: np.ndarray, normal: np.ndarray, prm, length: float) -> np.ndarray:
    """Bun centreline (n+1, 3): from the tie ``centre`` out to the coil, then around the
    scalp ``normal`` in turns that shrink and rise (a dome), ``length`` (m) of arc."""
    a1 = unit(np.cross(normal, [0.0, 1.0, 0.0]) if abs(normal[1]) < 0.9 else np.cross(normal, [1.0, 0.0, 0.0]))
    a2 = np.cross(normal, a1)
    r_out = max(float(prm.bun_radius) - float(prm.tie_radius), 0.5 * float(prm.bun_radius))
    rope = float(prm.tie_radius)
    phi = np.linspace(0.0, 16 * np.pi, 8001)
    turns = phi / (2 * np.pi)
    rho = r_out * ops.smoothstep(phi / (0.5 * np.pi)) * np.maximum(1.0 - 0.22 * turns, 0.25)
    h = rope * (0.3 + 0.9 * turns)
    ring = np.cos(phi)[:, None] * a1 + np.sin(phi)[:, None] * a2
    pts = centre[None] + h[:, None] * normal[None] + rho[:, None] * ring
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    n = int(np.clip(np.ceil(length / _STEP), 2, _MAX_STEPS))
    s = np.linspace(0.0, min(length, arc[-1]), n + 1)
    return np.stack([np.interp(s, arc, pts[:, k]) for k in range(3)], axis=1)


def _surface_radius(c: np.ndarray, dirs: np.ndarray, r0: np.ndarray) -> np.ndarray:
    """Distance (N,) from ``c`` along unit ``dirs`` (N, 3) to the bust's skin, marched from
    ``r0`` (N,) with the SDF grid (the head is near-spherical about ``c``)."""
    grid = ops.bust_sdf_grid()
    r = r0.astype(np.float64).copy()
    for _ in range(6):
        d, _ = grid.query(c[None] + r[:, None] * dirs)
        r = r - d.astype(np.float64)
    return r


def _scalp_paths(roots: np.ndarray, ends: np.ndarray, layer: np.ndarray) -> np.ndarray:
    """Combed scalp parts (S, _SCALP_POINTS, 3): root -> ``ends`` (S, 3) along the head,
    ``layer`` (S,) metres off the skin, rising smoothly to the end point's height."""
    c = bust.head_center()
    S, M = len(roots), _SCALP_POINTS
    s = np.linspace(0.0, 1.0, M)[None, :, None]
    u0, u1 = unit(roots - c), unit(ends - c)
    # directions: a quadratic Bezier on the sphere, control u0 + u1 + lam * up; far-apart
    # root and tie (front hairline -> nape: nearly opposite, the great circle is not
    # defined) go over the crown, never down past the face
    omega = np.arccos(np.clip(np.sum(u0 * u1, axis=1), -1.0, 1.0))
    lam = 1.5 * ops.smoothstep((omega - 1.2) / 0.8)[:, None, None]
    ctrl = u0[:, None] + u1[:, None] + lam * np.array([0.0, 1.0, 0.0])
    dirs = unit((1.0 - s) ** 2 * u0[:, None] + 2.0 * s * (1.0 - s) * ctrl + s ** 2 * u1[:, None])  # (S, M, 3)
    r_lin = (1.0 - s[..., 0]) * np.linalg.norm(roots - c, axis=1)[:, None] \
        + s[..., 0] * np.linalg.norm(ends - c, axis=1)[:, None]
    r_skin = _surface_radius(c, dirs.reshape(-1, 3), r_lin.reshape(-1)).reshape(S, M)
    h_end = np.linalg.norm(ends - c, axis=1) - r_skin[:, -1]  # the end point's height off the skin
    ramp_in = ops.smoothstep(s[..., 0] * (M - 1) / 3.0)  # 0 at the root
    rise = ops.smoothstep((s[..., 0] - 0.6) / 0.4)
    h = layer[:, None] * ramp_in * (1.0 - rise) + h_end[:, None] * rise
    pts = c + (r_skin + h)[..., None] * dirs
    pts[:, 0] = roots
    # spread the small mismatch at the end (SDF height vs radial height) over the path
    pts += (ends - pts[:, -1])[:, None, :] * s ** 2
    return pts


def _smooth_noise_1d(arc: np.ndarray, rng: np.random.Generator, terms: int = 3) -> np.ndarray:
    """Smooth random 3-D offsets (S, M, 3) of unit-ish amplitude along the arc (S, M)."""
    S = len(arc)
    arc = np.asarray(arc, np.float32)
    noise = np.zeros(arc.shape + (3,), np.float32)
    for _ in range(terms):
        freq = (2 * np.pi * rng.uniform(1 / 0.08, 1 / 0.02, S)).astype(np.float32)[:, None]
        ph = rng.uniform(0, 2 * np.pi, S).astype(np.float32)[:, None]
        vec = (rng.normal(size=(S, 3)) / np.sqrt(3.0)).astype(np.float32)
        wave = np.sin(freq * arc + ph)
        for c in range(3):
            noise[..., c] += wave * vec[:, c:c + 1]
    return noise


def _thirds(ang: np.ndarray, group: np.ndarray) -> np.ndarray:
    """Bundle 0, 1, 2 (S,) of every strand: the thirds of its group's strands in the
    order of their angles ``ang`` (S,) about the tie, starting after the widest empty
    gap of angles, so each bundle is one contiguous section of the scalp."""
    out = np.zeros(len(ang), np.int64)
    for g in np.unique(group):
        idx = np.nonzero(group == g)[0]
        a = np.mod(ang[idx], 2 * np.pi)
        order = np.argsort(a, kind="stable")
        gaps = np.diff(np.concatenate([a[order], a[order[:1]] + 2 * np.pi]))
        order = np.roll(order, -(int(np.argmax(gaps)) + 1))
        out[idx[order]] = np.minimum(3 * np.arange(len(idx)) // max(len(idx), 1), 2)
    return out


def generate_tied(prm, seed: int, n_strands: int, pps: int) -> Strands:
    """Strands (``n_strands`` x ``pps``) of the tied-up style ``prm`` (a
    ``synth.StyleParams`` with ``style`` in :data:`TIED_STYLES`); ``seed`` drives every
    random choice. Called by ``synth.generate_from_params`` (which checks the sizes).
    The steps of the module docstring, in the order they draw from the one generator."""
    if prm.style not in TIED_STYLES:
        raise ValueError(f"generate_tied: {prm.style!r} is not one of {TIED_STYLES}")
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 0x71E])
    geo = geometry()
    roots, _ = scalp_roots(n_strands)
    S = len(roots)
    dirs = unit(roots - geo.center)

    # 1. ties, and the tie of every strand (twin braids: by side)
    ties, tie_n = tie_points(prm)
    tie_of = np.zeros(S, np.int64) if len(ties) == 1 else (roots[:, 0] >= geo.cx).astype(np.int64)

    # lengths past the tie (m): smooth spatial variation, per-strand jitter
    t = np.clip(0.5 + 0.5 * prm.length_noise * smooth_noise(dirs, rng), 0.0, 1.0)
    tail = 0.01 * (prm.length_min_cm + (prm.length_max_cm - prm.length_min_cm) * t)
    tail *= 1.0 - prm.length_jitter * rng.random(S)

    line = _centrelines(prm, ties, tie_n, float(tail.max()))  # 2.
    ang, disk, scalp = _scalp_part(prm, roots, ties[tie_of], line.points[tie_of, 0], line, tie_of, rng)  # 3.
    # 4. the free part; (S, M2, ...) arrays in float32: ~40% less memory at 10k strands of long hair
    arc = line.arc[tie_of].astype(np.float32)  # (S, M2) arc along the strand's centreline
    off, t_end = _free_offsets(prm, arc, disk, ang, tie_of, tail, rng)
    Nc, Bc = line.N[tie_of], line.B[tie_of]
    free = line.points.astype(np.float32)[tie_of] + off[..., :1] * Nc + off[..., 1:] * Bc
    free = _loose_hair(prm, free, arc, t_end, float(tail.max()), Nc, Bc, rng)  # 5.

    curves = np.concatenate([scalp, free[:, 1:]], axis=1).astype(np.float32)
    face_side = np.where(roots[:, 0] >= geo.cx, 1.0, -1.0)
    curves = final_collision(curves, face_side, geo)
    inside = inside_bust(curves)
    arc = ops.arc_lengths(curves)
    keep = np.minimum(arc[:, _SCALP_POINTS - 1] + tail, arc[:, -1])
    keep = np.minimum(keep, ops.first_crossing_arc(curves, arc, inside))
    keep = np.minimum(keep, ops.first_crossing_arc(curves, arc, ops.outside_box(curves, geo.lo, geo.hi)))
    return resample_outside(curves, keep, pps)


@dataclass(frozen=True)
class _Centrelines:
    """The bundles' centrelines from their ties, ``points (K, M2, 3)``, with parallel-
    transport frames ``N``, ``B`` (K, M2, 3) float32 and arc lengths ``arc`` (K, M2)."""

    points: np.ndarray
    N: np.ndarray
    B: np.ndarray
    arc: np.ndarray


def _centrelines(prm, ties: np.ndarray, tie_n: np.ndarray, length: float) -> _Centrelines:
    """Step 2: the free part's centreline of every tie: a coil (bun) or a fall under gravity
    (ponytail, braids), ``length`` (m) long, and its frames."""
    rope = float(prm.tie_radius)
    if prm.style == "bun":
        cl = np.stack([_coil(ties[k], tie_n[k], prm, length) for k in range(len(ties))])
    else:
        down = np.array([0.0, -1.0, 0.0])
        g_t = unit(down - (tie_n @ down)[:, None] * tie_n)
        beta = 0.7 if prm.style == "ponytail" else 1.2  # initial angle from the scalp normal
        d0 = unit(np.cos(beta) * tie_n + np.sin(beta) * g_t)
        radius = rope if prm.style == "ponytail" else float(prm.braid_width) * (1.0 + _BUNDLE_RADIUS)
        cl = _fall(ties, d0, length, prm, offset=radius + 0.004)
    # seed N with the sideways direction: the braid's figure eight lies across the back
    side = unit(np.cross(cl[:, 1] - cl[:, 0], tie_n))
    _, Nc, Bc = ops.transport_frames(cl.astype(np.float32), side.astype(np.float32))  # float32
    return _Centrelines(cl, Nc, Bc, ops.arc_lengths(cl))


def _scalp_part(prm, roots: np.ndarray, tie: np.ndarray, start: np.ndarray, line: _Centrelines,
                tie_of: np.ndarray, rng: np.random.Generator):
    """Step 3: every strand's place in its tie's disk (its root's angle about its tie point
    ``tie`` (S, 3)) and its path over the scalp to that place about the centreline's start
    ``start`` (S, 3) -> ``(angle (S,), disk offset (S, 2) on (N, B), scalp curves
    (S, _SCALP_POINTS, 3))``."""
    S = len(roots)
    rope = float(prm.tie_radius)
    N0, B0 = line.N[tie_of, 0], line.B[tie_of, 0]
    rel = roots - tie
    ang = np.arctan2(np.sum(rel * B0, axis=1), np.sum(rel * N0, axis=1))
    rho = rope * np.sqrt(rng.uniform(0.02, 1.0, S))
    disk = rho[:, None] * np.cos(ang)[:, None]  # coefficients on (N, B)
    disk = np.concatenate([disk, (rho * np.sin(ang))[:, None]], axis=1)  # (S, 2)
    ends = start + disk[:, :1] * N0 + disk[:, 1:] * B0
    layer = 0.002 + 0.003 * rng.random(S)
    return ang, disk, _scalp_paths(roots, ends, layer)


def _free_offsets(prm, arc: np.ndarray, disk: np.ndarray, ang: np.ndarray, tie_of: np.ndarray,
                  tail: np.ndarray, rng: np.random.Generator):
    """Step 4: every strand's offset (S, M2, 2) from the centreline in its (N, B) frame
    along the centreline's arc ``arc`` (S, M2): the disk offset, spread toward the tips
    (ponytail) or on one of the three braided bundles -> ``(offsets, t_end)`` (``t_end``:
    the arc where the braid ends, None for other styles)."""
    S, M2 = arc.shape
    off = np.repeat(disk[:, None, :].astype(np.float32), M2, axis=1)
    t_end = None
    if prm.style == "ponytail":
        off = off * (1.0 + prm.tail_spread * (arc / max(float(tail.max()), 1e-6)) ** 1.5)[..., None]
    elif prm.style == "braids":
        w = float(prm.braid_width)
        bundle_of = _thirds(ang, tie_of)
        inner = _BUNDLE_RADIUS * w * np.sqrt(rng.uniform(0.0, 1.0, S))
        a_in = rng.uniform(0.0, 2 * np.pi, S)
        in_off = np.stack([inner * np.cos(a_in), inner * np.sin(a_in)], axis=1).astype(np.float32)  # (S, 2)
        # the braid ends where the median strand has braid_end_cm left (strands weave,
        # so they are longer than the braid: factor from the figure eight's speed)
        om = 2 * np.pi / float(prm.braid_period)
        ph = np.linspace(0.0, 2 * np.pi, 721)
        weave = float(np.mean(np.sqrt(1.0 + (om * w) ** 2 * (np.cos(ph) ** 2 + np.cos(2 * ph) ** 2))))
        t_end = max((np.median(tail) - 0.01 * prm.braid_end_cm) / weave, 2 * _GATHER)
        amp = w * ops.smoothstep(arc / _GATHER) * (1.0 - ops.smoothstep((arc - t_end) / 0.01))
        phi = om * arc + (2 * np.pi * bundle_of / 3.0).astype(np.float32)[:, None]
        bundle = np.stack([np.sin(phi), 0.5 * np.sin(2 * phi)], axis=-1) * amp[..., None]
        g = ops.smoothstep(arc / _GATHER)[..., None]
        fan = 1.0 + 1.5 * np.clip((arc - t_end) / max(0.01 * prm.braid_end_cm, 0.01), 0.0, 1.0)
        off = (1.0 - g) * off + g * (bundle + in_off[:, None, :] * fan[..., None])
        # tied at the end of the braid: strands of a bundle meet the braid's centre
        knot = np.exp(-((arc - t_end) / 0.006) ** 2)[..., None]
        off = off * (1.0 - 0.6 * knot)
    return off, t_end


def _loose_hair(prm, free: np.ndarray, arc: np.ndarray, t_end, length: float, Nc: np.ndarray, Bc: np.ndarray,
                rng: np.random.Generator) -> np.ndarray:
    """Step 5: waves and frizz on the loose hair (past the elastic, or past the braid)."""
    S = len(free)
    loose = np.ones_like(arc)
    if prm.style == "ponytail":
        loose = ops.smoothstep((arc - _HOLD) / 0.05)
    elif prm.style == "braids":
        loose = ops.smoothstep((arc - t_end) / 0.02)
    if prm.wave_amplitude > 0:
        per = (prm.wave_period * np.exp(rng.normal(0, 0.1, S))).astype(np.float32)[:, None]
        wph = rng.uniform(0, 2 * np.pi, S).astype(np.float32)[:, None]
        wa = rng.uniform(0, 2 * np.pi, S).astype(np.float32)[:, None]
        lat = np.cos(wa)[..., None] * Nc + np.sin(wa)[..., None] * Bc
        free = free + (prm.wave_amplitude * loose * np.sin(2 * np.pi * arc / per + wph))[..., None] * lat
    amp = np.full(S, prm.frizz, np.float32)
    fly = rng.random(S) < prm.flyaway_fraction
    amp[fly] = amp[fly] * 4.0 + 0.003
    return free + (amp[:, None] * loose * np.clip(arc / max(length, 1e-6), 0, 1))[..., None] * _smooth_noise_1d(arc, rng)

