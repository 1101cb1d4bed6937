"""Alembic ``.abc`` strands as ``OCurves`` laid out for Unreal Engine grooms.

Needs the optional ``alembic`` extra (PyPI ``alembic3d``, module ``alembic3d``).

Units: Unreal works in centimetres, so the writer's default is ``units="cm"``
(positions and widths are multiplied by 100); ``units="m"`` writes metres. The unit is
recorded in the curves' user property ``hdhair_units`` and the reader converts back to
metres; a file without that property is assumed to be in centimetres (Unreal's
convention) unless ``units=`` is given.

Written per ``OCurves`` (``/hair``): linear, non-periodic curves with standard vertex
``widths`` and the Unreal groom attributes (arbGeomParams): ``groom_width`` (float,
vertex scope, file units), ``groom_guide`` (int16, uniform: 1 for guide curves),
``groom_group_id`` (int32, uniform), ``groom_version_major = 1`` and
``groom_version_minor = 5`` (int16, constant). 1-point strands are stored as they are
(Unreal ignores them). The reader does not apply transforms of parent ``Xform``
objects; with ``units="cm"`` a round trip is exact up to float32 rounding of the x100
scaling (<= 1 ulp).
"""
from __future__ import annotations

import os
from typing import Dict, Tuple

import numpy as np

from kernels.strands import Strands

from .atomic import atomic_path
from .checks import check_writable, file_size, make_strands, per_point
from .errors import StrandFileError, require_module

DEFAULT_WIDTH = 1e-4  # metres
_SCALE = {"m": 1.0, "cm": 100.0}
_MAGICS = (b"Ogawa", b"\x89HDF")


def _abc(what):
    require_module("alembic3d", what, "alembic")
    import imath
    from alembic3d import Abc, AbcGeom

    return Abc, AbcGeom, imath


def _units(units, path):
    if units not in _SCALE:
        raise StrandFileError(path, f"units must be 'm' or 'cm', got {units!r}")
    return _SCALE[units]


def _short_array(imath, values: np.ndarray):
    arr = imath.ShortArray(int(values.size))
    for i in np.nonzero(values)[0].tolist():
        arr[i] = int(values[i])
    return arr


def save_alembic(strands: Strands, path, units: str = "cm", widths=None, guide=None,
                 group_id=None) -> None:
    """Write ``strands`` (metres) as an Unreal-ready Alembic groom (atomic).

    ``widths``: per-point (P,) or scalar hair width in metres (default
    :data:`DEFAULT_WIDTH`); ``guide``: (S,) bool, True for simulation guides;
    ``group_id``: (S,) ints or a scalar; ``units``: "cm" (default, Unreal) or "m".
    """
    Abc, G, imath = _abc("writing .abc")
    scale = _units(units, path)
    check_writable(strands, path)
    S = strands.num_strands
    w = per_point(DEFAULT_WIDTH if widths is None else widths, strands, "widths", path) * scale
    g = np.zeros(S, np.int16) if guide is None else np.asarray(guide).astype(np.int16).reshape(-1)
    gid = np.broadcast_to(np.asarray(0 if group_id is None else group_id, np.int64), (S,))
    if g.shape != (S,):
        raise StrandFileError(path, f"guide must have shape ({S},), got {g.shape}")
    if gid.size and (gid.min() < -2**31 or gid.max() >= 2**31):
        raise StrandFileError(path, "group_id does not fit int32")
    pts = np.ascontiguousarray(strands.points.astype(np.float64) * scale, dtype=np.float32)
    if not np.isfinite(pts).all():
        raise StrandFileError(path, "coordinates overflow float32 after unit conversion")
    w = np.ascontiguousarray(w, np.float32)
    with atomic_path(path) as tmp:
        archive = Abc.OArchive(tmp)
        curves = G.OCurves(archive.getTop(), "hair")
        schema = curves.getSchema()
        wsamp = G.OFloatGeomParamSample(imath.FloatArrayFromBuffer(w), G.GeometryScope.kVertexScope)
        schema.set(G.OCurvesSchemaSample(
            imath.V3fArrayFromBuffer(pts),
            imath.IntArrayFromBuffer(np.ascontiguousarray(strands.counts, np.int32)),
            G.CurveType.kLinear, G.CurvePeriodicity.kNonPeriodic, wsamp))
        arb = schema.getArbGeomParams()
        V, U, C = G.GeometryScope.kVertexScope, G.GeometryScope.kUniformScope, G.GeometryScope.kConstantScope
        params = [
            (G.OFloatGeomParam, "groom_width", V, imath.FloatArrayFromBuffer(w), G.OFloatGeomParamSample),
            (G.OInt16GeomParam, "groom_guide", U, _short_array(imath, g), G.OInt16GeomParamSample),
            (G.OInt32GeomParam, "groom_group_id", U,
             imath.IntArrayFromBuffer(np.ascontiguousarray(gid, np.int32)), G.OInt32GeomParamSample),
            (G.OInt16GeomParam, "groom_version_major", C, _short_array(imath, np.array([1])),
             G.OInt16GeomParamSample),
            (G.OInt16GeomParam, "groom_version_minor", C, _short_array(imath, np.array([5])),
             G.OInt16GeomParamSample),
        ]
        keep = []
        for cls, name, scope, vals, samp in params:
            p = cls(arb, name, False, scope, 1)
            p.set(samp(vals, scope))
            keep.append(p)
        unit_prop = Abc.OStringProperty(schema.getUserProperties(), "hdhair_units")
        unit_prop.setValue(units)
        del keep, unit_prop, arb, schema, curves, archive  # closes and flushes the archive


