"""Preview pictures of a run: strands over the bust from three sides, orientation-field
slices, and the strands drawn back onto the original photo.

All images are RGB uint8 written as PNG through :func:`save_png` (atomic).
"""
from __future__ import annotations

import threading
from pathlib import Path
from typing import Dict, Optional, Sequence

import cv2
import numpy as np
import torch

from kernels.grid import HairGrid
from kernels.strands import Strands
from pipeline.viewer.colors import default_strand_colors
from pipeline.viewer.colors import strand_id_colors as strand_colors  # noqa: F401  (one colour source with the viewer)

VIEWS = (("front", 0.0), ("side", -90.0), ("back", 180.0))


def save_png(path, rgb: np.ndarray) -> Path:
    """Write an RGB uint8 image atomically."""
    from pipeline.io.atomic import atomic_write

    ok, buf = cv2.imencode(".png", cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR))
    if not ok:
        raise OSError(f"could not encode {path} as PNG")
    with atomic_write(path) as f:
        f.write(buf.tobytes())
    return Path(path)


def _yaw_matrix(deg: float, center: np.ndarray) -> np.ndarray:
    a = np.radians(deg)
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    m = np.eye(4)
    m[:3, :3] = R
    m[:3, 3] = center - R @ center
    return m


def _bust_render(yaw: float, grid: HairGrid, size: int):
    """(depth (N,N), mask, shade (N,N)) of the reference bust turned by ``yaw`` degrees,
    read-only numpy arrays; made once per yaw, grid and size (the bust never changes)."""
    key = (float(yaw), grid.scale, tuple(grid.shape), float(grid.voxel_size), int(size))
    with _bust_lock:
        if key not in _bust_renders:
            out = _render_bust(yaw, grid, size)
            for a in out:
                a.setflags(write=False)
            _bust_renders[key] = out
        return _bust_renders[key]


_bust_renders: Dict[tuple, tuple] = {}
_bust_lock = threading.Lock()


def _render_bust(yaw: float, grid: HairGrid, size: int):
    import warp as wp

    from kernels.interop import init
    from kernels.raster import render_mesh_depth
    from pipeline.data.bust import bust_arrays, head_center

    init()
    verts, faces = bust_arrays()
    m = _yaw_matrix(yaw, np.asarray(head_center(), np.float64))
    v = (np.asarray(verts, np.float64) @ m[:3, :3].T + m[:3, 3]).astype(np.float32)
    wmesh = wp.Mesh(points=wp.array(v, dtype=wp.vec3, device="cpu"),
                    indices=wp.array(np.asarray(faces, np.int32).reshape(-1), dtype=wp.int32, device="cpu"))
    depth, mask, normal = render_mesh_depth(wmesh, grid, size)
    n = normal.cpu().numpy() if isinstance(normal, torch.Tensor) else np.asarray(normal)
    light = np.array([0.35, 0.45, 0.82])
    light /= np.linalg.norm(light)
    shade = 0.25 + 0.75 * np.clip(n @ light, 0, 1)
    tonp = lambda t: t.cpu().numpy() if isinstance(t, torch.Tensor) else np.asarray(t)
    return tonp(depth), tonp(mask).astype(bool), shade


def render_view(strands: Strands, yaw: float = 0.0, size: int = 512, grid: Optional[HairGrid] = None,
                colors: Optional[np.ndarray] = None, background=(245, 245, 245)) -> np.ndarray:
    """Strands over the bust seen from the front after turning both by ``yaw`` degrees about
    the vertical axis through the head centre. -> (size, size, 3) uint8."""
    from kernels.raster import rasterize_strands
    from pipeline.data.bust import head_center

    grid = grid or HairGrid.default()
    bdepth, bmask, bshade = _bust_render(yaw, grid, size)
    img = np.empty((size, size, 3), np.float32)
    img[:] = np.asarray(background, np.float32) / 255.0
    img[bmask] = (bshade[bmask, None] * np.array([0.80, 0.68, 0.60])).astype(np.float32)
    if strands.num_strands:
        s = strands.transformed(_yaw_matrix(yaw, np.asarray(head_center(), np.float64)))
        p, o = s.to_torch("cpu")
        r = rasterize_strands(p, o, grid, size)
        hm = r.mask.cpu().numpy().astype(bool)
        hd = r.depth.cpu().numpy()
        sid = r.strand_id.cpu().numpy()
        lum = r.luminance.cpu().numpy()
        vis = hm & (~bmask | (hd <= bdepth))
        cols = strand_colors(strands.num_strands) if colors is None else np.asarray(colors, np.float32)
        c = cols[np.clip(sid[vis], 0, len(cols) - 1)]
        img[vis] = c * (0.45 + 0.55 * np.clip(lum[vis], 0, 1))[:, None]
    return (np.clip(img, 0, 1) * 255).astype(np.uint8)


def _label(img: np.ndarray, text: str, color=(30, 30, 30)) -> np.ndarray:
    out = np.ascontiguousarray(img.copy())
    cv2.putText(out, text, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, color, 2, cv2.LINE_AA)
    return out


def views_sheet(strands: Strands, size: int = 512, grid: Optional[HairGrid] = None,
                views: Sequence = VIEWS, color: Optional[np.ndarray] = None) -> np.ndarray:
    """Front / side / back renders side by side, (size, 3*size, 3) uint8, in the viewer's
    default colouring (``color`` (S, 3) hair colour when given, else strand-id hues)."""
    cols = default_strand_colors(strands.num_strands, color)
    return np.concatenate([_label(render_view(strands, yaw, size, grid, cols), name)
                           for name, yaw in views], axis=1)


