"""Alembic ``.abc`` strands as ``OCurves`` laid out for Unreal Engine grooms.

Needs the optional ``alembic`` extra (PyPI ``alembic3d``, module ``alembic3d``).

Units: Unreal works in centimetres, so the writer's default is ``units="cm"``
(positions and widths are multiplied by 100); ``"m"`` and ``"mm"`` are the other choices.
The unit is recorded in the curves' user property ``hdhair_units``. Alembic itself
records no unit: Blender's importer reads 1 file unit as 1 m, so a centimetre file
needs the importer's Scale set to 0.01 (Unreal's groom importer reads centimetres
as they are).

Writer, per ``OCurves`` (``/hair``): linear, non-periodic curves with **no basis**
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
whether the hair's size looks like centimetres). Linear curves of any basis are
polylines; cubic, variable-order (other than order 2) and periodic curves raise a
StrandFileError naming their type and basis.
"""
from __future__ import annotations

import os
import warnings
from typing import Dict, Tuple

import numpy as np

from kernels.strands import Strands

from .atomic import atomic_path
from .attrs import DEFAULT_WIDTH, groom_arrays, per_strand_from_points
from .checks import check_writable, file_size, make_strands
from .errors import StrandFileError, require_module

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
    gid = groom.group_id
    pts = np.ascontiguousarray(strands.points.astype(np.float64) * scale, dtype=np.float32)
    if not np.isfinite(pts).all():
        raise StrandFileError(path, "coordinates overflow float32 after unit conversion")
    with atomic_path(path) as tmp:
        archive = Abc.OArchive(tmp)
        curves = G.OCurves(archive.getTop(), "hair")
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
        unit_prop = Abc.OStringProperty(schema.getUserProperties(), "hdhair_units")
        unit_prop.setValue(units)
        del keep, unit_prop, arb, schema, curves, archive  # closes and flushes the archive


def _matrix(m) -> np.ndarray:
    """Imath M44d -> (4, 4) float64 (row-vector convention: p' = p @ M)."""
    return np.array([[m[i][j] for j in range(4)] for i in range(4)], np.float64)


def _prop_names(props):
    return [props.getPropertyHeader(i).getName() for i in range(props.getNumProperties())] \
        if props.valid() else []


def _expanded(G, cls, arb, name, n_strands, n_points, width=1):
    """An arbGeomParam as per-point (P, ...) and per-strand (S, ...) arrays (either may be
    None: per-point values only exist for vertex scope)."""
    p = cls(arb, name)
    vals = np.array(p.getExpandedValue().getVals(), np.float64)
    vals = vals.reshape(-1, width) if width > 1 else vals.reshape(-1)
    if len(vals) == 1 and n_strands != 1:
        vals = np.repeat(vals, n_strands, axis=0)
    return vals


def _curve_kind_check(G, smp, name, path):
    ctype, basis, wrap = smp.getType(), smp.getBasis(), smp.getWrap()
    if wrap == G.CurvePeriodicity.kPeriodic:
        raise StrandFileError(path, f"{name}: periodic (closed) curves are not strands")
    if ctype == G.CurveType.kLinear:
        return
    if ctype == G.CurveType.kVariableOrder:
        orders = np.array(smp.getOrders() or [], np.int64)
        if orders.size and np.all(orders == 2):
            return
    raise StrandFileError(path, f"{name}: {str(ctype)[1:].lower()} curves with basis "
                                f"{str(basis)[1:]}; only linear curves (polylines) can be read as "
                                "strands (resample them to linear curves in the tool that wrote them)")


