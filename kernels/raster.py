"""Orthographic front-view rasterization of strands and meshes in the HairGrid image frame.

Image frame (see :mod:`kernels.grid`): an ``N x N`` image over the grid's x-y extent, pixel
``(px, py)`` = (column, row, rows downward), depth = ``vz`` voxel units (0 at the grid's
front face, grows away from the camera on +z). Empty pixels have depth ``D``.

Strands (:func:`rasterize_strands`): every segment is sampled at <= 0.5 px spacing and each
sample splats the pixels whose centres lie within ``width_px / 2`` of it (always at least
the pixel containing it). Three passes give a deterministic z-buffer: (1) ``atomic_min`` of
the sample depth, (2) ``atomic_min`` of the segment index among samples at the winning
depth (ties -> lowest segment, hence lowest strand id), (3) the winning segment writes its
attributes. Shading (:func:`_shade_kernel`): Kajiya-Kay diffuse ``sin(T, L)`` plus a
half-vector specular ``sin(T, H)^p`` from the 3-D tangent ``T``, light ``L`` and view
``V = +z``, times a per-strand albedo in ``[1 - albedo_var, 1]`` and an ambient-occlusion
term ``1 - ao_strength * clamp((depth - local_min_depth) / ao_depth, 0, 1)`` (local minimum
of the hair depth over a square window), clamped to [0, 1].

Meshes (:func:`render_mesh_depth`): one ``wp.mesh_query_ray`` per pixel centre, from 1 m in
front of the grid toward -z.
"""
from __future__ import annotations

import os
from typing import NamedTuple, Tuple

import numpy as np
import torch
import warp as wp

from .field import grid_args, world_to_voxel
from .grid import HairGrid
from .interop import as_tensor, run_threads, to_warp, warp_device

_BIG_SEG = wp.constant(2147483647)
#: cap on samples per segment (a segment spanning the whole 1024 image needs 2049)
_MAX_SAMPLES = wp.constant(4100)


class StrandRender(NamedTuple):
    """Per-pixel strand render, torch tensors on the input device (N = image size)."""

    mask: torch.Tensor  # (N, N) bool
    depth: torch.Tensor  # (N, N) float32, vz voxel units of the front-most hair, D empty
    dir2d: torch.Tensor  # (N, N, 2) float32 unit (world x, world y) root->tip, 0 empty
    strand_id: torch.Tensor  # (N, N) int32 front-most strand, -1 empty
    luminance: torch.Tensor  # (N, N) float32 in [0, 1], 0 empty


# ----------------------------------------------------------------------------- strand kernels
@wp.func
def _n_samples(a: wp.vec3, b: wp.vec3):
    L = wp.sqrt((b[0] - a[0]) * (b[0] - a[0]) + (b[1] - a[1]) * (b[1] - a[1]))
    return wp.min(int(wp.ceil(L / 0.5)) + 1, _MAX_SAMPLES)


@wp.func
def _sample(a: wp.vec3, b: wp.vec3, j: int, n: int):
    t = float(j) / float(wp.max(n - 1, 1))
    return a + t * (b - a)


@wp.func
def _span_lo(c: float, r: float):
    """Lowest pixel index a splat at coordinate c (radius r) may cover: its own pixel or
    the first pixel centre within r (with a small margin; :func:`_covers` decides)."""
    return wp.min(int(wp.floor(c)), int(wp.ceil(c - 0.5 - r - 1.0e-3)))


@wp.func
def _span_hi(c: float, r: float):
    return wp.max(int(wp.floor(c)), int(wp.floor(c - 0.5 + r + 1.0e-3)))


@wp.func
def _covers(q: wp.vec3, ix: int, iy: int, r: float):
    cx = float(ix) + 0.5 - q[0]
    cy = float(iy) + 0.5 - q[1]
    own = ix == int(wp.floor(q[0])) and iy == int(wp.floor(q[1]))
    return own or (cx * cx + cy * cy <= r * r)


@wp.func
def _outside_band(a: wp.vec3, b: wp.vec3, r: float, y0: int, y1: int):
    """The segment a-b splats no pixel row of [y0, y1) (a conservative test: its samples
    lie between a and b, and a splat reaches at most r + 1 rows from its sample)."""
    lo = wp.min(a[1], b[1]) - r - 2.0
    hi = wp.max(a[1], b[1]) + r + 2.0
    return lo >= float(y1) or hi < float(y0)


