"""Alembic ``.abc`` strands as ``OCurves`` laid out for Unreal Engine grooms.

Needs the optional ``alembic`` extra (PyPI ``alembic3d``, module ``alembic3d``).

Units: Unreal works in centimetres, so the writer's default is ``units="cm"``
(positions and widths are multiplied by 100); ``"m"`` and ``"mm"`` are the other choices.
The unit is recorded in the curves' user property ``hdhair_units``; the user property
``hdhair_checksum`` is the checksum marker of :mod:`.native` (files that carry it intact
are read in this process, every other file in a child process, so a crash or hang of the
Alembic library is a StrandFileError). Alembic itself
records no unit: Blender's importer reads 1 file unit as 1 m, so a centimetre file
needs the importer's Scale set to 0.01 (Unreal's groom importer reads centimetres
as they are).

Writer: one ``OCurves`` ``/hair/strands`` under an identity ``OXform`` ``/hair``
(Blender's importer applies its Scale option through the parent transform only): linear, non-periodic curves with **no basis**
(``kNoBasis``; a linear curve with a Bezier basis is built as Bezier curves by Blender),
standard vertex ``widths`` and the Unreal groom attributes (arbGeomParams):
``groom_width`` (float, vertex scope, file units), ``groom_guide`` (int16, uniform: 1
for guide curves), ``groom_group_id`` (int32, uniform), ``groom_color`` (color3f,
uniform, sRGB; only when ``color`` is given), ``groom_version_major = 1`` and
``groom_version_minor = 5`` (int16, constant). 1-point strands are stored as they are
(Unreal ignores them). With ``units="cm"`` a round trip is exact up to float32 rounding
of the x100 scaling (<= 1 ulp).

Reader: every ``ICurves`` in the archive, depth-first, with the transforms of its parent
``IXform`` objects applied (first sample; ``inheritsXforms`` honoured). Units: the
``hdhair_units`` property where the file records it ("file"); otherwise ``units`` when
given ("option"), else metres ("default", with a :class:`UserWarning` that says so and
whether the hair's size looks like centimetres or millimetres). Curve kinds: linear
curves are polylines (a basis they carry is reported in a warning: Blender would build
that basis's curves); Catmull-Rom curves (Blender writes its hair this way, as linear or
cubic) pass through their control points and are read as polylines through them, with
a warning; other cubic, variable-order (other than order 2) and periodic curves raise a
StrandFileError naming their type and basis.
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
    check_writable,
    file_size,
    make_strands,
    max_read_bytes,
    reader_errors,
)
from .errors import StrandFileError, require_module, require_spec

SCALE = {"m": 1.0, "cm": 100.0, "mm": 1000.0}  # file units per metre
DEFAULT_READ_UNITS = "m"
_MAGICS = (b"Ogawa", b"\x89HDF")


def _abc(what):
    require_module("alembic3d", what, "alembic")
    import imath
    from alembic3d import Abc, AbcGeom

    return Abc, AbcGeom, imath


def _units(units, path):
    if units not in SCALE:
        raise StrandFileError(path, f"units must be one of {sorted(SCALE)}, got {units!r}")
    return SCALE[units]


def _short_array(imath, values: np.ndarray):
    arr = imath.ShortArray(int(values.size))
    for i in np.nonzero(values)[0].tolist():
        arr[i] = int(values[i])
    return arr


def _color_array(imath, rgb: np.ndarray):
    arr = imath.C3fArray(len(rgb))
    for i, (r, g, b) in enumerate(rgb.tolist()):
        arr[i] = imath.Color3f(r, g, b)
    return arr


def save_alembic(strands: Strands, path, *, widths=None, guide=None, group_id=None, color=None,
                 units: str = "cm") -> None:
    """Write ``strands`` (metres) as an Unreal-ready Alembic groom (atomic).

    ``widths``: per-point (P,) or scalar hair width in metres (default
    :data:`~pipeline.io.attrs.DEFAULT_WIDTH`); ``guide``: (S,) bool, True for simulation
    guides; ``group_id``: (S,) ints or a scalar; ``color``: (S, 3) sRGB in [0, 1];
    ``units``: "cm" (default, Unreal), "m" or "mm".
    """
    Abc, G, imath = _abc("writing .abc")
    scale = _units(units, path)
    check_writable(strands, path)
    S = strands.num_strands
    groom = groom_arrays(strands, path, DEFAULT_WIDTH if widths is None else widths, guide,
                         0 if group_id is None else group_id, color)
    w = np.ascontiguousarray(groom.widths * scale, np.float32)
    g = np.zeros(S, np.int16) if groom.guide is None else groom.guide.astype(np.int16)
    pts = np.ascontiguousarray(strands.points.astype(np.float64) * scale, dtype=np.float32)
    if not np.isfinite(pts).all():
        raise StrandFileError(path, "coordinates overflow float32 after unit conversion")
    with atomic_path(path) as tmp:
        _write_archive(tmp, Abc, G, imath, strands, pts, w, g, groom, units)
        native.seal(tmp)  # after the archive is closed


def _write_archive(tmp, Abc, G, imath, strands, pts, w, g, groom, units) -> None:
    """The archive's objects and properties; returning closes and flushes it."""
    gid = groom.group_id
    archive = Abc.OArchive(tmp)
    xform = G.OXform(archive.getTop(), "hair")
    xform.getSchema().set(G.XformSample())  # identity; Blender applies its import Scale here
    curves = G.OCurves(xform, "strands")
    schema = curves.getSchema()
    V, U, C = G.GeometryScope.kVertexScope, G.GeometryScope.kUniformScope, G.GeometryScope.kConstantScope
    wsamp = G.OFloatGeomParamSample(imath.FloatArrayFromBuffer(w), V)
    schema.set(G.OCurvesSchemaSample(
        imath.V3fArrayFromBuffer(pts),
        imath.IntArrayFromBuffer(np.ascontiguousarray(strands.counts, np.int32)),
        G.CurveType.kLinear, G.CurvePeriodicity.kNonPeriodic, wsamp,
        G.OV2fGeomParamSample(), G.ON3fGeomParamSample(), G.BasisType.kNoBasis))
    arb = schema.getArbGeomParams()
    params = [
        (G.OFloatGeomParam, "groom_width", V, imath.FloatArrayFromBuffer(w), G.OFloatGeomParamSample),
        (G.OInt16GeomParam, "groom_guide", U, _short_array(imath, g), G.OInt16GeomParamSample),
        (G.OInt32GeomParam, "groom_group_id", U, imath.IntArrayFromBuffer(gid), G.OInt32GeomParamSample),
        (G.OInt16GeomParam, "groom_version_major", C, _short_array(imath, np.array([1])),
         G.OInt16GeomParamSample),
        (G.OInt16GeomParam, "groom_version_minor", C, _short_array(imath, np.array([5])),
         G.OInt16GeomParamSample),
    ]
    if groom.color is not None:
        params.append((G.OC3fGeomParam, "groom_color", U, _color_array(imath, groom.color),
                       G.OC3fGeomParamSample))
    keep = []
    for cls, name, scope, vals, samp in params:
        p = cls(arb, name, False, scope, 1)
        p.set(samp(vals, scope))
        keep.append(p)
    uprops = schema.getUserProperties()
    unit_prop = Abc.OStringProperty(uprops, "hdhair_units")
    unit_prop.setValue(units)
    mark_prop = Abc.OStringProperty(uprops, "hdhair_checksum")
    mark_prop.setValue(native.marker_placeholder())


