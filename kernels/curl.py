"""Strand-level curl and braid geometry about smooth paths (Warp; one thread per strand).

Strands are CSR (``points (P, 3) float32`` world metres, ``offsets (S+1,) int64``, root
first). Both operators walk each input path by arc length and write ``n_out[s]`` points
at equal arc spacing along the part ``[0, use[s]]`` of the path (metres, clamped to its
length) into a new CSR with offsets ``out_offsets`` (host-computed from ``n_out``).

- :func:`curl_paths` (a helix about the path): at path arc ``t`` with unit tangent ``T``
  (blended linearly along each segment between its vertices' tangents, the means of the
  adjacent segments' directions, so the frame turns without jumps) and a
  parallel-transported normal ``N`` (seeded by ``ref[s]`` projected off the first
  tangent, ``T x +x`` where that vanishes), ``B = T x N``,

      x(t) = p(t) + r(t) (cos phi N + e sin phi B),
      r(t) = radius[s] * smoothstep((t - straight[s]) / ramp) * (1 + growth * t / L_use),
      phi  = 2 pi (t - straight[s]) / period[s] + phase[s],

  so the first ``straight[s]`` metres stay on the path (the root stays where it is);
  ``e = ellipticity[s]``: 1 a helix (curls), 0 a planar wave (waves).
- :func:`smooth_paths`: a moving average along each polyline (window shrinking to the
  ends), the smooth path the curl is wound about.
- :func:`braid_paths` (three-strand braids, the generator's braid geometry of
  ``pipeline.data.synth_tied``): every strand follows the padded centreline
  ``centre[b]`` (``(Bn, M, 3)``, ``centre_count[b]`` valid points) of its braid
  ``b = braid[s]`` at the same arc fraction as its own path, offset by the three-strand
  figure eight of bundle ``k = bundle[s]``

      o(t) = w (sin phi N_c + 0.5 sin 2 phi B_c) + inner[s, 0] N_c + inner[s, 1] B_c,
      phi  = 2 pi t_c / period + 2 pi k / 3,

  (``t_c`` arc along the centreline, ``N_c, B_c`` its transported frame seeded by
  ``centre_ref[b]``) and blended in from its own path over ``[gather0[s], gather0[s] +
  gather_len]`` of its arc: ``x = (1 - g) p + g (c + o)``, ``g = smoothstep``.

On CPU the strands are split in two launches, one per core. Collisions are not done here: callers push the result out of the bust
(:class:`kernels.sdf_grid.SdfGridTable`).
"""
from __future__ import annotations

import numpy as np
import torch
import warp as wp

from .interop import as_tensor, run_threads, to_warp, warp_device

wp.set_module_options({"enable_backward": False})

_TWO_PI = wp.constant(6.283185307179586)


@wp.func
def _smoothstep(x: float):
    y = wp.clamp(x, 0.0, 1.0)
    return y * y * (3.0 - 2.0 * y)


@wp.func
def _seed_normal(t0: wp.vec3, r: wp.vec3):
    n = r - wp.dot(r, t0) * t0
    if wp.length(n) < 1.0e-4:
        n = wp.cross(t0, wp.vec3(1.0, 0.0, 0.0))
    if wp.length(n) < 1.0e-6:
        n = wp.cross(t0, wp.vec3(0.0, 1.0, 0.0))
    return n / wp.max(wp.length(n), 1.0e-12)


@wp.func
def _tangent(points: wp.array(dtype=wp.vec3), a: int, b: int, k: int):
    """Unit tangent of segment k of the polyline points[a:b] (the next non-degenerate one)."""
    d = points[a + k + 1] - points[a + k]
    j = k
    while wp.length(d) < 1.0e-9 and j < b - a - 2:
        j += 1
        d = points[a + j + 1] - points[a + j]
    if wp.length(d) < 1.0e-9:
        d = wp.vec3(0.0, -1.0, 0.0)
    return d / wp.length(d)


