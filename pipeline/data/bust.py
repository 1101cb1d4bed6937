"""The reference bust: a procedural head, neck and shoulders in the USC-HairSalon frame.

World frame (see ``kernels.grid``): metres, +y up, the face looks toward +z. The bust is
an analytic implicit surface, a smooth union of ellipsoids and capsules (cranium,
face/jaw, nose, ears, neck, shoulder bar, upper torso) cut flat at the bottom face of
``HairGrid.default()``. The mesh shipped in ``pipeline/assets/bust.npz`` is that
surface meshed once with marching cubes (``scripts/build_bust.py`` rebuilds it), so the
mesh and :func:`bust_sdf` agree to within the meshing error (< 1 mm).

Scalp: the part of the surface above a hairline ``y_h(u)`` that depends on the azimuth
``u`` around the vertical axis through :func:`head_center` (``u = 0`` toward the face,
``+pi/2`` toward world +x): 1.76 m at the forehead, ~1.735 m above the ears and 1.66 m
at the nape, ``y_h(u) = 1.7225 + 0.05 cos u - 0.0125 cos 2u``.

Landmark names use the *image* side: ``eye_image_left`` is the eye that appears on the
left of the front-view image (smaller pixel column = smaller world x, i.e. the subject's
right eye).
"""
from __future__ import annotations

import functools
import os
import sys
from pathlib import Path
from typing import Dict, Tuple

import numpy as np
import warp as wp

try:
    import torch
except ImportError:  # pragma: no cover
    torch = None

from pipeline.paths import BUST_ASSET

ASSET_PATH = BUST_ASSET
#: bump when the shape or the scalp definition changes (stored in the asset)
BUST_VERSION = 1

# ---------------------------------------------------------------- shape parameters (m)
def _grid_mid_x() -> float:
    from kernels.grid import HairGrid

    g = HairGrid.default()
    return float(g.origin[0] + 0.5 * g.extent[0])


#: mid-plane x of the bust: exactly the default grid's centre x (~ -0.00704 m), so a
#: horizontal flip about it mirrors voxel and pixel maps exactly
CX = _grid_mid_x()
HEAD_CENTER = (CX, 1.725, -0.01)
CRANIUM_RADII = (0.075, 0.095, 0.100)  # 15 cm wide, 20 cm deep, top at y = 1.82
FACE_CENTER = (CX, 1.662, 0.022)
FACE_RADII = (0.062, 0.082, 0.075)  # chin near y = 1.58, face front z ~ 0.097
NOSE_CENTER = (CX, 1.672, 0.098)
NOSE_RADII = (0.011, 0.024, 0.018)  # tip near z = 0.116
EAR_CENTERS = ((CX - 0.074, 1.695, -0.012), (CX + 0.074, 1.695, -0.012))
EAR_RADII = (0.012, 0.028, 0.018)
NECK = ((CX, 1.44, -0.025), (CX, 1.64, -0.025), 0.054)  # capsule a, b, radius
SHOULDERS = ((CX - 0.14, 1.395, -0.03), (CX + 0.14, 1.395, -0.03), 0.05)
TORSO_CENTER = (CX, 1.28, -0.03)
TORSO_RADII = (0.175, 0.14, 0.105)
#: the bust is cut by the plane y = CUT_Y (the bottom face of the default grid)
CUT_Y = 1.22352
# smooth-union radii
K_HEAD, K_NOSE, K_EAR, K_BODY, K_NECK = 0.03, 0.012, 0.006, 0.035, 0.03

#: hairline y_h(u) = HL[0] + HL[1] cos u + HL[2] cos 2u (u = azimuth, 0 toward the face)
HAIRLINE = (1.7225, 0.05, -0.0125)

# marching-cubes spacing (m) used for the shipped mesh
MESH_SPACING = 0.0035


# ---------------------------------------------------------------- backend helpers
def _is_torch(x) -> bool:
    return torch is not None and isinstance(x, torch.Tensor)


class _Np:
    """The array operations of the reference SDF (:func:`bust_sdf_reference`; the fast
    path is the Warp kernel)."""

    sqrt = staticmethod(np.sqrt)
    minimum = staticmethod(np.minimum)
    maximum = staticmethod(np.maximum)

    @staticmethod
    def clip(x, lo, hi):
        return np.clip(x, lo, hi)

    @staticmethod
    def norm(x):
        return np.sqrt(np.sum(x * x, axis=-1))

    @staticmethod
    def const(x, v):
        return np.asarray(v, dtype=x.dtype)


