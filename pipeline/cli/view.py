"""``hdhair view FILE``: the self-contained 3-D viewer page for any strand file."""
from __future__ import annotations

from pathlib import Path


def _read_image(path, what: str, gray: bool = False):
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE if gray else cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"--{what} {path}: not a readable image file")
    return img > 127 if gray else cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _strand_colors(color, strands):
    """The groom ``color`` (S, 3); a per-point (P, 3) colour is averaged over each strand."""
    import numpy as np

    if color is None:
        return None
    c = np.asarray(color, np.float32)
    if c.shape == (strands.num_points, 3) and strands.num_points != strands.num_strands:
        n = np.maximum(strands.counts, 1)[:, None]
        sums = np.zeros((strands.num_strands, 3), np.float64)
        np.add.at(sums, strands.strand_ids(), c)
        return (sums / n).astype(np.float32)
    return c


def _cmd_view(args) -> int:
    from pipeline.io.formats import load_strands_file
    from pipeline.viewer.page import write_page

    out = Path(args.output) if args.output else Path(args.file + ".html")
    if out.suffix.lower() not in (".html", ".htm"):
        raise ValueError(f"output {out} must end in .html")
    photo = _read_image(args.photo, "photo") if args.photo else None
    mask = _read_image(args.mask, "mask", gray=True) if args.mask else None
    strands, attrs = load_strands_file(args.file)
    color = _strand_colors(attrs.get("color"), strands)
    guide = attrs.get("guide")
    write_page(out, strands, color=color, guide=guide, photo=photo, mask=mask,
               title=Path(args.file).name, bust=not args.no_bust, max_points=args.max_points)
    extra = ", ".join(k for k, v in (("hair colour", color), ("guides", guide)) if v is not None)
    print(f"wrote {out} ({strands.num_strands} strands, {out.stat().st_size / 1e6:.1f} MB"
          f"{', ' + extra if extra else ''})")
    return 0


def register(subparsers) -> None:
    """``hdhair view FILE [-o OUT.html] [--photo P] [--mask M] [--no-bust] [--max-points N]``."""
    from pipeline.viewer.page import DEFAULT_MAX_POINTS

    p = subparsers.add_parser(
        "view", help="write a self-contained 3-D viewer page for a strand file",
        description="Write one HTML file that shows the strands in 3-D (WebGL; opens from disk, no "
                    "network): orbit, pan, zoom, preset views, colour by hair colour / strand id / "
                    "direction / depth, bust and guide toggles, statistics, screenshots. The URL hash "
                    "selects the view and colouring, e.g. FILE.html#view=side&color=direction.")
    p.add_argument("file", help="strand file (.data .hair .ply .obj .npz .usd[a|c] .abc)")
    p.add_argument("-o", "--output", help="output page (default: FILE.html)")
    p.add_argument("--photo", help="photo shown in the side panel")
    p.add_argument("--mask", help="hair mask shown in the side panel")
    p.add_argument("--no-bust", action="store_true", help="leave the reference bust out")
    p.add_argument("--max-points", type=int, default=DEFAULT_MAX_POINTS,
                   help=f"points shown at most; longer strands are thinned (default {DEFAULT_MAX_POINTS})")
    p.set_defaults(func=_cmd_view)
