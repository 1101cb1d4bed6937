"""Contact sheet: one row per hairstyle with its luminance render (over the shaded bust),
hair mask and 2-D orientation colour map (hue = 2 x undirected angle of dir2d); optionally
a side view (hair and bust turned 90 degrees about the vertical axis through the head
centre, face to the right: ponytails, buns and braids show there) and the photo-like
render (:func:`pipeline.data.synth_render.photo_render`)."""
from __future__ import annotations

import functools
import json
import os
import tempfile
from pathlib import Path
from typing import Dict, Optional, Sequence, Union

import cv2
import numpy as np

from kernels.grid import HairGrid
from kernels.strands import Strands

PANEL = 256


def _panels_from_strands(strands: Strands, grid: HairGrid):
    from kernels.raster import rasterize_strands
    from pipeline.data.bust import bust_depth_map

    bd, _ = bust_depth_map(PANEL, grid)
    pts, off = strands.to_torch("cpu")
    r = rasterize_strands(pts, off, grid, PANEL, occluder_depth=bd)
    return r.luminance.numpy(), r.mask.numpy(), r.dir2d.numpy()


def _panels_from_sample(s: Dict[str, np.ndarray]):
    lum = cv2.resize(s["luminance_512"].astype(np.float32), (PANEL, PANEL), interpolation=cv2.INTER_AREA)
    return lum, s["mask_256"].astype(bool), s["dir2d_256"].astype(np.float32)


def _bust_shading(grid: HairGrid) -> np.ndarray:

    from kernels.raster import render_mesh_depth, shade_mesh
    from pipeline.data.bust import bust_warp_mesh

    _, m, n = render_mesh_depth(bust_warp_mesh("cpu"), grid, PANEL)
    return (shade_mesh(n, m).numpy() * 0.55).astype(np.float32)


def _side_rotation() -> np.ndarray:
    a = 0.5 * np.pi  # +z (the face) turns toward +x (the image's right)
    return np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])


@functools.lru_cache(maxsize=2)
def _side_bust(grid: HairGrid):
    """(depth (PANEL, PANEL) vz, shading (PANEL, PANEL)) of the bust seen from the side."""
    import warp as wp

    from kernels.interop import init
    from kernels.raster import render_mesh_depth, shade_mesh
    from pipeline.data.bust import head_center, reference_bust

    init()
    m = reference_bust()
    c = head_center()
    v = (np.asarray(m.vertices, np.float64) - c) @ _side_rotation().T + c
    pts = wp.array(v.astype(np.float32), dtype=wp.vec3, device="cpu")
    idx = wp.array(np.asarray(m.faces, np.int32).reshape(-1), dtype=wp.int32, device="cpu")
    mesh = wp.Mesh(points=pts, indices=idx)
    depth, mask, normal = render_mesh_depth(mesh, grid, PANEL)
    return depth.numpy(), (shade_mesh(normal, mask).numpy() * 0.55).astype(np.float32)


def _side_panel(strands: Strands, grid: HairGrid) -> np.ndarray:
    from kernels.raster import rasterize_strands
    from pipeline.data.bust import head_center

    depth, shade = _side_bust(grid)
    s = strands.similarity(rotation=_side_rotation(), center=head_center())
    pts, off = s.to_torch("cpu")
    r = rasterize_strands(pts, off, grid, PANEL, occluder_depth=depth)
    img = np.where(r.mask.numpy(), r.luminance.numpy(), shade)
    return cv2.cvtColor((np.clip(img, 0, 1) * 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)


def _photo_panel(strands: Strands, grid: HairGrid, meta: Dict, index: int) -> np.ndarray:
    from pipeline.data.synth_render import photo_render

    seed = int(meta.get("seed", index))
    rgb, _ = photo_render(strands.points, strands.offsets, grid, PANEL, seed=seed,
                          light_dir=meta.get("light_dir"), appearance=meta.get("appearance"))
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)


def _orientation_rgb(dir2d: np.ndarray, mask: np.ndarray) -> np.ndarray:
    theta = np.mod(np.arctan2(dir2d[..., 1], dir2d[..., 0]), np.pi)
    hsv = np.zeros(mask.shape + (3,), np.uint8)
    hsv[..., 0] = (theta / np.pi * 180).astype(np.uint8) % 180  # OpenCV hue in [0, 180)
    hsv[..., 1] = 255
    hsv[..., 2] = mask.astype(np.uint8) * 255
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)


def contact_sheet(samples_or_strands: Sequence[Union[Strands, Dict[str, np.ndarray]]], path,
                  labels: Optional[Sequence[str]] = None, grid: Optional[HairGrid] = None,
                  side_view: bool = False, photo: bool = False) -> Path:
    """Write a PNG (atomic) with one row (luminance | mask | orientation [| side view]
    [| photo-like render]) per item, 256 px panels.

    Items are :class:`Strands` (rendered here at 256) or sample dicts from
    :func:`pipeline.data.dataset.build_sample` / ``load_sample`` (labels default to the
    sample's style; the side view and photo panels use the sample's strands, and the
    photo panel its seed, light and appearance when it was built with ``render="photo"``).
    Returns the path."""
    items = list(samples_or_strands)
    if not items:
        raise ValueError("contact_sheet: nothing to draw")
    if labels is not None and len(labels) != len(items):
        raise ValueError(f"contact_sheet: {len(labels)} labels for {len(items)} items")
    grid = HairGrid.default() if grid is None else grid
    bust = _bust_shading(grid)
    rows = []
    for i, it in enumerate(items):
        if isinstance(it, Strands):
            lum, mask, d2 = _panels_from_strands(it, grid)
            label = labels[i] if labels else f"#{i}"
        elif isinstance(it, dict):
            lum, mask, d2 = _panels_from_sample(it)
            style = json.loads(str(it["meta"])).get("style") if "meta" in it else None
            label = labels[i] if labels else (style or f"#{i}")
        else:
            raise TypeError(f"contact_sheet: item {i} is {type(it).__name__}, not Strands or a sample dict")
        img = np.where(mask, lum, bust)
        a = cv2.cvtColor((np.clip(img, 0, 1) * 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)
        b = cv2.cvtColor(mask.astype(np.uint8) * 255, cv2.COLOR_GRAY2BGR)
        c = _orientation_rgb(d2, mask)
        panels = [a, b, c]
        if side_view or photo:
            if isinstance(it, Strands):
                strands, meta = it, {}
            else:
                if "strands_points" not in it or "strands_offsets" not in it:
                    raise ValueError(f"contact_sheet: item {i} has no strands for the side view / photo panels")
                strands = Strands(it["strands_points"], it["strands_offsets"])
                meta = json.loads(str(it["meta"])) if "meta" in it else {}
            if side_view:
                panels.append(_side_panel(strands, grid))
            if photo:
                panels.append(_photo_panel(strands, grid, meta, i))
        row = np.concatenate(panels, axis=1)
        cv2.putText(row, label, (6, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 220, 255), 1, cv2.LINE_AA)
        rows.append(row)
    sheet = np.concatenate(rows, axis=0)
    ok, buf = cv2.imencode(".png", sheet)
    if not ok:
        raise RuntimeError("contact_sheet: PNG encoding failed")
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".tmp.png", dir=path.parent)
    with os.fdopen(fd, "wb") as f:
        f.write(buf.tobytes())
    os.chmod(tmp, 0o644)  # mkstemp makes 0600
    os.replace(tmp, path)
    return path
