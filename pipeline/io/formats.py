"""Load and save strands by file extension.

| extension | module | holds | notes |
| --- | --- | --- | --- |
| ``.data`` | :mod:`.usc_data` | points | USC-HairSalon; 1-point strands kept |
| ``.bin`` | :mod:`.ct2hair` | points | CT2Hair |
| ``.hair`` | :mod:`.cem_hair` | points, widths, color | Cem Yuksel; opts ``thickness``, ``transparency``, ``colors``, ``drop_empty`` |
| ``.ply`` | :mod:`.polyline` | all four | vertex + strand (nsegs) + edge; opts ``ascii``, ``drop_empty`` |
| ``.obj`` | :mod:`.polyline` | points | ``l a b`` per segment; opt ``drop_empty`` |
| ``.npz`` | :mod:`.npz` | all four | points + offsets; opts per-point attrs, ``compressed`` |
| ``.usda`` ``.usdc`` ``.usd`` | :mod:`.usd` | all four | BasisCurves, extra ``usd`` |
| ``.abc`` | :mod:`.alembic` | all four | Unreal groom OCurves, extra ``alembic``; opt ``units`` (cm) |
| ``.glb`` | :mod:`.gltf` | points, color, guide, group_id | binary glTF 2.0 LINES, metres, +y up |

Every writer takes the four groom options ``widths`` (P,) metres, ``guide`` (S,) bool,
``group_id`` (S,) int32 and ``color`` (S, 3) sRGB (checked by
:func:`pipeline.io.attrs.groom_arrays`), stores what its format holds ("holds" above) and
ignores the rest; :func:`load_strands_file` returns those keys where the file holds them,
plus ``units`` and ``units_source`` (how the reader knew the unit: "file", "option",
"format" (the format is defined in metres) or "default").

Hostile files: every reader failure is a :class:`StrandFileError` naming the file; counts
and declared sizes are checked against the file and the read budget
(``HDHAIR_MAX_READ_BYTES``, :mod:`.checks`) before anything is allocated; NaN/inf in
points or attributes and a ``metersPerUnit`` that is not finite and > 0 are refused; USD
and Alembic files this project did not write are parsed in a child process
(:mod:`.native`), so a crash or a hang of the native library is a clean error.
"""
from __future__ import annotations

import os
from typing import Callable, Dict, NamedTuple, Tuple

import numpy as np

from kernels.strands import Strands

from . import alembic, cem_hair, ct2hair, gltf, npz, polyline, usc_data, usd
from .attrs import GROOM_KEYS
from .errors import StrandFileError


class Format(NamedTuple):
    name: str
    load: Callable  # (path, **opts) -> Strands
    load_file: Callable  # (path, **opts) -> (Strands, attrs dict)
    save: Callable  # (strands, path, **opts) -> None


def _no_attrs(load):
    return lambda path, **opts: (load(path, **opts), {})


FORMATS: Dict[str, Format] = {
    ".data": Format("USC-HairSalon .data", usc_data.load_data, _no_attrs(usc_data.load_data), usc_data.save_data),
    ".hair": Format("Cem Yuksel .hair", cem_hair.load_hair, cem_hair.load_hair_file, cem_hair.save_hair),
    ".bin": Format("CT2Hair .bin", ct2hair.load_bin, _no_attrs(ct2hair.load_bin), ct2hair.save_bin),
    ".ply": Format("PLY polylines", polyline.load_ply, polyline.load_ply_file, polyline.save_ply),
    ".obj": Format("OBJ polylines", polyline.load_obj, _no_attrs(polyline.load_obj), polyline.save_obj),
    ".npz": Format("NumPy .npz (points + offsets)", npz.load_npz, npz.load_npz_file, npz.save_npz),
    ".abc": Format("Alembic groom curves", alembic.load_alembic, alembic.load_alembic_file,
                   alembic.save_alembic),
    ".glb": Format("binary glTF 2.0 lines", gltf.load_glb, gltf.load_glb_file, gltf.save_glb),
}
for _ext in usd.EXTENSIONS:
    FORMATS[_ext] = Format(f"USD BasisCurves {_ext}", usd.load_usd, usd.load_usd_file, usd.save_usd)