def _ellipsoid(xp, p, c, r):
    """Approximate SDF of an axis-aligned ellipsoid (exact sign; metric near the
    surface): ``k0 (k0 - 1) / k1`` with ``k0 = |q/r|``, ``k1 = |q/r^2|``."""
    q = p - xp.const(p, c)
    rr = xp.const(p, r)
    k0 = xp.norm(q / rr)
    k1 = xp.norm(q / (rr * rr))
    return k0 * (k0 - 1.0) / xp.maximum(k1, xp.const(k1, 1e-12))


def _capsule(xp, p, a, b, radius):
    a_ = xp.const(p, a)
    ba = xp.const(p, b) - a_
    pa = p - a_
    h = xp.clip((pa * ba).sum(-1) / float((np.asarray(b) - np.asarray(a)) @ (np.asarray(b) - np.asarray(a))), 0.0, 1.0)
    return xp.norm(pa - h[..., None] * ba) - radius


def _smin(xp, a, b, k):
    """Polynomial smooth minimum with blend radius ``k`` (metres)."""
    h = xp.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b + (a - b) * h - k * h * (1.0 - h)


def _sdf(xp, p):
    head = _smin(xp, _ellipsoid(xp, p, HEAD_CENTER, CRANIUM_RADII),
                 _ellipsoid(xp, p, FACE_CENTER, FACE_RADII), K_HEAD)
    head = _smin(xp, head, _ellipsoid(xp, p, NOSE_CENTER, NOSE_RADII), K_NOSE)
    for c in EAR_CENTERS:
        head = _smin(xp, head, _ellipsoid(xp, p, c, EAR_RADII), K_EAR)
    body = _smin(xp, _capsule(xp, p, *SHOULDERS), _ellipsoid(xp, p, TORSO_CENTER, TORSO_RADII), K_BODY)
    body = _smin(xp, body, _capsule(xp, p, *NECK), K_NECK)
    d = _smin(xp, head, body, K_NECK)
    return xp.maximum(d, CUT_Y - p[..., 1])


def bust_sdf_reference(points) -> np.ndarray:
    """Plain numpy evaluation of the bust SDF (N, 3) -> (N,) float64 (slow reference)."""
    p = np.asarray(points, np.float64)
    if p.shape[-1:] != (3,):
        raise ValueError(f"bust_sdf: points must be (..., 3), got {p.shape}")
    return _sdf(_Np, p)


# ---------------------------------------------------------------- warp evaluation
def _v3(t):
    return wp.constant(wp.vec3(float(t[0]), float(t[1]), float(t[2])))


_W_HEAD_C, _W_HEAD_R = _v3(HEAD_CENTER), _v3(CRANIUM_RADII)
_W_FACE_C, _W_FACE_R = _v3(FACE_CENTER), _v3(FACE_RADII)
_W_NOSE_C, _W_NOSE_R = _v3(NOSE_CENTER), _v3(NOSE_RADII)
_W_EAR0, _W_EAR1, _W_EAR_R = _v3(EAR_CENTERS[0]), _v3(EAR_CENTERS[1]), _v3(EAR_RADII)
_W_NECK_A, _W_NECK_B = _v3(NECK[0]), _v3(NECK[1])
_W_NECK_R = wp.constant(float(NECK[2]))
_W_SH_A, _W_SH_B = _v3(SHOULDERS[0]), _v3(SHOULDERS[1])
_W_SH_R = wp.constant(float(SHOULDERS[2]))
_W_TORSO_C, _W_TORSO_R = _v3(TORSO_CENTER), _v3(TORSO_RADII)
_W_CUT_Y = wp.constant(float(CUT_Y))
_W_K = (wp.constant(K_HEAD), wp.constant(K_NOSE), wp.constant(K_EAR), wp.constant(K_BODY),
        wp.constant(K_NECK))
_WK_HEAD, _WK_NOSE, _WK_EAR, _WK_BODY, _WK_NECK = _W_K


