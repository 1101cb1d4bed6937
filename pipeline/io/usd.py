"""USD ``BasisCurves`` strands (``.usda`` text, ``.usdc``/``.usd`` binary crate).

Needs the optional ``usd`` extra (``usd-core``, module ``pxr``).

Writer: one prim ``/Hair/Strands`` of type BasisCurves under an Xform ``/Hair`` (the
default prim): ``type = linear``, ``wrap = nonperiodic``, ``curveVertexCounts``,
``points`` (float3, metres), ``widths`` (vertex interpolation, metres; default
:data:`DEFAULT_WIDTH`), stage ``upAxis = Y`` and ``metersPerUnit = 1``. Curve vertex
counts are stored as they are: 1-point (and 0-point) strands round-trip exactly but
are not valid linear curves, so renderers skip them.

Reader: every BasisCurves prim on the stage, in traversal order, with its
local-to-world transform and ``metersPerUnit`` applied (a Z-up stage is rotated to Y-up);
a stage that records no ``metersPerUnit`` is read in USD's fallback unit (centimetres)
unless ``units`` says otherwise, and attrs say which. Only linear, non-periodic curves
are read: cubic curves raise a StrandFileError that names their basis.
"""
from __future__ import annotations

import os
import re
from typing import Dict, Tuple

import numpy as np

from kernels.strands import Strands

from .atomic import atomic_path
from .attrs import DEFAULT_WIDTH, groom_arrays, per_strand_from_points
from .checks import check_writable, file_size, make_strands
from .errors import StrandFileError, require_module

EXTENSIONS = (".usda", ".usdc", ".usd")


def _pxr(what):
    require_module("pxr", what, "usd")
    from pxr import Gf, Sdf, Usd, UsdGeom, Vt  # noqa: F401

    return Usd, UsdGeom, Vt, Sdf, Gf


def save_usd(strands: Strands, path, *, widths=None, guide=None, group_id=None, color=None,
             prim_path: str = "/Hair/Strands") -> None:
    """Write BasisCurves to ``path`` (.usda/.usdc/.usd; atomic). ``widths``: per-point
    (P,) or a scalar, metres (default :data:`DEFAULT_WIDTH`); ``color`` (S, 3) ->
    ``primvars:displayColor`` (uniform); ``guide`` / ``group_id`` (S,) -> uniform int
    primvars ``groom_guide`` / ``groom_group_id``. The extent is the points' box grown by
    half the largest width."""
    ext = os.path.splitext(os.fspath(path))[1].lower()
    if ext not in EXTENSIONS:
        raise StrandFileError(path, f"USD extension must be one of {EXTENSIONS}, got {ext!r}")
    Usd, UsdGeom, Vt, Sdf, _ = _pxr(f"writing {ext}")
    check_writable(strands, path)
    groom = groom_arrays(strands, path, DEFAULT_WIDTH if widths is None else widths, guide, group_id, color)
    w = groom.widths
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
        half = float(w.max()) / 2 if w.size else 0.0
        bb = strands.bbox().astype(np.float64) + np.array([[-half], [half]])
        curves.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(bb.astype(np.float32)))
    pv = UsdGeom.PrimvarsAPI(curves.GetPrim())
    if groom.color is not None:
        dc = curves.CreateDisplayColorPrimvar(UsdGeom.Tokens.uniform)
        dc.Set(Vt.Vec3fArray.FromNumpy(groom.color))
    for name, vals in (("groom_guide", groom.guide), ("groom_group_id", groom.group_id)):
        if vals is not None:
            p = pv.CreatePrimvar(name, Sdf.ValueTypeNames.IntArray, UsdGeom.Tokens.uniform)
            p.Set(Vt.IntArray.FromNumpy(vals.astype(np.int32)))
    with atomic_path(path) as tmp:
        if not stage.GetRootLayer().Export(tmp):
            raise StrandFileError(path, "USD failed to write the layer")


_UNITS_M = {"m": 1.0, "cm": 0.01, "mm": 0.001}


def _per_strand(primvar, strands_counts, S, P, UsdGeom, width):
    """A primvar's values as (S, ...) per strand, or None (missing, per-point values that
    differ within a strand, or a size that fits no interpolation)."""
    if not primvar or not primvar.HasAuthoredValue():
        return None
    vals = np.asarray(primvar.ComputeFlattened(), np.float64)
    vals = vals.reshape(-1, width) if width > 1 else vals.reshape(-1)
    interp = primvar.GetInterpolation()
    if interp == UsdGeom.Tokens.constant and len(vals) == 1:
        return np.repeat(vals, S, axis=0)
    if interp == UsdGeom.Tokens.uniform and len(vals) == S:
        return vals
    if interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying) and len(vals) == P:
        tmp = Strands(np.zeros((P, 3), np.float32), np.concatenate([[0], np.cumsum(strands_counts)]))
        return per_strand_from_points(vals, tmp)
    return None


