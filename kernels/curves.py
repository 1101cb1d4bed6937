"""Batched padded-curve operations (Warp): guide blending, equal-spacing resampling and
parallel-transport frames of many curves at once (the procedural hair generator's inner
loops, :mod:`pipeline.data.synth`).

Padded curves are ``(S, M, 3) float32`` (world metres, root first), one row per curve.

- :func:`blend_guides`: child curve ``s`` at sample ``m`` is
  ``root[s] + sum_j w[s, j] * lerp(guide[idx[s, j]], clamp(t_m * scale[s, j], 0, L - 1))``
  with ``t_m = m / (M - 1)`` and ``lerp(g, x)`` the linear interpolation of the guide's
  polyline ``g (L, 3)`` at fractional point index ``x``. One thread per (curve, sample).
- :func:`resample_curves`: cut curve ``s`` at arc length ``keep[s]`` (clamped to its
  length) and resample the kept part at ``n`` points of equal arc-length spacing (linear
  along the polyline; arc lengths in float64). One thread per curve.
- :func:`transport_frames`: unit tangents (central differences, one-sided at the ends),
  normals parallel-transported from ``ref[s]`` projected off the first tangent (the
  cross product with +x where that projection vanishes) and binormals ``T x N``. One
  thread per curve.

Every wrapper takes numpy arrays or torch tensors and returns torch tensors on
``device`` (default: the first input's device, CPU for numpy).
"""
from __future__ import annotations

from typing import Tuple

import torch
import warp as wp

from .interop import as_tensor, to_warp, warp_device

wp.set_module_options({"enable_backward": False})


@wp.kernel
def _blend_kernel(roots: wp.array(dtype=wp.vec3), guides: wp.array2d(dtype=wp.vec3),
                  idx: wp.array2d(dtype=wp.int32), w: wp.array2d(dtype=float), scale: wp.array2d(dtype=float),
                  M: int, out: wp.array2d(dtype=wp.vec3)):
    s, m = wp.tid()
    L = guides.shape[1]
    tm = float(m) / float(wp.max(M - 1, 1))
    acc = wp.vec3(0.0, 0.0, 0.0)
    for j in range(idx.shape[1]):
        g = idx[s, j]
        pos = wp.clamp(tm * scale[s, j], 0.0, float(L - 1))
        i0 = wp.min(int(pos), L - 2)
        fr = pos - float(i0)
        acc = acc + w[s, j] * (guides[g, i0] * (1.0 - fr) + guides[g, i0 + 1] * fr)
    out[s, m] = roots[s] + acc


@wp.kernel
def _resample_kernel(curves: wp.array2d(dtype=wp.vec3), keep: wp.array(dtype=wp.float64), n: int,
                     out: wp.array2d(dtype=wp.vec3)):
    s = wp.tid()
    M = curves.shape[1]
    total = wp.float64(0.0)
    for k in range(M - 1):
        total = total + wp.float64(wp.length(curves[s, k + 1] - curves[s, k]))
    kp = wp.clamp(keep[s], wp.float64(0.0), total)
    # walk the targets and the segments together: segment k spans [a0, a1]
    k = int(0)
    a0 = wp.float64(0.0)
    a1 = wp.float64(wp.length(curves[s, 1] - curves[s, 0]))
    for j in range(n):
        target = kp * (wp.float64(j) / wp.float64(wp.max(n - 1, 1)))
        while k < M - 2 and a1 <= target:
            k += 1
            a0 = a1
            a1 = a0 + wp.float64(wp.length(curves[s, k + 1] - curves[s, k]))
        t = wp.float64(0.0)
        if a1 > a0:
            t = wp.clamp((target - a0) / (a1 - a0), wp.float64(0.0), wp.float64(1.0))
        p0 = curves[s, k]
        p1 = curves[s, k + 1]
        tf = float(t)
        out[s, j] = p0 + tf * (p1 - p0)


@wp.kernel
def _frames_kernel(curves: wp.array2d(dtype=wp.vec3), ref: wp.array(dtype=wp.vec3),
                   T: wp.array2d(dtype=wp.vec3), N: wp.array2d(dtype=wp.vec3), B: wp.array2d(dtype=wp.vec3)):
    s = wp.tid()
    M = curves.shape[1]
    for j in range(M):
        d = wp.vec3(0.0, 0.0, 0.0)
        if j == 0:
            d = curves[s, 1] - curves[s, 0]
        elif j == M - 1:
            d = curves[s, M - 1] - curves[s, M - 2]
        else:
            d = curves[s, j + 1] - curves[s, j - 1]
        T[s, j] = d / wp.max(wp.length(d), 1.0e-12)
    t0 = T[s, 0]
    r = ref[s]
    nrm = r - wp.dot(r, t0) * t0
    if wp.length(nrm) < 1.0e-4:
        nrm = wp.cross(t0, wp.vec3(1.0, 0.0, 0.0))
    nrm = nrm / wp.max(wp.length(nrm), 1.0e-12)
    N[s, 0] = nrm
    B[s, 0] = wp.cross(t0, nrm)
    for j in range(1, M):
        t = T[s, j]
        nrm = nrm - wp.dot(nrm, t) * t
        nrm = nrm / wp.max(wp.length(nrm), 1.0e-12)
        N[s, j] = nrm
        B[s, j] = wp.cross(t, nrm)