@wp.func
def _vertex_tangent(points: wp.array(dtype=wp.vec3), a: int, b: int, i: int):
    """Unit tangent at vertex i of points[a:b]: the mean of its two segments' tangents (the
    end segments' at the ends)."""
    if i <= 0:
        return _tangent(points, a, b, 0)
    if i >= b - a - 1:
        return _tangent(points, a, b, b - a - 2)
    t1 = _tangent(points, a, b, i)
    v = _tangent(points, a, b, i - 1) + t1
    if wp.length(v) < 1.0e-6:
        return t1
    return v / wp.length(v)


@wp.kernel
def _curl_kernel(points: wp.array(dtype=wp.vec3), offsets: wp.array(dtype=wp.int64),
                 out_offsets: wp.array(dtype=wp.int64), use: wp.array(dtype=float),
                 radius: wp.array(dtype=float), period: wp.array(dtype=float), phase: wp.array(dtype=float),
                 straight: wp.array(dtype=float), ellip: wp.array(dtype=float), ref: wp.array(dtype=wp.vec3),
                 ramp: float, growth: float, first: int, out: wp.array(dtype=wp.vec3)):
    s = wp.tid() + first
    a = int(offsets[s])
    b = int(offsets[s + 1])
    oa = int(out_offsets[s])
    n = int(out_offsets[s + 1]) - oa
    if n <= 0:
        return
    if b - a < 2:
        for j in range(n):
            out[oa + j] = points[a]
        return
    total = float(0.0)
    for k in range(b - a - 1):
        total += wp.length(points[a + k + 1] - points[a + k])
    L = wp.clamp(use[s], 0.0, total)
    k = int(0)
    a0 = float(0.0)
    a1 = wp.length(points[a + 1] - points[a])
    tang = _tangent(points, a, b, 0)
    nrm = _seed_normal(tang, ref[s])
    for j in range(n):
        t = L * float(j) / float(wp.max(n - 1, 1))
        while k < b - a - 2 and a1 <= t:
            k += 1
            a0 = a1
            a1 = a0 + wp.length(points[a + k + 1] - points[a + k])
        f = float(0.0)
        if a1 > a0:
            f = wp.clamp((t - a0) / (a1 - a0), 0.0, 1.0)
        p = points[a + k] + f * (points[a + k + 1] - points[a + k])
        # the tangent blended between the segment's two vertex tangents: the frame turns
        # smoothly at the path's vertices (a jump there would kink the helix by r times it)
        tn = (1.0 - f) * _vertex_tangent(points, a, b, k) + f * _vertex_tangent(points, a, b, k + 1)
        if wp.length(tn) < 1.0e-6:
            tn = _tangent(points, a, b, k)
        tn = tn / wp.length(tn)
        nrm = nrm - wp.dot(nrm, tn) * tn
        if wp.length(nrm) < 1.0e-6:
            nrm = _seed_normal(tn, ref[s])
        nrm = nrm / wp.length(nrm)
        bin = wp.cross(tn, nrm)
        u = t - straight[s]
        r = radius[s] * _smoothstep(u / wp.max(ramp, 1.0e-6)) * (1.0 + growth * t / wp.max(L, 1.0e-9))
        phi = _TWO_PI * u / wp.max(period[s], 1.0e-6) + phase[s]
        out[oa + j] = p + r * (wp.cos(phi) * nrm + ellip[s] * wp.sin(phi) * bin)