@wp.kernel
def _depth_pass(pix: wp.array(dtype=wp.vec3), sid: wp.array(dtype=wp.int32), r: float, N: int,
                y0: int, y1: int, depth: wp.array2d(dtype=float)):
    k = wp.tid()
    if sid[k] != sid[k + 1]:
        return
    a = pix[k]
    b = pix[k + 1]
    if _outside_band(a, b, r, y0, y1):
        return
    n = _n_samples(a, b)
    for j in range(n):
        q = _sample(a, b, j, n)
        for iy in range(wp.max(_span_lo(q[1], r), y0), wp.min(_span_hi(q[1], r), y1 - 1) + 1):
            for ix in range(wp.max(_span_lo(q[0], r), 0), wp.min(_span_hi(q[0], r), N - 1) + 1):
                if _covers(q, ix, iy, r):
                    wp.atomic_min(depth, iy, ix, q[2])


@wp.kernel
def _segment_pass(pix: wp.array(dtype=wp.vec3), sid: wp.array(dtype=wp.int32), r: float, N: int,
                  y0: int, y1: int, far: float, depth: wp.array2d(dtype=float), seg: wp.array2d(dtype=wp.int32)):
    k = wp.tid()
    if sid[k] != sid[k + 1]:
        return
    a = pix[k]
    b = pix[k + 1]
    if _outside_band(a, b, r, y0, y1):
        return
    n = _n_samples(a, b)
    for j in range(n):
        q = _sample(a, b, j, n)
        for iy in range(wp.max(_span_lo(q[1], r), y0), wp.min(_span_hi(q[1], r), y1 - 1) + 1):
            for ix in range(wp.max(_span_lo(q[0], r), 0), wp.min(_span_hi(q[0], r), N - 1) + 1):
                if q[2] < far and _covers(q, ix, iy, r) and depth[iy, ix] == q[2]:
                    wp.atomic_min(seg, iy, ix, k)


@wp.kernel
def _attribute_pass(points: wp.array(dtype=wp.vec3), sid: wp.array(dtype=wp.int32), N: int,
                    seg: wp.array2d(dtype=wp.int32), strand_id: wp.array2d(dtype=wp.int32),
                    dir2d: wp.array2d(dtype=wp.vec2), tangent: wp.array2d(dtype=wp.vec3)):
    iy, ix = wp.tid()
    k = seg[iy, ix]
    if k == _BIG_SEG:
        strand_id[iy, ix] = -1
        return
    t = points[k + 1] - points[k]
    strand_id[iy, ix] = sid[k]
    L3 = wp.length(t)
    if L3 > 0.0:
        tangent[iy, ix] = t / L3
    L2 = wp.sqrt(t[0] * t[0] + t[1] * t[1])
    if L2 > 0.0:
        dir2d[iy, ix] = wp.vec2(t[0] / L2, t[1] / L2)


@wp.kernel
def _min_rows(src: wp.array2d(dtype=float), R: int, N: int, dst: wp.array2d(dtype=float)):
    iy, ix = wp.tid()
    m = src[iy, ix]
    for d in range(-R, R + 1):
        j = ix + d
        if j >= 0 and j < N:
            m = wp.min(m, src[iy, j])
    dst[iy, ix] = m


@wp.kernel
def _min_cols(src: wp.array2d(dtype=float), R: int, N: int, dst: wp.array2d(dtype=float)):
    iy, ix = wp.tid()
    m = src[iy, ix]
    for d in range(-R, R + 1):
        j = iy + d
        if j >= 0 and j < N:
            m = wp.min(m, src[j, ix])
    dst[iy, ix] = m


