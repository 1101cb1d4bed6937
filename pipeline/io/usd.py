"""USD ``BasisCurves`` strands (``.usda`` text, ``.usdc``/``.usd`` binary crate).

Needs the optional ``usd`` extra (``usd-core``, module ``pxr``).

Writer: one prim ``/Hair/Strands`` of type BasisCurves under an Xform ``/Hair`` (the
default prim): ``type = linear``, ``wrap = nonperiodic``, ``curveVertexCounts``,
``points`` (float3, metres), ``widths`` (vertex interpolation, metres; default
:data:`DEFAULT_WIDTH`), stage ``upAxis = Y`` and ``metersPerUnit = 1``. Curve vertex
counts are stored as they are: 1-point (and 0-point) strands round-trip exactly but
are not valid linear curves, so renderers skip them.

Reader: every BasisCurves prim on the stage, in traversal order, with its
local-to-world transform and ``metersPerUnit`` applied (a Z-up stage is rotated to Y-up).
"""
from __future__ import annotations

import os
import re
from typing import Dict, Tuple

import numpy as np

from kernels.strands import Strands

from .atomic import atomic_path
from .checks import check_writable, file_size, make_strands, per_point
from .errors import StrandFileError, require_module

DEFAULT_WIDTH = 1e-4  # metres (a human hair is ~50-100 micrometres thick)
EXTENSIONS = (".usda", ".usdc", ".usd")


def _pxr(what):
    require_module("pxr", what, "usd")
    from pxr import Gf, Sdf, Usd, UsdGeom, Vt  # noqa: F401

    return Usd, UsdGeom, Vt, Sdf, Gf


def save_usd(strands: Strands, path, widths=None, prim_path: str = "/Hair/Strands") -> None:
    """Write BasisCurves to ``path`` (.usda/.usdc/.usd; atomic). ``widths``: per-point
    (P,) or a scalar, metres."""
    ext = os.path.splitext(os.fspath(path))[1].lower()
    if ext not in EXTENSIONS:
        raise StrandFileError(path, f"USD extension must be one of {EXTENSIONS}, got {ext!r}")
    Usd, UsdGeom, Vt, Sdf, _ = _pxr(f"writing {ext}")
    check_writable(strands, path)
    w = per_point(DEFAULT_WIDTH if widths is None else widths, strands, "widths", path)
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    parent = Sdf.Path(prim_path).GetParentPath()
    root = UsdGeom.Xform.Define(stage, parent)
    stage.SetDefaultPrim(root.GetPrim())
    curves = UsdGeom.BasisCurves.Define(stage, prim_path)
    curves.CreateTypeAttr(UsdGeom.Tokens.linear)
    curves.CreateWrapAttr(UsdGeom.Tokens.nonperiodic)
    curves.CreateCurveVertexCountsAttr(Vt.IntArray.FromNumpy(strands.counts.astype(np.int32)))
    curves.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(strands.points))
    curves.CreateWidthsAttr(Vt.FloatArray.FromNumpy(w))
    curves.SetWidthsInterpolation(UsdGeom.Tokens.vertex)
    if strands.num_points:
        bb = strands.bbox()
        curves.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(bb))
    with atomic_path(path) as tmp:
        if not stage.GetRootLayer().Export(tmp):
            raise StrandFileError(path, "USD failed to write the layer")


def load_usd_file(path) -> Tuple[Strands, Dict]:
    """Read every BasisCurves prim -> ``(Strands, attrs)`` with ``attrs["widths"]`` (P,)
    in metres (or None when a prim has no per-vertex widths)."""
    Usd, UsdGeom, Vt, Sdf, Gf = _pxr(f"reading {os.path.splitext(os.fspath(path))[1]}")
    file_size(path)
    spath = os.fspath(path)
    try:
        stage = Usd.Stage.Open(spath, Usd.Stage.LoadAll)
    except Exception as exc:  # pxr raises Tf.ErrorException
        m = re.findall(r"'([^']+)'", str(exc))
        raise StrandFileError(path, f"not a readable USD file ({m[-1] if m else 'USD error'})") from exc
    if stage is None:
        raise StrandFileError(path, "not a readable USD file")
    mpu = float(UsdGeom.GetStageMetersPerUnit(stage))
    zup = UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    pts_all, counts_all, widths_all = [], [], []
    have_widths = True
    cache = UsdGeom.XformCache()
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.BasisCurves):
            continue
        c = UsdGeom.BasisCurves(prim)
        counts = np.asarray(c.GetCurveVertexCountsAttr().Get() or [], np.int64)
        pts = np.asarray(c.GetPointsAttr().Get() or [], np.float64).reshape(-1, 3)
        if counts.size and counts.min() < 0:
            raise StrandFileError(path, f"{prim.GetPath()}: negative curveVertexCounts")
        if int(counts.sum()) != len(pts):
            raise StrandFileError(path, f"{prim.GetPath()}: curveVertexCounts add up to {int(counts.sum())} "
                                        f"but there are {len(pts)} points")
        m = np.array(cache.GetLocalToWorldTransform(prim), np.float64)  # row-vector convention
        pts = pts @ m[:3, :3] + m[3, :3]
        w = c.GetWidthsAttr().Get()
        if w is not None and len(w) == len(pts) and c.GetWidthsInterpolation() == UsdGeom.Tokens.vertex:
            widths_all.append(np.asarray(w, np.float64))
        else:
            have_widths = False
        pts_all.append(pts)
        counts_all.append(counts)
    if not counts_all:
        raise StrandFileError(path, "no BasisCurves prim found")
    pts = np.concatenate(pts_all) * mpu
    if zup:
        pts = np.stack([pts[:, 0], pts[:, 2], -pts[:, 1]], axis=1)
    strands = make_strands(pts.astype(np.float32), np.concatenate(counts_all), path)
    widths = (np.concatenate(widths_all) * mpu).astype(np.float32) if have_widths else None
    return strands, {"widths": widths}


def load_usd(path) -> Strands:
    return load_usd_file(path)[0]
