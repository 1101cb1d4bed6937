"""``hdhair info FILE`` and ``hdhair convert IN OUT``: strand files on the command line."""
from __future__ import annotations

import json


def _cmd_info(args) -> int:
    from kernels.grid import HairGrid
    from pipeline.io.formats import load_strands
    from pipeline.io.info import describe, format_description

    strands = load_strands(args.file)
    d = describe(strands, HairGrid(args.grid_scale))
    d["file"] = args.file
    if args.json:
        print(json.dumps(d, indent=2))
    else:
        print(f"file: {args.file}")
        print(format_description(d))
    return 0


def _cmd_convert(args) -> int:
    from pipeline.io.formats import format_for, load_strands, save_strands

    out_fmt = format_for(args.output)  # fail on a bad output extension before reading
    strands = load_strands(args.input)
    if args.min_points > 0:
        strands = strands.filter_by_length(min_points=args.min_points)
    opts = {}
    ext = args.output.lower().rsplit(".", 1)[-1]
    if args.drop_empty:
        if ext in ("hair", "ply", "obj"):
            opts["drop_empty"] = True
        else:
            strands = strands.compact()
    if args.units is not None:
        if ext != "abc":
            raise ValueError("--units applies only to .abc output")
        opts["units"] = args.units
    if args.ascii:
        if ext != "ply":
            raise ValueError("--ascii applies only to .ply output")
        opts["ascii"] = True
    save_strands(strands, args.output, **opts)
    print(f"wrote {strands.num_strands} strands, {strands.num_points} points to {args.output} "
          f"({out_fmt.name})")
    return 0


def register(subparsers) -> None:
    """``hdhair info FILE [--json]`` and ``hdhair convert IN OUT``."""
    p = subparsers.add_parser("info", help="summarise a strand file",
                              description="Print strand, point and length statistics, the bounding "
                                          "box and how much of the hair lies inside the hair grid.")
    p.add_argument("file", help="strand file (.data .hair .ply .obj .npz .usd[a|c] .abc)")
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    p.add_argument("--grid-scale", type=int, default=1, choices=(1, 2, 4),
                   help="hair grid resolution multiplier (default 1)")
    p.set_defaults(func=_cmd_info)

    c = subparsers.add_parser("convert", help="convert between strand file formats",
                              description="Convert strands between formats (chosen by extension).")
    c.add_argument("input")
    c.add_argument("output")
    c.add_argument("--drop-empty", action="store_true",
                   help="drop zero-point strands (formats that cannot store them need this)")
    c.add_argument("--min-points", type=int, default=0,
                   help="drop strands with fewer points (e.g. 2 drops .data 'no hair' roots)")
    c.add_argument("--units", choices=("m", "cm"), help=".abc output units (default cm, Unreal)")
    c.add_argument("--ascii", action="store_true", help="ascii .ply output")
    c.set_defaults(func=_cmd_convert)
