"""USD ``BasisCurves`` strands (``.usda`` text, ``.usdc``/``.usd`` binary crate).

Needs the optional ``usd`` extra (``usd-core``, module ``pxr``).

Writer: one prim ``/Hair/Strands`` of type BasisCurves under an Xform ``/Hair`` (the
default prim): ``type = linear``, ``wrap = nonperiodic``, ``curveVertexCounts``,
``points`` (float3, metres), ``widths`` (vertex interpolation, metres; default
:data:`DEFAULT_WIDTH`), stage ``upAxis = Y`` and ``metersPerUnit = 1``. Curve vertex
counts are stored as they are: 1-point (and 0-point) strands round-trip exactly but
are not valid linear curves, so renderers skip them.

The layer's ``customLayerData`` holds ``hdhair`` = a checksum marker
(:mod:`.native`): files that carry it intact are read in this process, every other file
in a child process, so a crash or hang of the USD library is a StrandFileError.

Reader: every BasisCurves prim on the stage, in traversal order, with its
local-to-world transform and ``metersPerUnit`` applied (a Z-up stage is rotated to Y-up);
a stage that records no ``metersPerUnit`` is read in USD's fallback unit (centimetres)
unless ``units`` says otherwise, and attrs say which. Linear curves are read as
polylines; pinned Catmull-Rom curves (Blender's export) pass through their control
points and are read as polylines through them, with a warning; other cubic and periodic
curves raise a StrandFileError that names their basis.
"""
from __future__ import annotations

import os
import warnings
from typing import Dict, Tuple

import numpy as np

from kernels.strands import Strands

from . import native
from .atomic import atomic_path
from .attrs import DEFAULT_WIDTH, groom_arrays
from .checks import (
    check_budget,
    check_finite_values,
    check_meters_per_unit,
    check_writable,
    file_size,
    make_strands,
    max_read_bytes,
    reader_errors,
)
from .errors import StrandFileError, require_module, require_spec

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
    stage.GetRootLayer().customLayerData = {"hdhair": native.marker_placeholder()}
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
        native.seal(tmp)


_UNITS_M = {"m": 1.0, "cm": 0.01, "mm": 0.001}


@reader_errors("USD")
def load_usd_file(path, units=None) -> Tuple[Strands, Dict]:
    """Read every linear BasisCurves prim -> ``(Strands in metres, attrs)``.

    attrs: ``widths`` (P,) metres (None when a prim has no per-vertex widths), ``color``
    (S, 3) from ``displayColor``, ``guide`` / ``group_id`` (S,) from the ``groom_guide`` /
    ``groom_group_id`` primvars (where every prim has them), ``units`` and
    ``units_source`` ("file": the stage's ``metersPerUnit``; "option": ``units`` ("m",
    "cm", "mm") for a stage that records none; "default": USD's fallback, centimetres).
    Cubic curves other than pinned Catmull-Rom, and periodic curves, raise
    StrandFileError (they are not polylines); so do a ``metersPerUnit`` that is not finite
    and > 0, and NaN or infinite points, widths or colours. Files this project did not
    write are parsed in a child process (:mod:`.native`)."""
    ext = os.path.splitext(os.fspath(path))[1]
    require_spec("pxr", f"reading {ext}", "usd")
    size = file_size(path)
    if units is not None and units not in _UNITS_M:
        raise StrandFileError(path, f"units must be one of {sorted(_UNITS_M)}, got {units!r}")
    check_budget(path, size, f"the whole file ({size:,} bytes)")
    try:
        raw = native.read_raw("usd", path, max_read_bytes(path))
    except native.NativeReadError as exc:
        raise StrandFileError(path, exc.problem) from None
    meta, parts = raw["meta"], raw["parts"]
    if meta["mpu_authored"]:
        mpu, source = check_meters_per_unit(meta["mpu"], path), "file"
    elif units is not None:
        mpu, source = _UNITS_M[units], "option"
    else:
        mpu, source = check_meters_per_unit(meta["mpu"], path), "default"
    for note in meta["notes"]:
        warnings.warn(f"{os.fspath(path)}: {note}", UserWarning, stacklevel=3)
    if not parts:
        raise StrandFileError(path, "no BasisCurves prim found")
    for part in parts:
        for key in ("widths", "color", "guide", "group_id"):
            if part[key] is not None:
                check_finite_values(part[key], f"{part['name']}: {key}", path)
    pts = np.concatenate([p["pts"] for p in parts]) * mpu
    if meta["zup"]:
        pts = np.stack([pts[:, 0], pts[:, 2], -pts[:, 1]], axis=1)
    with np.errstate(over="ignore", invalid="ignore"):
        strands = make_strands(pts.astype(np.float32), np.concatenate([p["counts"] for p in parts]), path)
    have_widths = all(p["widths"] is not None for p in parts)
    widths = None
    if have_widths:
        with np.errstate(over="ignore", invalid="ignore"):
            widths = (np.concatenate([p["widths"] for p in parts]) * mpu).astype(np.float32)
        check_finite_values(widths, "widths", path)
    attrs = {"widths": widths, "units": {v: k for k, v in _UNITS_M.items()}.get(mpu, f"{mpu:g} m"),
             "units_source": source}
    for key in ("color", "guide", "group_id"):
        if all(p[key] is not None for p in parts):
            a = np.concatenate([p[key] for p in parts])
            if key == "color" and (a.size == 0 or (a.min() >= 0 and a.max() <= 1)):
                attrs[key] = a.astype(np.float32)
            elif key == "guide":
                attrs[key] = a != 0
            elif key == "group_id" and (a.size == 0 or (a.min() >= -2**31 and a.max() < 2**31)):
                attrs[key] = a.astype(np.int32)
    return strands, attrs


def load_usd(path, units=None) -> Strands:
    return load_usd_file(path, units)[0]