def load_alembic_file(path, units=None) -> Tuple[Strands, Dict]:
    """Read every ``ICurves`` (depth-first, parent transforms applied) -> ``(Strands in
    metres, attrs)``; attrs: ``widths`` (P,) metres (``groom_width``, else the standard
    widths), ``guide`` (S,) bool, ``group_id`` (S,) int32, ``color`` (S, 3) where the file
    holds them, ``units`` and ``units_source`` ("file", "option" or "default")."""
    Abc, G, imath = _abc("reading .abc")
    size = file_size(path)
    if units is not None:
        _units(units, path)
    with open(path, "rb") as f:
        head = f.read(8)
    if size == 0:
        raise StrandFileError(path, "empty file")
    if not head.startswith(_MAGICS):
        raise StrandFileError(path, f"wrong magic {head[:5]!r} (not an Ogawa or HDF5 Alembic archive)")
    try:
        archive = Abc.IArchive(os.fspath(path))
        top = archive.getTop()
    except Exception as exc:
        raise StrandFileError(path, f"not a readable Alembic archive: {exc}") from exc
    parts = []  # per ICurves: dict(pts, counts, widths, guide, group_id, color, units)
    try:
        stack = [(top, np.eye(4))]
        while stack:
            obj, world = stack.pop()
            hdr = obj.getHeader()
            if G.IXform.matches(hdr):
                xs = G.IXform(obj.getParent(), obj.getName()).getSchema()
                local = _matrix(xs.getValue().getMatrix())
                world = local @ world if xs.getInheritsXforms() else local
            stack.extend((c, world) for c in reversed(list(obj.children)))
            if not G.ICurves.matches(hdr):
                continue
            schema = G.ICurves(obj.getParent(), obj.getName()).getSchema()
            smp = schema.getValue()
            _curve_kind_check(G, smp, obj.getFullName(), path)
            pts = np.array(smp.getPositions(), np.float64).reshape(-1, 3)
            counts = np.array(smp.getCurvesNumVertices(), np.int64).reshape(-1)
            if (counts.size and counts.min() < 0) or int(counts.sum()) != len(pts):
                raise StrandFileError(path, f"{obj.getFullName()}: curve vertex counts do not match "
                                            f"the {len(pts)} positions")
            pts = pts @ world[:3, :3] + world[3, :3]
            wscale = abs(np.linalg.det(world[:3, :3])) ** (1 / 3)  # a width is a length
            S, P = counts.size, len(pts)
            u = None
            uprops = schema.getUserProperties()
            if "hdhair_units" in _prop_names(uprops):
                u = str(Abc.IStringProperty(uprops, "hdhair_units").getValue())
            arb = schema.getArbGeomParams()
            names = _prop_names(arb)
            w = None
            if "groom_width" in names:
                w = _expanded(G, G.IFloatGeomParam, arb, "groom_width", S, P)
            else:
                wp = schema.getWidthsParam()
                if wp.valid():
                    w = np.array(wp.getExpandedValue().getVals(), np.float64)
            if w is not None:
                if len(w) == 1:
                    w = np.repeat(w, P)
                elif len(w) == S and S != P:
                    w = np.repeat(w, counts)
                w = w * wscale if len(w) == P else None
            tmp = Strands(np.zeros((P, 3), np.float32), np.concatenate([[0], np.cumsum(counts)]))

            def strand_vals(cls, name, width=1):
                if name not in names:
                    return None
                v = _expanded(G, cls, arb, name, S, P, width)
                if len(v) == S:
                    return v
                return per_strand_from_points(v, tmp) if len(v) == P else None

            parts.append(dict(pts=pts, counts=counts, widths=w, units=u, name=obj.getFullName(),
                              guide=strand_vals(G.IInt16GeomParam, "groom_guide"),
                              group_id=strand_vals(G.IInt32GeomParam, "groom_group_id"),
                              color=strand_vals(G.IC3fGeomParam, "groom_color", 3)))
    except StrandFileError:
        raise
    except Exception as exc:
        raise StrandFileError(path, f"corrupt Alembic curves: {exc}") from exc
    if not parts:
        raise StrandFileError(path, "no curves (ICurves) found")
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
    strands = make_strands(pts.astype(np.float32), np.concatenate([p["counts"] for p in parts]), path)
    if source == "default" and strands.num_points:
        height = float(np.ptp(pts[:, 1]))
        hint = (f"; the hair is {height:.3g} m tall, which looks like centimetres: pass units='cm' "
                "(hdhair --units cm)") if height > 3.0 else ""
        warnings.warn(f"{os.fspath(path)}: the file records no units; read as metres "
                      f"(the default){hint}", UserWarning, stacklevel=2)

    def cat(key, dtype):
        if any(p[key] is None for p in parts):
            return None
        return np.concatenate([p[key] for p in parts]).astype(dtype)

    attrs = {"widths": cat("widths", np.float32), "guide": cat("guide", np.float64),
             "group_id": cat("group_id", np.int32), "units_source": source}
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