def load_usd_file(path, units=None) -> Tuple[Strands, Dict]:
    """Read every linear BasisCurves prim -> ``(Strands in metres, attrs)``.

    attrs: ``widths`` (P,) metres (None when a prim has no per-vertex widths), ``color``
    (S, 3) from ``displayColor``, ``guide`` / ``group_id`` (S,) from the ``groom_guide`` /
    ``groom_group_id`` primvars (where every prim has them), ``units`` and
    ``units_source`` ("file": the stage's ``metersPerUnit``; "option": ``units`` ("m",
    "cm", "mm") for a stage that records none; "default": USD's fallback, centimetres).
    Cubic or periodic curves raise StrandFileError (they are not polylines)."""
    Usd, UsdGeom, Vt, Sdf, Gf = _pxr(f"reading {os.path.splitext(os.fspath(path))[1]}")
    file_size(path)
    if units is not None and units not in _UNITS_M:
        raise StrandFileError(path, f"units must be one of {sorted(_UNITS_M)}, got {units!r}")
    spath = os.fspath(path)
    try:
        stage = Usd.Stage.Open(spath, Usd.Stage.LoadAll)
    except Exception as exc:  # pxr raises Tf.ErrorException
        m = re.findall(r"'([^']+)'", str(exc))
        raise StrandFileError(path, f"not a readable USD file ({m[-1] if m else 'USD error'})") from exc
    if stage is None:
        raise StrandFileError(path, "not a readable USD file")
    if stage.HasAuthoredMetadata("metersPerUnit"):
        mpu, source = float(UsdGeom.GetStageMetersPerUnit(stage)), "file"
    elif units is not None:
        mpu, source = _UNITS_M[units], "option"
    else:
        mpu, source = float(UsdGeom.GetStageMetersPerUnit(stage)), "default"
    zup = UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    pts_all, counts_all, widths_all = [], [], []
    per = {"color": [], "guide": [], "group_id": []}
    have_widths = True
    cache = UsdGeom.XformCache()
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.BasisCurves):
            continue
        c = UsdGeom.BasisCurves(prim)
        ctype, wrap = c.GetTypeAttr().Get(), c.GetWrapAttr().Get()
        if ctype != UsdGeom.Tokens.linear:
            raise StrandFileError(path, f"{prim.GetPath()}: {ctype} curves (basis {c.GetBasisAttr().Get()}); "
                                        "only linear curves (polylines) can be read as strands")
        if wrap == UsdGeom.Tokens.periodic:
            raise StrandFileError(path, f"{prim.GetPath()}: periodic (closed) curves are not strands")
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
            # a width is a length: scaled by the transform's mean axis scale
            widths_all.append(np.asarray(w, np.float64) * abs(np.linalg.det(m[:3, :3])) ** (1 / 3))
        else:
            have_widths = False
        pv = UsdGeom.PrimvarsAPI(prim)
        S, P = counts.size, len(pts)
        per["color"].append(_per_strand(c.GetDisplayColorPrimvar(), counts, S, P, UsdGeom, 3))
        per["guide"].append(_per_strand(pv.GetPrimvar("groom_guide"), counts, S, P, UsdGeom, 1))
        per["group_id"].append(_per_strand(pv.GetPrimvar("groom_group_id"), counts, S, P, UsdGeom, 1))
        pts_all.append(pts)
        counts_all.append(counts)
    if not counts_all:
        raise StrandFileError(path, "no BasisCurves prim found")
    pts = np.concatenate(pts_all) * mpu
    if zup:
        pts = np.stack([pts[:, 0], pts[:, 2], -pts[:, 1]], axis=1)
    strands = make_strands(pts.astype(np.float32), np.concatenate(counts_all), path)
    widths = (np.concatenate(widths_all) * mpu).astype(np.float32) if have_widths else None
    attrs = {"widths": widths, "units": {v: k for k, v in _UNITS_M.items()}.get(mpu, f"{mpu:g} m"),
             "units_source": source}
    for key, parts in per.items():
        if parts and all(p is not None for p in parts):
            a = np.concatenate(parts)
            if key == "color" and (a.size == 0 or (a.min() >= 0 and a.max() <= 1)):
                attrs[key] = a.astype(np.float32)
            elif key == "guide":
                attrs[key] = a != 0
            elif key == "group_id":
                attrs[key] = a.astype(np.int32)
    return strands, attrs


def load_usd(path, units=None) -> Strands:
    return load_usd_file(path, units)[0]