def load_alembic_file(path, units=None) -> Tuple[Strands, Dict]:
    """Read every ``ICurves`` (depth-first) -> ``(Strands in metres, attrs)``; attrs:
    ``widths`` (P,) metres or None, ``guide`` (S,) / ``group_id`` (S,) or None, ``units``."""
    Abc, G, imath = _abc("reading .abc")
    size = file_size(path)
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
    pts_all, counts_all, widths_all, guide_all, gid_all, file_units = [], [], [], [], [], set()
    try:
        stack = [top]
        while stack:
            obj = stack.pop()
            stack.extend(reversed(list(obj.children)))
            if not G.ICurves.matches(obj.getHeader()):
                continue
            schema = G.ICurves(obj.getParent(), obj.getName()).getSchema()
            smp = schema.getValue()
            pts = np.array(smp.getPositions(), np.float64).reshape(-1, 3)
            counts = np.array(smp.getCurvesNumVertices(), np.int64).reshape(-1)
            if counts.size and counts.min() < 0 or int(counts.sum()) != len(pts):
                raise StrandFileError(path, f"{obj.getFullName()}: curve vertex counts do not match "
                                            f"the {len(pts)} positions")
            uprops = schema.getUserProperties()
            u = None
            if uprops.valid():
                for i in range(uprops.getNumProperties()):
                    if uprops.getPropertyHeader(i).getName() == "hdhair_units":
                        u = str(Abc.IStringProperty(uprops, "hdhair_units").getValue())
            u = units or u or "cm"
            file_units.add(u)
            scale = _units(u, path)
            pts_all.append(pts / scale)
            counts_all.append(counts)
            wp = schema.getWidthsParam()
            w = None
            if wp.valid():
                vals = np.array(wp.getExpandedValue().getVals(), np.float64)
                if vals.size == len(pts):
                    w = vals / scale
            widths_all.append(w)
            arb = schema.getArbGeomParams()
            names = [arb.getPropertyHeader(i).getName() for i in range(arb.getNumProperties())] \
                if arb.valid() else []
            guide_all.append(np.array(G.IInt16GeomParam(arb, "groom_guide").getExpandedValue().getVals(),
                                      np.int64) if "groom_guide" in names else None)
            gid_all.append(np.array(G.IInt32GeomParam(arb, "groom_group_id").getExpandedValue().getVals(),
                                    np.int64) if "groom_group_id" in names else None)
    except StrandFileError:
        raise
    except Exception as exc:
        raise StrandFileError(path, f"corrupt Alembic curves: {exc}") from exc
    if not counts_all:
        raise StrandFileError(path, "no curves (ICurves) found")
    strands = make_strands(np.concatenate(pts_all).astype(np.float32), np.concatenate(counts_all), path)

    def cat(parts, sizes):
        if any(p is None or p.size != n for p, n in zip(parts, sizes)):
            return None
        return np.concatenate(parts)

    widths = cat(widths_all, [len(p) for p in pts_all])
    attrs = {"widths": None if widths is None else widths.astype(np.float32),
             "guide": cat(guide_all, [c.size for c in counts_all]),
             "group_id": cat(gid_all, [c.size for c in counts_all]),
             "units": file_units.pop() if len(file_units) == 1 else sorted(file_units)}
    return strands, attrs


def load_alembic(path, units=None) -> Strands:
    return load_alembic_file(path, units)[0]