def unit_hint(height: float) -> str:
    """A hint for a file read as metres whose hair is ``height`` tall: the unit that would
    make it 2 cm to 1.5 m tall, if metres do not ("" when metres do)."""
    if 0.02 <= height <= 1.5:
        return ""
    for u in ("cm", "mm"):
        if 0.02 <= height / SCALE[u] <= 1.5:
            return (f"; the hair is {height:.3g} m tall, which looks like {'centimetres' if u == 'cm' else 'millimetres'}: "
                    f"pass units='{u}' (hdhair --units {u})")
    return f"; the hair is {height:.3g} m tall"


@reader_errors("Alembic")
def load_alembic_file(path, units=None) -> Tuple[Strands, Dict]:
    """Read every ``ICurves`` (depth-first, parent transforms applied) -> ``(Strands in
    metres, attrs)``; attrs: ``widths`` (P,) metres (``groom_width``, else the standard
    widths), ``guide`` (S,) bool, ``group_id`` (S,) int32, ``color`` (S, 3) where the file
    holds them, ``units`` and ``units_source`` ("file", "option" or "default"). NaN or
    infinite points, widths or colours raise StrandFileError. Files this project did not
    write are parsed in a child process (:mod:`.native`)."""
    require_spec("alembic3d", "reading .abc", "alembic")
    size = file_size(path)
    if units is not None:
        _units(units, path)
    with open(path, "rb") as f:
        head = f.read(8)
    if size == 0:
        raise StrandFileError(path, "empty file")
    if not head.startswith(_MAGICS):
        raise StrandFileError(path, f"wrong magic {head[:5]!r} (not an Ogawa or HDF5 Alembic archive)")
    check_budget(path, size, f"the whole file ({size:,} bytes)")
    try:
        raw = native.read_raw("abc", path, max_read_bytes(path))
    except native.NativeReadError as exc:
        raise StrandFileError(path, exc.problem) from None
    parts, notes = raw["parts"], raw["meta"]["notes"]
    if not parts:
        raise StrandFileError(path, "no curves (ICurves) found")
    for p in parts:
        if p["units"] is not None and p["units"] not in SCALE:
            raise StrandFileError(path, f"{p['name']}: hdhair_units {p['units']!r} is not one of {sorted(SCALE)}")
        for key in ("widths", "color", "guide", "group_id"):
            if p[key] is not None:
                check_finite_values(p[key], f"{p['name']}: {key}", path)
    recorded = {p["units"] for p in parts}
    if None in recorded:
        source = "option" if units is not None else "default"
        assumed = units or DEFAULT_READ_UNITS
    else:
        source, assumed = "file", None
    for p in parts:
        p["units"] = p["units"] or assumed
        sc = _units(p["units"], path)
        p["pts"] = p["pts"] / sc
        if p["widths"] is not None:
            p["widths"] = p["widths"] / sc
    pts = np.concatenate([p["pts"] for p in parts])
    with np.errstate(over="ignore", invalid="ignore"):
        strands = make_strands(pts.astype(np.float32), np.concatenate([p["counts"] for p in parts]), path)
    for note in notes:
        warnings.warn(f"{os.fspath(path)}: {note}", UserWarning, stacklevel=3)
    if source == "default" and strands.num_points:
        warnings.warn(f"{os.fspath(path)}: the file records no units; read as metres (the default)"
                      + unit_hint(float(np.ptp(pts[:, 1]))), UserWarning, stacklevel=3)

    def cat(key, dtype):
        if any(p[key] is None for p in parts):
            return None
        return np.concatenate([p[key] for p in parts]).astype(dtype)

    with np.errstate(over="ignore", invalid="ignore"):
        attrs = {"widths": cat("widths", np.float32), "guide": cat("guide", np.float64),
                 "group_id": None, "units_source": source}
    if attrs["widths"] is not None:
        check_finite_values(attrs["widths"], "widths", path)
    gid = cat("group_id", np.float64)
    if gid is not None and (gid.size == 0 or (gid.min() >= -2**31 and gid.max() < 2**31)):
        attrs["group_id"] = gid.astype(np.int32)
    if attrs["guide"] is not None:
        attrs["guide"] = attrs["guide"] != 0
    color = cat("color", np.float32)
    if color is not None and (color.size == 0 or (color.min() >= 0 and color.max() <= 1)):
        attrs["color"] = color
    file_units = sorted({p["units"] for p in parts})
    attrs["units"] = file_units[0] if len(file_units) == 1 else file_units
    return strands, attrs


def load_alembic(path, units=None) -> Strands:
    return load_alembic_file(path, units)[0]
