"""Load and save strands by file extension.

| extension | module | notes |
| --- | --- | --- |
| ``.data`` | :mod:`.usc_data` | USC-HairSalon; 1-point strands kept |
| ``.hair`` | :mod:`.cem_hair` | Cem Yuksel; opts ``thickness``, ``transparency``, ``colors``, ``drop_empty`` |
| ``.ply`` | :mod:`.polyline` | vertex + edge; opts ``ascii``, ``drop_empty`` |
| ``.obj`` | :mod:`.polyline` | ``l`` polylines; opt ``drop_empty`` |
| ``.npz`` | :mod:`.npz` | points + offsets; opts per-point attrs, ``compressed`` |
| ``.usda`` ``.usdc`` ``.usd`` | :mod:`.usd` | BasisCurves, extra ``usd``; opt ``widths`` |
| ``.abc`` | :mod:`.alembic` | Unreal groom OCurves, extra ``alembic``; opts ``units`` (cm), ``widths``, ``guide``, ``group_id`` |
"""
from __future__ import annotations

import os
from typing import Callable, Dict, NamedTuple, Tuple

from kernels.strands import Strands

from . import alembic, cem_hair, npz, polyline, usc_data, usd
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
    ".ply": Format("PLY polylines", polyline.load_ply, _no_attrs(polyline.load_ply), polyline.save_ply),
    ".obj": Format("OBJ polylines", polyline.load_obj, _no_attrs(polyline.load_obj), polyline.save_obj),
    ".npz": Format("NumPy .npz (points + offsets)", npz.load_npz, npz.load_npz_file, npz.save_npz),
    ".abc": Format("Alembic groom curves", alembic.load_alembic, alembic.load_alembic_file,
                   alembic.save_alembic),
}
for _ext in usd.EXTENSIONS:
    FORMATS[_ext] = Format(f"USD BasisCurves {_ext}", usd.load_usd, usd.load_usd_file, usd.save_usd)


def format_for(path) -> Format:
    """The :class:`Format` for ``path``'s extension (case-insensitive)."""
    ext = os.path.splitext(os.fspath(path))[1].lower()
    try:
        return FORMATS[ext]
    except KeyError:
        known = " ".join(sorted(FORMATS))
        raise StrandFileError(path, f"unknown strand file extension {ext or '(none)'!r}; "
                                    f"supported: {known}") from None


def load_strands(path, **opts) -> Strands:
    """Read strands (world metres, root first) from any supported file."""
    return format_for(path).load(path, **opts)


def load_strands_file(path, **opts) -> Tuple[Strands, Dict]:
    """Read strands plus the format's per-point/per-strand attributes (dict)."""
    return format_for(path).load_file(path, **opts)


def save_strands(strands: Strands, path, **opts) -> None:
    """Write strands to ``path`` in the format of its extension (atomic); ``opts`` go to
    the format's writer (see the table above)."""
    fmt = format_for(path)
    try:
        fmt.save(strands, path, **opts)
    except TypeError as exc:
        if "unexpected keyword" in str(exc):
            raise StrandFileError(path, f"{fmt.name} writer: {exc}") from exc
        raise