@wp.kernel
def _shade_kernel(strand_id: wp.array2d(dtype=wp.int32), tangent: wp.array2d(dtype=wp.vec3),
                  depth: wp.array2d(dtype=float), local_min: wp.array2d(dtype=float),
                  light: wp.vec3, ambient: float, k_diffuse: float, k_specular: float,
                  shininess: float, albedo_var: float, ao_strength: float, ao_depth: float,
                  seed: int, lum: wp.array2d(dtype=float)):
    iy, ix = wp.tid()
    s = strand_id[iy, ix]
    if s < 0:
        lum[iy, ix] = 0.0
        return
    T = tangent[iy, ix]
    view = wp.vec3(0.0, 0.0, 1.0)
    H = wp.normalize(light + view)
    tl = wp.dot(T, light)
    th = wp.dot(T, H)
    diff = wp.sqrt(wp.max(1.0 - tl * tl, 0.0))
    spec = wp.pow(wp.sqrt(wp.max(1.0 - th * th, 0.0)), shininess)
    rng = wp.rand_init(seed, s)
    albedo = 1.0 - albedo_var * wp.randf(rng)
    ao = 1.0 - ao_strength * wp.clamp((depth[iy, ix] - local_min[iy, ix]) / ao_depth, 0.0, 1.0)
    lum[iy, ix] = wp.clamp((albedo * (ambient + k_diffuse * diff) + k_specular * spec) * ao, 0.0, 1.0)


# ----------------------------------------------------------------------------- mesh kernel
@wp.kernel
def _mesh_ray_kernel(mesh: wp.uint64, x0: float, y0: float, ps: float, z_start: float,
                     origin: wp.vec3, inv_s: float, H: int, D: int,
                     depth: wp.array2d(dtype=float), mask: wp.array2d(dtype=wp.uint8),
                     normal: wp.array2d(dtype=wp.vec3)):
    iy, ix = wp.tid()
    start = wp.vec3(x0 + (float(ix) + 0.5) * ps, y0 - (float(iy) + 0.5) * ps, z_start)
    d = wp.vec3(0.0, 0.0, -1.0)
    q = wp.mesh_query_ray(mesh, start, d, 1.0e3)
    depth[iy, ix] = float(D)
    mask[iy, ix] = wp.uint8(0)
    normal[iy, ix] = wp.vec3(0.0, 0.0, 0.0)
    if q.result:
        v = world_to_voxel(start + q.t * d, origin, inv_s, H, D)
        if v[2] < float(D):
            depth[iy, ix] = v[2]
            mask[iy, ix] = wp.uint8(1)
            n = q.normal
            if n[2] < 0.0:
                n = -n
            normal[iy, ix] = n


@wp.kernel
def _lambert_kernel(normal: wp.array2d(dtype=wp.vec3), mask: wp.array2d(dtype=wp.uint8),
                    light: wp.vec3, ambient: float, out: wp.array2d(dtype=float)):
    iy, ix = wp.tid()
    if mask[iy, ix] == wp.uint8(0):
        out[iy, ix] = 0.0
        return
    out[iy, ix] = wp.clamp(ambient + (1.0 - ambient) * wp.max(wp.dot(normal[iy, ix], light), 0.0), 0.0, 1.0)


# ----------------------------------------------------------------------------- wrappers
def _unit_light(light_dir) -> wp.vec3:
    v = np.asarray(light_dir, np.float64).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)) or np.linalg.norm(v) == 0:
        raise ValueError(f"light_dir must be a finite non-zero 3-vector, got {light_dir!r}")
    v = v / np.linalg.norm(v)
    return wp.vec3(float(v[0]), float(v[1]), float(v[2]))


def _check_size(grid: HairGrid, size) -> int:
    size = grid.check_image_size(size)
    if size > 4096:
        raise ValueError(f"image size {size} is too large (max 4096)")
    return size


#: the renders' default light direction (world frame, toward the light; +z faces the camera)
DEFAULT_LIGHT = (0.35, 0.6, 1.0)