#: the groom keys each format's files hold (the "holds" column above)
HOLDS: Dict[str, Tuple[str, ...]] = {
    ".data": (), ".bin": (), ".obj": (), ".hair": ("widths", "color"),
    ".ply": GROOM_KEYS, ".npz": GROOM_KEYS, ".abc": GROOM_KEYS, ".glb": ("color", "guide", "group_id"),
    **{ext: GROOM_KEYS for ext in usd.EXTENSIONS}}


def format_for(path) -> Format:
    """The :class:`Format` for ``path``'s extension (case-insensitive)."""
    ext = os.path.splitext(os.fspath(path))[1].lower()
    try:
        return FORMATS[ext]
    except KeyError:
        known = " ".join(sorted(FORMATS))
        raise StrandFileError(path, f"unknown strand file extension {ext or '(none)'!r}; "
                                    f"supported: {known}") from None


#: formats whose reader takes ``units`` for files that record none
_UNITS_OPTION = (".abc", ".usda", ".usdc", ".usd")
#: formats defined in metres (written only by this project)
_METRES = (".npz", ".glb")
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}  # metres per unit


def load_strands(path, units=None, **opts) -> Strands:
    """Read strands (world metres, root first) from any supported file; ``units`` as
    for :func:`load_strands_file`."""
    return load_strands_file(path, units=units, **opts)[0]


def load_strands_file(path, units=None, **opts) -> Tuple[Strands, Dict]:
    """Read strands plus the attributes the file holds -> ``(Strands, attrs)``.

    attrs: the groom keys ``widths`` (P,) float32 metres, ``guide`` (S,) bool,
    ``group_id`` (S,) int32, ``color`` (S, 3) float32 where the file holds them, any
    format-specific arrays, ``units`` and ``units_source``. ``units`` ("m", "cm", "mm")
    is the unit of a file that records none (formats without any unit: .data, .bin,
    .hair, .ply, .obj; Alembic and USD files that do not say); a unit the file records
    wins.
    """
    ext = os.path.splitext(os.fspath(path))[1].lower()
    if units is not None and units not in UNITS:
        raise StrandFileError(path, f"units must be one of {sorted(UNITS)}, got {units!r}")
    fmt = format_for(path)
    if ext in _UNITS_OPTION:
        strands, attrs = fmt.load_file(path, units=units, **opts)
    else:
        strands, attrs = fmt.load_file(path, **opts)
        if ext in _METRES:
            attrs.update(units="m", units_source="format")
        else:
            attrs.update(units=units or "m", units_source="default" if units is None else "option")
            k = UNITS[attrs["units"]]
            if k != 1.0:
                strands = strands.with_points((strands.points.astype(np.float64) * k).astype(np.float32))
                if attrs.get("widths") is not None:
                    attrs["widths"] = (attrs["widths"] * k).astype(np.float32)
    for key in GROOM_KEYS:
        if key in attrs and attrs[key] is None:
            del attrs[key]
    return strands, attrs


def save_strands(strands: Strands, path, *, widths=None, guide=None, group_id=None, color=None,
                 **format_opts) -> None:
    """Write ``strands`` to ``path`` in the format of its extension (atomic).

    ``widths`` (P,) float32 metres per point or a scalar, ``guide`` (S,) bool,
    ``group_id`` (S,) int32, ``color`` (S, 3) float32 sRGB in [0, 1]: each format stores
    what it holds (see the table above) and ignores the rest; ``format_opts`` go to the
    format's writer."""
    fmt = format_for(path)
    try:
        fmt.save(strands, path, widths=widths, guide=guide, group_id=group_id, color=color, **format_opts)
    except TypeError as exc:
        if "unexpected keyword" in str(exc):
            raise StrandFileError(path, f"{fmt.name} writer: {exc}") from exc
        raise