def _device(x, device):
    if device is not None:
        return torch.device(device)
    return x.device if isinstance(x, torch.Tensor) else torch.device("cpu")


def _curves(curves, dev, what="curves", min_points=2) -> torch.Tensor:
    c = as_tensor(curves, device=dev, dtype=torch.float32)
    if c.ndim != 3 or c.shape[2] != 3 or c.shape[1] < min_points:
        raise ValueError(f"{what} must be (S, M, 3) with M >= {min_points}, got {tuple(c.shape)}")
    return c


def blend_guides(roots, guides, idx, weights, scale, M: int, device=None) -> torch.Tensor:
    """Child curves ``(S, M, 3) float32`` from ``roots (S, 3)``, root-relative guide
    polylines ``guides (G, L, 3)``, guide indices ``idx (S, k)``, weights ``(S, k)`` and
    per-pair point-index scales ``scale (S, k)`` (formula in the module docstring)."""
    dev = _device(roots, device)
    r = as_tensor(roots, device=dev, dtype=torch.float32)
    g = _curves(guides, dev, "guides")
    i = as_tensor(idx, device=dev, dtype=torch.int32)
    w = as_tensor(weights, device=dev, dtype=torch.float32)
    sc = as_tensor(scale, device=dev, dtype=torch.float32)
    S = r.shape[0]
    if r.ndim != 2 or r.shape[1] != 3:
        raise ValueError(f"roots must be (S, 3), got {tuple(r.shape)}")
    if i.ndim != 2 or i.shape[0] != S or w.shape != i.shape or sc.shape != i.shape:
        raise ValueError(f"idx, weights and scale must all be ({S}, k), got "
                         f"{tuple(i.shape)}, {tuple(w.shape)}, {tuple(sc.shape)}")
    if i.numel() and (int(i.min()) < 0 or int(i.max()) >= g.shape[0]):
        raise ValueError(f"guide indices must be in [0, {g.shape[0]})")
    M = int(M)
    if M < 1:
        raise ValueError(f"M must be >= 1, got {M}")
    out = torch.empty((S, M, 3), dtype=torch.float32, device=dev)
    if S:
        wp.launch(_blend_kernel, dim=(S, M),
                  inputs=[to_warp(r, wp.vec3), to_warp(g, wp.vec3), to_warp(i), to_warp(w), to_warp(sc), M],
                  outputs=[to_warp(out, wp.vec3)], device=warp_device(dev))
    return out


def resample_curves(curves, keep, n: int, device=None) -> torch.Tensor:
    """Curves ``(S, M, 3)`` cut at arc length ``keep (S,)`` and resampled at ``n``
    equally spaced points -> ``(S, n, 3) float32``."""
    dev = _device(curves, device)
    c = _curves(curves, dev)
    k = as_tensor(keep, device=dev, dtype=torch.float64).reshape(-1)
    if k.numel() != c.shape[0]:
        raise ValueError(f"keep must be ({c.shape[0]},), got {k.numel()} values")
    n = int(n)
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    out = torch.empty((c.shape[0], n, 3), dtype=torch.float32, device=dev)
    if c.shape[0]:
        wp.launch(_resample_kernel, dim=c.shape[0], inputs=[to_warp(c, wp.vec3), to_warp(k, wp.float64), n],
                  outputs=[to_warp(out, wp.vec3)], device=warp_device(dev))
    return out


def transport_frames(curves, ref, device=None) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Parallel-transport frames ``(T, N, B)``, each ``(S, M, 3) float32``, of curves
    ``(S, M, 3)`` with first normals seeded by ``ref (S, 3)``."""
    dev = _device(curves, device)
    c = _curves(curves, dev)
    r = as_tensor(ref, device=dev, dtype=torch.float32)
    if r.shape != (c.shape[0], 3):
        raise ValueError(f"ref must be ({c.shape[0]}, 3), got {tuple(r.shape)}")
    T, N, B = (torch.empty_like(c) for _ in range(3))
    if c.shape[0]:
        wp.launch(_frames_kernel, dim=c.shape[0], inputs=[to_warp(c, wp.vec3), to_warp(r, wp.vec3)],
                  outputs=[to_warp(T, wp.vec3), to_warp(N, wp.vec3), to_warp(B, wp.vec3)],
                  device=warp_device(dev))
    return T, N, B