@wp.kernel
def _braid_kernel(points: wp.array(dtype=wp.vec3), offsets: wp.array(dtype=wp.int64),
                  out_offsets: wp.array(dtype=wp.int64), use: wp.array(dtype=float),
                  centre: wp.array2d(dtype=wp.vec3), centre_count: wp.array(dtype=wp.int32),
                  centre_ref: wp.array(dtype=wp.vec3), braid: wp.array(dtype=wp.int32),
                  bundle: wp.array(dtype=wp.int32), inner: wp.array(dtype=wp.vec2),
                  gather0: wp.array(dtype=float), gather_len: float, width: float, period: float,
                  first: int, out: wp.array(dtype=wp.vec3)):
    s = wp.tid() + first
    a = int(offsets[s])
    b = int(offsets[s + 1])
    oa = int(out_offsets[s])
    n = int(out_offsets[s + 1]) - oa
    if n <= 0:
        return
    if b - a < 2:
        for j in range(n):
            out[oa + j] = points[a]
        return
    c = braid[s]
    m = int(centre_count[c])
    ctot = float(0.0)
    for q in range(m - 1):
        ctot += wp.length(centre[c, q + 1] - centre[c, q])
    total = float(0.0)
    for q in range(b - a - 1):
        total += wp.length(points[a + q + 1] - points[a + q])
    L = wp.clamp(use[s], 0.0, total)
    # own path walk
    k = int(0)
    a0 = float(0.0)
    a1 = wp.length(points[a + 1] - points[a])
    # centreline walk (frames transported along it)
    kc = int(0)
    c0 = float(0.0)
    c1 = wp.length(centre[c, 1] - centre[c, 0])
    dc = centre[c, 1] - centre[c, 0]
    tc = dc / wp.max(wp.length(dc), 1.0e-12)
    nc = _seed_normal(tc, centre_ref[c])
    ph_k = _TWO_PI * float(bundle[s]) / 3.0
    for j in range(n):
        t = L * float(j) / float(wp.max(n - 1, 1))
        while k < b - a - 2 and a1 <= t:
            k += 1
            a0 = a1
            a1 = a0 + wp.length(points[a + k + 1] - points[a + k])
        f = float(0.0)
        if a1 > a0:
            f = wp.clamp((t - a0) / (a1 - a0), 0.0, 1.0)
        p = points[a + k] + f * (points[a + k + 1] - points[a + k])
        g = _smoothstep((t - gather0[s]) / wp.max(gather_len, 1.0e-6))
        x = p
        if g > 0.0 and m >= 2:
            t_c = ctot * t / wp.max(total, 1.0e-9)
            while kc < m - 2 and c1 <= t_c:
                kc += 1
                c0 = c1
                c1 = c0 + wp.length(centre[c, kc + 1] - centre[c, kc])
                dc = centre[c, kc + 1] - centre[c, kc]
                tn = dc / wp.max(wp.length(dc), 1.0e-12)
                nc = nc - wp.dot(nc, tn) * tn
                if wp.length(nc) < 1.0e-6:
                    nc = _seed_normal(tn, centre_ref[c])
                nc = nc / wp.length(nc)
                tc = tn
            fc = float(0.0)
            if c1 > c0:
                fc = wp.clamp((t_c - c0) / (c1 - c0), 0.0, 1.0)
            cp = centre[c, kc] + fc * (centre[c, kc + 1] - centre[c, kc])
            bc = wp.cross(tc, nc)
            phi = _TWO_PI * t_c / wp.max(period, 1.0e-6) + ph_k
            o = width * (wp.sin(phi) * nc + 0.5 * wp.sin(2.0 * phi) * bc) + inner[s][0] * nc + inner[s][1] * bc
            x = (1.0 - g) * p + g * (cp + o)
        out[oa + j] = x


@wp.kernel
def _smooth_kernel(points: wp.array(dtype=wp.vec3), offsets: wp.array(dtype=wp.int64), half: wp.array(dtype=wp.int32),
                   first: int, out: wp.array(dtype=wp.vec3)):
    s = wp.tid() + first
    a = int(offsets[s])
    b = int(offsets[s + 1])
    n = b - a
    for j in range(n):
        k = wp.min(wp.min(int(half[s]), j), n - 1 - j)
        acc = wp.vec3(0.0, 0.0, 0.0)
        for q in range(j - k, j + k + 1):
            acc = acc + points[a + q]
        out[a + j] = acc / float(2 * k + 1)