def field_slices(occupancy, orientation, grid: HairGrid, upscale: int = 3) -> np.ndarray:
    """Orientation field on three slices through the head centre (sagittal x, coronal z,
    axial y), coloured RGB = 0.5 + 0.5 * direction where occupied. -> uint8 image."""
    from pipeline.data.bust import head_center

    occ = occupancy.cpu().numpy() if isinstance(occupancy, torch.Tensor) else np.asarray(occupancy)
    ori = orientation.cpu().numpy() if isinstance(orientation, torch.Tensor) else np.asarray(orientation)
    ix, iy, iz = np.clip(grid.voxel_index(np.asarray(head_center(), np.float64)),
                         0, [grid.W - 1, grid.H - 1, grid.D - 1])
    col = lambda o, m: np.where(m[..., None] > 0, 0.5 + 0.5 * o, 0.08)
    sag = col(ori[:, :, ix].transpose(1, 0, 2), occ[:, :, ix].T)  # rows y, cols z (front at left)
    cor = col(ori[iz], occ[iz])  # rows y, cols x
    axi = col(ori[:, iy], occ[:, iy])  # rows z (front at top), cols x
    tiles = []
    for name, t in (("sagittal (x = head centre)", sag), ("coronal (z = head centre)", cor),
                    ("axial (y = head centre)", axi)):
        t = (np.clip(t, 0, 1) * 255).astype(np.uint8)
        t = cv2.resize(t, (t.shape[1] * upscale, t.shape[0] * upscale), interpolation=cv2.INTER_NEAREST)
        t = np.pad(t, ((0, grid.H * upscale - t.shape[0]), (0, 0), (0, 0)), constant_values=20)
        tiles.append(_label(t, name, (235, 235, 235)))
    return np.concatenate(tiles, axis=1)


def visible_points(points: np.ndarray, bust_depth: np.ndarray, grid: HairGrid, tol_voxels: float = 1.0) -> np.ndarray:
    """(P,) bool: world points (P,3) not hidden behind the bust as seen by the camera.

    ``bust_depth`` is the (S,S) bust depth in voxel units (``Preprocessed.bust_depth_256``,
    ``grid.D`` where the bust is absent); a point is hidden when it lies more than
    ``tol_voxels`` behind the bust surface at its pixel."""
    size = bust_depth.shape[0]
    q = grid.world_to_pixel(np.asarray(points, np.float64), size)
    ix = np.clip(np.floor(q[:, 0]).astype(np.int64), 0, size - 1)
    iy = np.clip(np.floor(q[:, 1]).astype(np.int64), 0, size - 1)
    return q[:, 2] <= bust_depth[iy, ix] + tol_voxels


def overlay_on_photo(strands: Strands, inputs, max_strands: int = 3000, seed: int = 0,
                     colors: Optional[np.ndarray] = None) -> np.ndarray:
    """The strands projected into the original photo through the inverse alignment; the
    parts hidden behind the head and body (``inputs.bust_depth_256``) are not drawn.
    ``colors`` (S,3) sRGB in [0,1] per strand, default distinct hues."""
    photo = np.ascontiguousarray(inputs.photo.copy())
    grid = HairGrid.default()
    if strands.num_strands == 0:
        return photo
    rng = np.random.default_rng(seed)
    idx = np.arange(strands.num_strands)
    if len(idx) > max_strands:
        idx = np.sort(rng.choice(idx, max_strands, replace=False))
    sub = strands.subset(idx)
    q = grid.world_to_pixel(sub.points.astype(np.float64), 256)[:, :2]
    xy = np.asarray(inputs.to_photo(q), np.float64)
    vis = visible_points(sub.points, np.asarray(inputs.bust_depth_256, np.float64), grid)
    cols = strand_colors(strands.num_strands) if colors is None else np.asarray(colors, np.float32)
    cols = (cols[idx] * 255).astype(int)
    scale = max(1, int(round(max(photo.shape[:2]) / 512)))
    for k in range(sub.num_strands):
        a, b = int(sub.offsets[k]), int(sub.offsets[k + 1])
        v = vis[a:b]
        # runs of consecutive visible points; each run of 2+ points is one polyline
        edges = np.flatnonzero(np.diff(np.concatenate([[0], v.astype(np.int8), [0]])))
        for r0, r1 in zip(edges[0::2], edges[1::2]):
            if r1 - r0 < 2:
                continue
            pts = np.round(xy[a + r0:a + r1] * 4).astype(np.int32).reshape(-1, 1, 2)  # 2 fractional bits
            cv2.polylines(photo, [pts], False, tuple(int(c) for c in cols[k]), scale, cv2.LINE_AA, shift=2)
    return photo


def write_previews(result, out_dir: Path) -> Dict[str, Path]:
    """Write ``preview_views.png``, ``preview_fields.png`` and ``preview_photo.png``."""
    out_dir = Path(out_dir)
    groom = getattr(result, "groom", None)
    cols = groom.color if groom is not None else None  # the photo's hair colour per strand (views)
    files = {
        "preview_views.png": save_png(out_dir / "preview_views.png", views_sheet(result.strands, color=cols)),
        "preview_fields.png": save_png(out_dir / "preview_fields.png",
                                       field_slices(result.occupancy, result.orientation, result.grid)),
        "preview_photo.png": save_png(out_dir / "preview_photo.png", overlay_on_photo(result.strands, result.inputs)),
    }
    return files
