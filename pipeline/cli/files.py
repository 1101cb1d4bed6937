"""``hdhair info FILE`` and ``hdhair convert IN OUT``: strand files on the command line."""
from __future__ import annotations

import json
import warnings

import numpy as np

UNIT_CHOICES = ("m", "cm", "mm")
_UNITS_HELP = ("unit of an input file that records none (.data .bin .hair .ply .obj, Alembic and USD "
               "files without one; default m, USD's own fallback cm); a unit the file records wins")
#: format-specific per-point arrays that ``convert`` carries between the formats holding them
_EXTRA_POINT_ATTRS = {"transparency": (".hair", ".npz"), "colors": (".hair", ".npz")}
#: ``.hair`` header fields that ``convert`` carries from a ``.hair`` file to a ``.hair`` file
_HAIR_HEADER = ("default_thickness", "default_transparency", "default_color", "default_segments", "info")


def _load(path, units):
    """``(strands, attrs)`` with the readers' warnings (such as an assumed unit) kept in
    ``attrs["notes"]`` instead of printed by Python's warning machinery."""
    from pipeline.io.formats import load_strands_file

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        strands, attrs = load_strands_file(path, units=units)
    attrs["notes"] = [str(w.message) for w in caught]
    return strands, attrs


def _cmd_info(args) -> int:
    from kernels.grid import HairGrid
    from pipeline.io.attrs import GROOM_KEYS
    from pipeline.io.info import describe, format_description

    strands, attrs = _load(args.file, args.units)
    d = describe(strands, HairGrid(args.grid_scale))
    d["file"] = args.file
    d["units"], d["units_source"] = attrs.get("units"), attrs.get("units_source")
    d["attributes"] = [k for k in GROOM_KEYS if attrs.get(k) is not None]
    d["notes"] = attrs["notes"]
    if args.json:
        print(json.dumps(d, indent=2))
    else:
        print(f"file: {args.file}")
        print(format_description(d))
        how = {"file": "recorded in the file", "option": "from --units", "format": "the format's unit",
               "default": "default: the file records none; set it with --units"}
        print(f"units: {d['units']} ({how.get(d['units_source'], d['units_source'])})")
        print("attributes: " + (", ".join(d["attributes"]) or "(none)"))
        for note in d["notes"]:
            print(f"note: {note}")
    return 0


def _cmd_convert(args) -> int:
    import os

    from pipeline.io.attrs import GROOM_KEYS
    from pipeline.io.formats import HOLDS, UNITS, format_for, save_strands

    out_fmt = format_for(args.output)  # fail on a bad output extension before reading
    ext = os.path.splitext(args.output)[1].lower()
    in_ext = os.path.splitext(args.input)[1].lower()
    if args.abc_units is not None and ext != ".abc":
        raise ValueError("--abc-units applies only to .abc output")
    if args.ascii and ext != ".ply":
        raise ValueError("--ascii applies only to .ply output")
    strands, attrs = _load(args.input, args.units)
    keep = np.ones(strands.num_strands, bool)
    if args.min_points > 0:
        keep &= strands.counts >= args.min_points
    if args.drop_empty:
        keep &= strands.counts > 0
    found = [k for k in GROOM_KEYS if attrs.get(k) is not None]
    opts = {k: attrs[k] for k in found if k in HOLDS.get(ext, ())}
    for k, exts in _EXTRA_POINT_ATTRS.items():
        if ext in exts and in_ext in exts and attrs.get(k) is not None and not (k == "colors" and "color" in opts):
            opts[k] = attrs[k]
    if not keep.all():
        point_keep = np.repeat(keep, strands.counts)
        for k, v in opts.items():
            opts[k] = v[keep] if k in ("guide", "group_id", "color") else v[point_keep]
        strands = strands.subset(keep)
    header = {}
    if in_ext == ext == ".hair":
        header = {k: attrs[k] for k in _HAIR_HEADER if attrs.get(k) is not None}
        if "default_thickness" in header:  # a length, in the file's unit like the points
            header["default_thickness"] *= UNITS.get(attrs.get("units"), 1.0)
    if args.abc_units is not None:
        opts["units"] = args.abc_units
    if args.ascii:
        opts["ascii"] = True
    save_strands(strands, args.output, **opts, **header)
    held = [k for k in (*GROOM_KEYS, *_EXTRA_POINT_ATTRS) if k in opts]
    dropped = [k for k in found if k not in opts]
    print(f"wrote {strands.num_strands} strands, {strands.num_points} points to {args.output} "
          f"({out_fmt.name}); attributes passed on: {', '.join(held) or '(none)'}"
          + (f"; not held by {ext}: {', '.join(dropped)}" if dropped else ""))
    for note in attrs["notes"]:
        print(f"note: {note}")
    return 0


def register(subparsers) -> None:
    """``hdhair info FILE [--json] [--units U]`` and ``hdhair convert IN OUT``."""
    p = subparsers.add_parser("info", help="summarise a strand file",
                              description="Print strand, point and length statistics, the bounding "
                                          "box, how much of the hair lies inside the hair grid, the "
                                          "file's unit (and where it came from) and its groom attributes.")
    p.add_argument("file", help="strand file (.data .bin .hair .ply .obj .npz .usd[a|c] .abc .glb)")
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    p.add_argument("--grid-scale", type=int, default=1, choices=(1, 2, 4),
                   help="hair grid resolution multiplier (default 1)")
    p.add_argument("--units", choices=UNIT_CHOICES, help=_UNITS_HELP)
    p.set_defaults(func=_cmd_info)

    c = subparsers.add_parser("convert", help="convert between strand file formats",
                              description="Convert strands between formats (chosen by extension), "
                                          "keeping the groom attributes (widths, guide, group_id, "
                                          "color) that both formats hold.")
    c.add_argument("input")
    c.add_argument("output")
    c.add_argument("--drop-empty", action="store_true",
                   help="drop zero-point strands (formats that cannot store them need this)")
    c.add_argument("--min-points", type=int, default=0,
                   help="drop strands with fewer points (e.g. 2 drops .data 'no hair' roots)")
    c.add_argument("--units", choices=UNIT_CHOICES, help=_UNITS_HELP)
    c.add_argument("--abc-units", choices=UNIT_CHOICES,
                   help=".abc output units (default cm, Unreal; Blender imports it with Scale 0.01)")
    c.add_argument("--ascii", action="store_true", help="ascii .ply output")
    c.set_defaults(func=_cmd_convert)