def _launch(kernel, S: int, inputs, out, dev) -> None:
    """One launch per half of the strands on CPU (both cores, :func:`run_threads`), one on
    CUDA; the kernels take the first strand index as their last input."""
    wdev = warp_device(dev)
    w_out = to_warp(out, wp.vec3)
    cuts = [0, S // 2, S] if dev.type == "cpu" and S >= 256 else [0, S]
    jobs = [lambda a=a, b=b: wp.launch(kernel, dim=b - a, inputs=inputs + [a], outputs=[w_out], device=wdev)
            for a, b in zip(cuts[:-1], cuts[1:])]
    run_threads(jobs, max_workers=2)


def _csr(points, offsets, dev):
    p = as_tensor(points, device=dev, dtype=torch.float32).reshape(-1, 3).contiguous()
    o = as_tensor(offsets, device=dev, dtype=torch.int64).reshape(-1).contiguous()
    if o.numel() < 1 or int(o[0]) != 0 or int(o[-1]) != p.shape[0] or bool((o[1:] < o[:-1]).any()):
        raise ValueError("offsets must start at 0, be non-decreasing and end at the number of points")
    return p, o


def _per_strand(x, S, dev, name, dtype=torch.float32):
    t = as_tensor(x, device=dev, dtype=dtype)
    if t.ndim == 0 or t.numel() == 1:
        t = t.reshape(1).expand(S)
    t = t.reshape(-1).contiguous()
    if t.numel() != S:
        raise ValueError(f"{name} must be a scalar or ({S},), got {t.numel()} values")
    return t


def _out_offsets(n_out, S, dev):
    n = as_tensor(n_out, device=dev, dtype=torch.int64).reshape(-1)
    if n.numel() != S or bool((n < 0).any()):
        raise ValueError(f"n_out must be ({S},) non-negative point counts")
    o = torch.zeros(S + 1, dtype=torch.int64, device=dev)
    o[1:] = torch.cumsum(n, 0)
    return o


def curl_paths(points, offsets, n_out, use, radius, period, phase, straight, ref, ramp: float = 0.01,
               growth: float = 0.0, device=None, ellipticity=1.0):
    """Helix about every path (formula in the module docstring) ->
    ``(points (sum n_out, 3) float32, offsets (S+1,) int64)`` tensors on ``device``
    (default: the points'). ``n_out`` (S,) output points per strand, ``use`` (S,) metres
    of path to cover, ``radius``/``period``/``phase``/``straight`` scalars or (S,)
    (metres, radians), ``ref`` (S, 3) first-normal hints, ``ramp`` metres over which the
    radius grows in after ``straight``, ``growth`` relative radius growth to the tip,
    ``ellipticity`` scalar or (S,) in [0, 1] the ``B`` term's weight (1 a helix, 0 a
    planar wave ``r cos phi N``)."""
    dev = torch.device(device) if device is not None else (
        points.device if isinstance(points, torch.Tensor) else torch.device("cpu"))
    p, o = _csr(points, offsets, dev)
    S = o.numel() - 1
    oo = _out_offsets(n_out, S, dev)
    args = [_per_strand(v, S, dev, k) for k, v in
            (("use", use), ("radius", radius), ("period", period), ("phase", phase), ("straight", straight),
             ("ellipticity", ellipticity))]
    if bool((args[2] <= 0).any()):
        raise ValueError("period must be > 0")
    r = as_tensor(ref, device=dev, dtype=torch.float32).reshape(-1, 3).contiguous()
    if r.shape[0] != S:
        raise ValueError(f"ref must be ({S}, 3), got {tuple(r.shape)}")
    out = torch.empty((int(oo[-1]), 3), dtype=torch.float32, device=dev)
    if S and out.shape[0]:
        _launch(_curl_kernel, S, [to_warp(p, wp.vec3), to_warp(o), to_warp(oo)] + [to_warp(a) for a in args]
                + [to_warp(r, wp.vec3), float(ramp), float(growth)], out, dev)
    return out, oo


def braid_paths(points, offsets, n_out, use, centre, centre_count, centre_ref, braid, bundle, inner,
                gather0, gather_len: float, width: float, period: float, device=None):
    """Three-strand braid offsets about braid centrelines (module docstring) ->
    ``(points (sum n_out, 3) float32, offsets (S+1,) int64)``. ``centre`` (Bn, M, 3)
    padded centrelines with ``centre_count`` (Bn,) valid points (>= 2) and first-normal
    hints ``centre_ref`` (Bn, 3); per strand ``braid`` (S,) in [0, Bn), ``bundle`` (S,) in
    {0, 1, 2}, ``inner`` (S, 2) metres in the bundle, ``gather0`` (S,) metres of own arc
    before the blend; ``width`` the figure eight's half-width, ``period`` metres per cycle."""
    dev = torch.device(device) if device is not None else (
        points.device if isinstance(points, torch.Tensor) else torch.device("cpu"))
    p, o = _csr(points, offsets, dev)
    S = o.numel() - 1
    oo = _out_offsets(n_out, S, dev)
    c = as_tensor(centre, device=dev, dtype=torch.float32).contiguous()
    if c.ndim != 3 or c.shape[2] != 3 or c.shape[1] < 2:
        raise ValueError(f"centre must be (Bn, M, 3) with M >= 2, got {tuple(c.shape)}")
    Bn = c.shape[0]
    cc = as_tensor(centre_count, device=dev, dtype=torch.int32).reshape(-1).contiguous()
    if cc.numel() != Bn or bool((cc < 2).any()) or bool((cc > c.shape[1]).any()):
        raise ValueError(f"centre_count must be ({Bn},) in [2, {c.shape[1]}]")
    cr = as_tensor(centre_ref, device=dev, dtype=torch.float32).reshape(-1, 3).contiguous()
    bi = _per_strand(braid, S, dev, "braid", torch.int32)
    bu = _per_strand(bundle, S, dev, "bundle", torch.int32)
    if S and (int(bi.min()) < 0 or int(bi.max()) >= Bn or int(bu.min()) < 0 or int(bu.max()) > 2):
        raise ValueError(f"braid must be in [0, {Bn}) and bundle in {{0, 1, 2}}")
    inn = as_tensor(inner, device=dev, dtype=torch.float32).reshape(-1, 2).contiguous()
    if inn.shape[0] != S:
        raise ValueError(f"inner must be ({S}, 2)")
    if not (period > 0 and width >= 0):
        raise ValueError("period must be > 0 and width >= 0")
    out = torch.empty((int(oo[-1]), 3), dtype=torch.float32, device=dev)
    if S and out.shape[0]:
        _launch(_braid_kernel, S, [to_warp(p, wp.vec3), to_warp(o), to_warp(oo),
                                   to_warp(_per_strand(use, S, dev, "use")), to_warp(c, wp.vec3), to_warp(cc),
                                   to_warp(cr, wp.vec3), to_warp(bi), to_warp(bu), to_warp(inn, wp.vec2),
                                   to_warp(_per_strand(gather0, S, dev, "gather0")), float(gather_len),
                                   float(width), float(period)], out, dev)
    return out, oo


def smooth_paths(points, offsets, half, device=None) -> torch.Tensor:
    """Box-filtered polylines (same CSR layout, (P, 3) float32): point ``j`` of strand
    ``s`` becomes the mean of its points ``j - k .. j + k``, ``k = min(half[s], j, n - 1 - j)``
    (the window shrinks to the ends, so roots and tips stay put). For equally spaced
    points this is a moving average over ``2 k + 1`` points of arc."""
    dev = torch.device(device) if device is not None else (
        points.device if isinstance(points, torch.Tensor) else torch.device("cpu"))
    p, o = _csr(points, offsets, dev)
    S = o.numel() - 1
    h = _per_strand(half, S, dev, "half", torch.int32)
    if S and int(h.min()) < 0:
        raise ValueError("half must be >= 0")
    out = torch.empty_like(p)
    if S and p.shape[0]:
        _launch(_smooth_kernel, S, [to_warp(p, wp.vec3), to_warp(o), to_warp(h)], out, dev)
    return out


def helix_length_factor(radius, period, ellipticity=1.0) -> np.ndarray:
    """Arc length of a helix of ``radius`` and ``period`` per metre of its axis:
    ``sqrt(1 + (2 pi r / P)^2)`` (numpy, elementwise); with ``ellipticity`` e < 1 (the
    ``B`` term's weight of :func:`curl_paths`) the mean over a turn of
    ``sqrt(1 + (2 pi r / P)^2 (sin^2 phi + e^2 cos^2 phi))`` (16-point rule)."""
    k = 2 * np.pi * np.asarray(radius, np.float64) / np.asarray(period, np.float64)
    e = np.asarray(ellipticity, np.float64)
    if np.all(e == 1.0):
        return np.sqrt(1.0 + k ** 2) * np.ones_like(e)
    phi = (np.arange(16) + 0.5) * (2 * np.pi / 16)
    s2 = np.sin(phi) ** 2 + e[..., None] ** 2 * np.cos(phi) ** 2
    return np.sqrt(1.0 + k[..., None] ** 2 * s2).mean(-1)