def _row_bands(N: int, dev: str):
    """Pixel row bands ``[(y0, y1), ...]`` of the splat passes: one on CUDA, on CPU one per
    core (at most :data:`CPU_BANDS`), launched on threads (:func:`kernels.interop.run_threads`).
    Every launch visits all segments and writes only its own rows, so no pixel is written by
    two threads (Warp's CPU atomics are plain read-modify-writes) and the z-buffer is the
    single launch's, bit for bit (a minimum does not depend on the order of its updates)."""
    n = 1 if dev != "cpu" else max(1, min(CPU_BANDS, os.cpu_count() or 1, N // 64))
    cut = [N * k // n for k in range(n + 1)]
    return list(zip(cut[:-1], cut[1:]))


#: most row bands (threads) of a CPU rasterization
CPU_BANDS = 4


def rasterize_strands(points, offsets, grid: HairGrid, size: int, *, width_px: float = 1.0,
                      light_dir=DEFAULT_LIGHT, ambient: float = 0.25,
                      k_diffuse: float = 0.55, k_specular: float = 0.35,
                      shininess: float = 60.0, albedo_var: float = 0.25,
                      ao_strength: float = 0.6, ao_depth: float = 3.0,
                      ao_radius_vox: float = 2.0, seed: int = 0, occluder_depth=None,
                      device=None) -> StrandRender:
    """Render strands (world ``points (P,3)``, CSR ``offsets (S+1,)``; numpy or torch) into
    an ``size x size`` front view of ``grid``. ``width_px``: splat diameter in pixels;
    ``ao_depth`` (voxels): depth below the local front-most hair giving full occlusion;
    ``ao_radius_vox``: half-width of that local window in voxels. ``occluder_depth``
    (N,N) vz (e.g. the bust depth): hair behind it is hidden (the z-buffer starts from
    it). Returns
    :class:`StrandRender` on ``device`` (default: the points' device, else CPU)."""
    size = _check_size(grid, size)
    if not (np.isfinite(width_px) and 0 < width_px <= 64):
        raise ValueError(f"width_px must be in (0, 64], got {width_px}")
    if not ao_depth > 0:
        raise ValueError(f"ao_depth must be > 0, got {ao_depth}")
    if device is None:
        device = points.device if isinstance(points, torch.Tensor) else "cpu"
    dev = warp_device(device)
    pts = as_tensor(points, device=device, dtype=torch.float32)
    off = as_tensor(offsets, device=device, dtype=torch.int64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must be (P, 3), got {tuple(pts.shape)}")
    if off.ndim != 1 or off.numel() < 1 or int(off[0]) != 0 or int(off[-1]) != pts.shape[0] \
            or (off.numel() > 1 and bool((off[1:] < off[:-1]).any())):
        raise ValueError("offsets must be non-decreasing (S+1,) with offsets[0]=0 and offsets[-1]=P")
    if not bool(torch.isfinite(pts).all()):
        raise ValueError("points contain NaN or inf")
    N, P = size, pts.shape[0]
    S = off.numel() - 1
    counts = off[1:] - off[:-1]
    sid = torch.repeat_interleave(torch.arange(S, device=pts.device, dtype=torch.int32), counts)
    sid = torch.cat([sid, torch.full((1,), -1, dtype=torch.int32, device=pts.device)]).contiguous()
    if P == 0:  # keep the views valid; no segment is launched
        pts = torch.zeros((1, 3), dtype=torch.float32, device=pts.device)
    pix = grid.world_to_pixel(pts, N).to(torch.float32).contiguous()

    if occluder_depth is None:
        depth = torch.full((N, N), float(grid.D), dtype=torch.float32, device=pts.device)
    else:
        depth = as_tensor(occluder_depth, device=pts.device, dtype=torch.float32).clone()
        if depth.shape != (N, N):
            raise ValueError(f"occluder_depth must be ({N}, {N}), got {tuple(depth.shape)}")
        depth = torch.nan_to_num(depth, nan=float(grid.D)).clamp_max(float(grid.D)).contiguous()
    seg = torch.full((N, N), 2147483647, dtype=torch.int32, device=pts.device)
    strand_id = torch.empty((N, N), dtype=torch.int32, device=pts.device)
    dir2d = torch.zeros((N, N, 2), dtype=torch.float32, device=pts.device)
    tangent = torch.zeros((N, N, 3), dtype=torch.float32, device=pts.device)
    r = 0.5 * float(width_px)
    w_pix, w_sid = to_warp(pix, wp.vec3), to_warp(sid)
    w_depth, w_seg = to_warp(depth), to_warp(seg)
    if P >= 2:
        bands = _row_bands(N, dev)

        def splat(kernel, args, out):
            run_threads([lambda y0=y0, y1=y1: wp.launch(kernel, dim=P - 1, inputs=[w_pix, w_sid, r, N, y0, y1, *args],
                                                        outputs=[out], device=dev) for y0, y1 in bands])

        splat(_depth_pass, [], w_depth)  # every band's depths are final before any segment pass reads them
        splat(_segment_pass, [float(grid.D), w_depth], w_seg)
    wp.launch(_attribute_pass, dim=(N, N), inputs=[to_warp(pts, wp.vec3), w_sid, N, w_seg],
              outputs=[to_warp(strand_id), to_warp(dir2d, wp.vec2), to_warp(tangent, wp.vec3)],
              device=dev)
    if occluder_depth is not None:  # pixels the occluder won show no hair
        depth.masked_fill_(strand_id < 0, float(grid.D))
    R = max(int(round(ao_radius_vox * grid.pixels_per_voxel(N))), 0)
    tmp = torch.empty_like(depth)
    local_min = torch.empty_like(depth)
    wp.launch(_min_rows, dim=(N, N), inputs=[w_depth, R, N], outputs=[to_warp(tmp)], device=dev)
    wp.launch(_min_cols, dim=(N, N), inputs=[to_warp(tmp), R, N], outputs=[to_warp(local_min)], device=dev)
    lum = torch.empty_like(depth)
    wp.launch(_shade_kernel, dim=(N, N),
              inputs=[to_warp(strand_id), to_warp(tangent, wp.vec3), w_depth, to_warp(local_min),
                      _unit_light(light_dir), float(ambient), float(k_diffuse), float(k_specular),
                      float(shininess), float(albedo_var), float(ao_strength), float(ao_depth),
                      int(seed)],
              outputs=[to_warp(lum)], device=dev)
    return StrandRender(mask=strand_id >= 0, depth=depth, dir2d=dir2d, strand_id=strand_id,
                        luminance=lum)


def render_mesh_depth(mesh: "wp.Mesh", grid: HairGrid, size: int
                      ) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Ray-cast a ``wp.Mesh`` (world metres) into the ``size x size`` front view of ``grid``.

    Returns torch tensors on the mesh's device: ``depth (N,N) float32`` (vz voxel units of
    the first hit, D where nothing is hit in front of the far face), ``mask (N,N) bool`` and
    ``normal (N,N,3) float32`` (world face normal of the hit, turned toward the camera)."""
    size = _check_size(grid, size)
    dev = str(mesh.device)
    tdev = torch.device("cpu") if dev == "cpu" else torch.device(dev)
    N = size
    corner = grid.pixel_to_world(np.array([0.0, 0.0, 0.0]), N)  # top-left pixel corner, vz = 0
    ps = grid.pixel_size(N)
    z_start = float(corner[2]) + 1.0
    origin, inv_s, D, H, _W = grid_args(grid)
    depth = torch.empty((N, N), dtype=torch.float32, device=tdev)
    mask = torch.empty((N, N), dtype=torch.uint8, device=tdev)
    normal = torch.empty((N, N, 3), dtype=torch.float32, device=tdev)
    wp.launch(_mesh_ray_kernel, dim=(N, N),
              inputs=[mesh.id, float(corner[0]), float(corner[1]), float(ps), z_start, origin,
                      inv_s, H, D],
              outputs=[to_warp(depth), to_warp(mask), to_warp(normal, wp.vec3)], device=dev)
    return depth, mask.bool(), normal


def shade_mesh(normal: torch.Tensor, mask: torch.Tensor, light_dir=DEFAULT_LIGHT,
               ambient: float = 0.3) -> torch.Tensor:
    """Lambert + ambient shading ``(N,N) float32`` in [0,1] of a :func:`render_mesh_depth`
    normal image (0 outside the mask)."""
    if normal.ndim != 3 or normal.shape[-1] != 3 or mask.shape != normal.shape[:2]:
        raise ValueError(f"normal must be (N,N,3) and mask (N,N), got {tuple(normal.shape)}, {tuple(mask.shape)}")
    n = normal.to(torch.float32).contiguous()
    m = mask.to(torch.uint8).contiguous()
    out = torch.empty(m.shape, dtype=torch.float32, device=n.device)
    wp.launch(_lambert_kernel, dim=tuple(m.shape),
              inputs=[to_warp(n, wp.vec3), to_warp(m), _unit_light(light_dir), float(ambient)],
              outputs=[to_warp(out)], device=warp_device(n.device))
    return out