@wp.func
def _w_ellipsoid(p: wp.vec3, c: wp.vec3, r: wp.vec3):
    q = p - c
    a = wp.cw_div(q, r)
    k0 = wp.length(a)
    k1 = wp.length(wp.cw_div(a, r))
    return k0 * (k0 - 1.0) / wp.max(k1, 1.0e-12)


@wp.func
def _w_capsule(p: wp.vec3, a: wp.vec3, b: wp.vec3, r: float):
    ba = b - a
    pa = p - a
    h = wp.clamp(wp.dot(pa, ba) / wp.dot(ba, ba), 0.0, 1.0)
    return wp.length(pa - h * ba) - r


@wp.func
def _w_smin(a: float, b: float, k: float):
    h = wp.clamp(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b + (a - b) * h - k * h * (1.0 - h)


@wp.func
def bust_sdf_func(p: wp.vec3):
    """Signed distance (m) of world point p to the bust (Warp function)."""
    head = _w_smin(_w_ellipsoid(p, _W_HEAD_C, _W_HEAD_R), _w_ellipsoid(p, _W_FACE_C, _W_FACE_R), _WK_HEAD)
    head = _w_smin(head, _w_ellipsoid(p, _W_NOSE_C, _W_NOSE_R), _WK_NOSE)
    head = _w_smin(head, _w_ellipsoid(p, _W_EAR0, _W_EAR_R), _WK_EAR)
    head = _w_smin(head, _w_ellipsoid(p, _W_EAR1, _W_EAR_R), _WK_EAR)
    body = _w_smin(_w_capsule(p, _W_SH_A, _W_SH_B, _W_SH_R),
                   _w_ellipsoid(p, _W_TORSO_C, _W_TORSO_R), _WK_BODY)
    body = _w_smin(body, _w_capsule(p, _W_NECK_A, _W_NECK_B, _W_NECK_R), _WK_NECK)
    d = _w_smin(head, body, _WK_NECK)
    return wp.max(d, _W_CUT_Y - p[1])


@wp.func
def bust_grad_func(p: wp.vec3):
    """Unit outward SDF gradient at p (central differences, 0.1 mm)."""
    e = 1.0e-4
    g = wp.vec3(bust_sdf_func(p + wp.vec3(e, 0.0, 0.0)) - bust_sdf_func(p - wp.vec3(e, 0.0, 0.0)),
                bust_sdf_func(p + wp.vec3(0.0, e, 0.0)) - bust_sdf_func(p - wp.vec3(0.0, e, 0.0)),
                bust_sdf_func(p + wp.vec3(0.0, 0.0, e)) - bust_sdf_func(p - wp.vec3(0.0, 0.0, e)))
    n = wp.length(g)
    if n > 0.0:
        return g / n
    return wp.vec3(0.0, 1.0, 0.0)


@wp.kernel
def _sdf_kernel(p: wp.array(dtype=wp.vec3), out: wp.array(dtype=float)):
    i = wp.tid()
    out[i] = bust_sdf_func(p[i])


@wp.kernel
def _grad_kernel(p: wp.array(dtype=wp.vec3), out: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    out[i] = bust_grad_func(p[i])


@wp.kernel
def _push_kernel(p: wp.array(dtype=wp.vec3), offset: float, iters: int, out: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    x = p[i]
    for _ in range(iters):
        d = bust_sdf_func(x)
        if d >= offset - 1.0e-6:
            break
        x = x + (offset - d) * bust_grad_func(x)
    out[i] = x


@wp.kernel
def _snap_kernel(p: wp.array(dtype=wp.vec3), iters: int, out: wp.array(dtype=wp.vec3),
                 normal: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    x = p[i]
    for _ in range(iters):
        d = bust_sdf_func(x)
        if wp.abs(d) < 2.0e-7:  # converged (float32 spacing at 1.7 m is 1.2e-7)
            break
        x = x - d * bust_grad_func(x)
    out[i] = x
    normal[i] = bust_grad_func(x)


def _as_points(points, what):
    """numpy / torch (..., 3) -> (torch float32 (N,3) contiguous, restore-callable)."""
    from kernels.interop import init

    init()
    if _is_torch(points):
        t = points
        if t.shape[-1:] != (3,):
            raise ValueError(f"{what}: points must be (..., 3), got {tuple(t.shape)}")
        lead = t.shape[:-1]
        dtype = t.dtype if t.is_floating_point() else torch.float32
        flat = t.detach().reshape(-1, 3).to(torch.float32).contiguous()

        def back(r, vec):
            return r.reshape(*lead, *((3,) if vec else ())).to(dtype)
        return flat, back
    a = np.asarray(points)
    if a.shape[-1:] != (3,):
        raise ValueError(f"{what}: points must be (..., 3), got {a.shape}")
    lead = a.shape[:-1]
    dtype = a.dtype if np.issubdtype(a.dtype, np.floating) else np.float32
    flat = torch.from_numpy(np.ascontiguousarray(a.reshape(-1, 3), dtype=np.float32))

    def back(r, vec):
        return r.numpy().reshape(*lead, *((3,) if vec else ())).astype(dtype, copy=False)
    return flat, back


def _launch(kernel, flat, out_vec, *extra):
    from kernels.interop import to_warp, warp_device

    dev = warp_device(flat.device)
    out = torch.empty((flat.shape[0], 3) if out_vec else (flat.shape[0],), dtype=torch.float32,
                      device=flat.device)
    if flat.shape[0]:
        wp.launch(kernel, dim=flat.shape[0], device=dev,
                  inputs=[to_warp(flat, wp.vec3), *extra],
                  outputs=[to_warp(out, wp.vec3 if out_vec else None)])
    return out


def bust_sdf(points):
    """Signed distance (metres, negative inside) of world points (..., 3) to the bust.

    numpy array or torch tensor (CPU or CUDA) in, same type and device out, shape (...,)
    in the input's floating dtype (float32 for integer input; evaluated in float32 by a
    Warp kernel). The sign is exact; magnitudes are metric to within a few percent near
    the surface (ellipsoid distance bound)."""
    flat, back = _as_points(points, "bust_sdf")
    return back(_launch(_sdf_kernel, flat, False), False)


def bust_sdf_gradient(points):
    """Unit outward SDF gradient (..., 3) (numpy or torch, same type out)."""
    flat, back = _as_points(points, "bust_sdf_gradient")
    return back(_launch(_grad_kernel, flat, True), True)


def push_outside(points, offset: float = 0.003, iters: int = 32):
    """Move points inside the bust or closer than ``offset`` (m) to its surface out along
    the SDF gradient to distance ``offset`` (to ~1e-5 m); other points are returned
    unchanged. numpy or torch (..., 3) in, same type and device out (a new array)."""
    if not (np.isfinite(offset) and offset >= 0):
        raise ValueError(f"push_outside: offset must be a finite number >= 0, got {offset}")
    flat, back = _as_points(points, "push_outside")
    out = back(_launch(_push_kernel, flat, True, float(offset), int(iters)), True)
    # keep untouched points bit-identical to the input
    if _is_torch(points):
        keep = (bust_sdf(points) >= offset - 1e-6).unsqueeze(-1)
        return torch.where(keep, points.to(out.dtype), out)
    keep = (bust_sdf(points) >= offset - 1e-6)[..., None]
    return np.where(keep, np.asarray(points, out.dtype), out)


def snap_to_surface(points, iters: int = 6) -> Tuple[np.ndarray, np.ndarray]:
    """Points (N,3) moved onto the bust surface by up to ``iters`` steps ``x -= sdf(x)
    grad(x)`` (until |sdf| < 0.2 um; one Warp thread per point, both CPU cores) -> ``(points (N,3), outward unit normals
    (N,3))`` float32 numpy; |sdf| < 0.1 mm for points within a few mm of the surface."""
    from kernels.interop import run_threads, to_warp

    flat, _ = _as_points(np.asarray(points, np.float32), "snap_to_surface")
    n = flat.shape[0]
    out = torch.empty((n, 3), dtype=torch.float32)
    nrm = torch.empty((n, 3), dtype=torch.float32)
    cut = [0, n // 2, n] if n >= 4096 else [0, n]

    def job(a: int, b: int):
        if b > a:
            wp.launch(_snap_kernel, dim=b - a, device="cpu", inputs=[to_warp(flat[a:b], wp.vec3), int(iters)],
                      outputs=[to_warp(out[a:b], wp.vec3), to_warp(nrm[a:b], wp.vec3)])

    if len(cut) > 2:
        wp.load_module(sys.modules[__name__], device="cpu")  # compile once before threading
    run_threads([lambda a=a, b=b: job(a, b) for a, b in zip(cut[:-1], cut[1:])], max_workers=2)
    return out.numpy(), nrm.numpy()


# ---------------------------------------------------------------- scalp
def head_center() -> np.ndarray:
    """Centre of the cranium ellipsoid (3,) float64, world metres."""
    return np.asarray(HEAD_CENTER, np.float64)


def scalp_param(points) -> Tuple[np.ndarray, np.ndarray]:
    """2-D scalp parametrisation of world points (N, 3) -> ``(u, v)`` (N,) each, radians.

    ``u`` in ``(-pi, pi]``: azimuth around the vertical axis through :func:`head_center`,
    ``u = 0`` toward the face (+z), ``u = +pi/2`` toward world +x, ``+-pi`` at the back.
    ``v`` in ``[0, pi]``: polar angle of ``p - head_center`` from +y (0 at the crown,
    ~pi/2 at the height of the head centre)."""
    p = np.asarray(points, np.float64).reshape(-1, 3) - head_center()
    u = np.arctan2(p[:, 0], p[:, 2])
    v = np.arctan2(np.hypot(p[:, 0], p[:, 2]), p[:, 1])
    return u, v


def hairline_y(u) -> np.ndarray:
    """Hairline height (m) at scalp azimuth ``u`` (see :func:`scalp_param`)."""
    u = np.asarray(u, np.float64)
    return HAIRLINE[0] + HAIRLINE[1] * np.cos(u) + HAIRLINE[2] * np.cos(2 * u)


def in_scalp(points) -> np.ndarray:
    """Bool (N,): True where world points lie above the hairline (any distance from the
    surface; combine with :func:`bust_sdf` for points on the scalp)."""
    p = np.asarray(points, np.float64).reshape(-1, 3)
    u, _ = scalp_param(p)
    return p[:, 1] >= hairline_y(u)


def _project_to_surface(p: np.ndarray, iters: int = 6) -> np.ndarray:
    p = p.astype(np.float64)
    for _ in range(iters):
        d = bust_sdf(p)
        p = p - d[:, None] * bust_sdf_gradient(p)
    return p


def _farthest_point_sampling(x: np.ndarray, n: int, start: int = 0) -> np.ndarray:
    """Indices (n,) of points of ``x`` (M, 3) chosen greedily farthest from the chosen set
    (:func:`kernels.roots.farthest_point_sampling`, the project's one FPS kernel)."""
    from kernels.roots import farthest_point_sampling

    return farthest_point_sampling(x, n, start)


def scalp_face_mask(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) bool: the mesh triangles of the scalp (centroid above the hairline and well
    above the cut)."""
    c = np.asarray(vertices, np.float64)[np.asarray(faces)].mean(axis=1)
    return in_scalp(c) & (c[:, 1] > CUT_Y + 0.3)


def sample_triangles(tri: np.ndarray, m: int, rng: np.random.Generator) -> np.ndarray:
    """``m`` points (m,3) float64 drawn uniformly by area on triangles ``tri`` (F,3,3)."""
    tri = np.asarray(tri, np.float64)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    f = rng.choice(len(tri), size=int(m), p=area / area.sum())
    r1, r2 = rng.random(int(m)), rng.random(int(m))
    s = np.sqrt(r1)
    bary = np.stack([1 - s, s * (1 - r2), s * r2], axis=1)
    return np.einsum("mk,mkj->mj", bary, tri[f])


def _build_scalp_roots(vertices: np.ndarray, faces: np.ndarray, n: int, seed: int,
                       oversample: int = 4) -> Tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    tri = vertices[faces[scalp_face_mask(vertices, faces)]].astype(np.float64)  # (F, 3, 3)
    cand = _project_to_surface(sample_triangles(tri, n * oversample, rng))
    cand = cand[in_scalp(cand)]
    if len(cand) < n:
        raise RuntimeError(f"scalp sampling produced {len(cand)} candidates for n={n}")
    # start from the candidate nearest the crown for a deterministic, symmetric seed
    start = int(np.argmax(cand[:, 1]))
    sel = cand[_farthest_point_sampling(cand, n, start)]
    normals = bust_sdf_gradient(sel)
    return sel.astype(np.float32), normals.astype(np.float32)


# ---------------------------------------------------------------- meshing and the asset
def build_bust_mesh(spacing: float = MESH_SPACING) -> Tuple[np.ndarray, np.ndarray]:
    """Mesh the implicit bust with marching cubes -> ``(vertices (V,3) float32,
    faces (F,3) int32)``, outward-oriented, closed (flat cut at ``CUT_Y``)."""
    from skimage.measure import marching_cubes

    lo = np.array([CX - 0.26, CUT_Y - 0.01, -0.16])
    hi = np.array([CX + 0.26, HEAD_CENTER[1] + CRANIUM_RADII[1] + 0.015, 0.145])
    n = np.ceil((hi - lo) / spacing).astype(int) + 1
    axes = [lo[i] + spacing * np.arange(n[i]) for i in range(3)]
    X, Y, Z = np.meshgrid(*axes, indexing="ij")
    vol = bust_sdf(np.stack([X, Y, Z], axis=-1).reshape(-1, 3)).reshape(X.shape)
    verts, faces, _, _ = marching_cubes(vol.astype(np.float32), level=0.0,
                                        spacing=(spacing,) * 3, gradient_direction="descent")
    verts = verts + lo
    return verts.astype(np.float32), faces.astype(np.int32)


def build_asset(n_roots: int = 10000, seed: int = 0) -> Dict[str, np.ndarray]:
    """Everything stored in ``bust.npz``: mesh, scalp roots and normals."""
    v, f = build_bust_mesh()
    roots, normals = _build_scalp_roots(v, f, n_roots, seed)
    return {"vertices": v, "faces": f, "roots": roots, "root_normals": normals,
            "root_seed": np.int64(seed), "version": np.int64(BUST_VERSION)}


def save_asset(path=ASSET_PATH, **kw) -> Path:
    """Rebuild the asset and write it atomically (temp file + os.replace)."""
    path = Path(path)
    data = build_asset(**kw)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(tmp, **data)
    os.replace(tmp, path)
    return path


@functools.lru_cache(maxsize=1)
def _asset() -> Dict[str, np.ndarray]:
    if ASSET_PATH.exists():
        with np.load(ASSET_PATH) as z:
            data = {k: z[k] for k in z.files}
        if int(data.get("version", -1)) == BUST_VERSION:
            return data
    return build_asset()


@functools.lru_cache(maxsize=1)
def bust_arrays() -> Tuple[np.ndarray, np.ndarray]:
    """The bust mesh's ``(vertices (V,3) float64, faces (F,3) int64)``, read-only: the
    arrays of :func:`reference_bust` without building a ``trimesh.Trimesh`` (importing
    trimesh costs a fresh process about half a second; the job's renders need only these)."""
    a = _asset()
    v, f = a["vertices"].astype(np.float64), a["faces"].astype(np.int64)
    v.setflags(write=False)
    f.setflags(write=False)
    return v, f


@functools.lru_cache(maxsize=1)
def reference_bust():
    """The bust mesh (``trimesh.Trimesh``, world metres, outward normals, watertight).

    Loaded from the shipped asset (rebuilt in memory if missing). Cached: do not mutate."""
    import trimesh

    a = _asset()
    return trimesh.Trimesh(a["vertices"].astype(np.float64), a["faces"].astype(np.int64), process=False)


@functools.lru_cache(maxsize=8)
def _roots(n: int, seed: int) -> Tuple[np.ndarray, np.ndarray]:
    a = _asset()
    if n == len(a["roots"]) and seed == int(a["root_seed"]):
        return a["roots"], a["root_normals"]
    return _build_scalp_roots(a["vertices"], a["faces"], n, seed)


def scalp_roots(n: int = 10000, seed: int = 0) -> Tuple[np.ndarray, np.ndarray]:
    """``n`` evenly spaced (farthest-point) scalp points ``(roots (n,3) float32,
    normals (n,3) float32)``: on the surface (|sdf| < 0.1 mm), above the hairline, with
    outward unit normals. ``n=10000, seed=0`` comes from the shipped asset; others are
    computed (a few seconds) and cached. Returns copies."""
    n = int(n)
    if n < 1 or n > 200000:
        raise ValueError(f"scalp_roots: n must be in [1, 200000], got {n}")
    r, nr = _roots(n, int(seed))
    return r.copy(), nr.copy()


@functools.lru_cache(maxsize=3)
def _voxel_sdf(scale: int) -> np.ndarray:
    from kernels.grid import HairGrid

    grid = HairGrid(scale)
    d = np.asarray(bust_sdf(grid.voxel_centers().reshape(-1, 3))).reshape(grid.shape)
    d.setflags(write=False)
    return d


def voxel_sdf(grid) -> np.ndarray:
    """(D, H, W) signed distance (m, the dtype of :func:`bust_sdf`) of the bust at every voxel centre of ``grid``
    (negative inside the body); computed once per resolution and shared read-only."""
    return _voxel_sdf(int(grid.scale))


# ---------------------------------------------------------------- landmarks
def _ray_hit(origin, direction, t_max: float = 1.0) -> np.ndarray:
    """First hit of a ray with the analytic surface (sphere tracing + bisection)."""
    o = np.asarray(origin, np.float64)
    d = np.asarray(direction, np.float64)
    d = d / np.linalg.norm(d)
    t = 0.0
    for _ in range(2000):
        s = float(bust_sdf_reference((o + t * d)[None])[0])
        if s < 1e-7:
            break
        t += max(0.5 * s, 1e-5)
        if t > t_max:
            raise RuntimeError("landmark ray missed the bust")
    lo, hi = max(t - 1e-3, 0.0), t
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if bust_sdf_reference((o + mid * d)[None])[0] > 0:
            lo = mid
        else:
            hi = mid
    return o + hi * d


@functools.lru_cache(maxsize=1)
def _landmarks() -> Dict[str, np.ndarray]:
    front = (0.0, 0.0, -1.0)
    z0 = 0.4

    def face(x, y):
        return _ray_hit((x, y, z0), front)

    return {
        "eye_image_left": face(CX - 0.032, 1.71),
        "eye_image_right": face(CX + 0.032, 1.71),
        "nose_tip": face(CX, NOSE_CENTER[1]),
        "mouth": face(CX, 1.625),
        "chin": face(CX, 1.592),
        "forehead": face(CX, 1.76),
        "head_top": _ray_hit((HEAD_CENTER[0], 2.1, HEAD_CENTER[2]), (0.0, -1.0, 0.0)),
    }


def landmarks() -> Dict[str, np.ndarray]:
    """Face landmarks on the bust surface, world metres, (3,) float64 each:
    ``eye_image_left`` / ``eye_image_right`` (left/right as seen in the front-view image;
    63 mm apart at y = 1.71), ``nose_tip``, ``mouth``, ``chin``, ``forehead`` (at the
    hairline), ``head_top``."""
    return {k: v.copy() for k, v in _landmarks().items()}


# ---------------------------------------------------------------- warp views
@functools.lru_cache(maxsize=4)
def _warp_mesh(device: str):
    import warp as wp

    from kernels.interop import init

    init()
    v, f = bust_arrays()
    pts = wp.array(np.asarray(v, np.float32), dtype=wp.vec3, device=device)
    idx = wp.array(np.asarray(f, np.int32).reshape(-1), dtype=wp.int32, device=device)
    return wp.Mesh(points=pts, indices=idx)


def bust_warp_mesh(device="cpu"):
    """The bust as a ``warp.Mesh`` on ``device`` ("cpu", "cuda:0" or a torch device);
    cached per device (keeps its point/index arrays alive)."""
    from kernels.interop import warp_device

    return _warp_mesh(warp_device(device) if not isinstance(device, str) or device != "cpu" else "cpu")


@functools.lru_cache(maxsize=8)
def _depth_map(size: int, grid):
    from kernels.raster import render_mesh_depth

    depth, mask, _ = render_mesh_depth(bust_warp_mesh("cpu"), grid, size)
    return depth.cpu().numpy().astype(np.float32), mask.cpu().numpy().astype(bool)


def bust_depth_map(size: int = 256, grid=None) -> Tuple[np.ndarray, np.ndarray]:
    """Bust depth in the grid image frame: ``(depth (size,size) float32 in voxel units vz,
    D where no bust; mask (size,size) bool)``, one ray per pixel centre toward -z.
    Cached per (size, grid); returns copies."""
    from kernels.grid import HairGrid

    grid = HairGrid.default() if grid is None else grid
    size = grid.check_image_size(size)
    d, m = _depth_map(size, grid)
    return d.copy(), m.copy()
