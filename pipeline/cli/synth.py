"""``hdhair synth``: build synthetic training samples (pipeline.data.dataset)."""
from __future__ import annotations

from typing import Tuple

from pipeline.data.dataset import LIGHT_MODES, RENDER_MODES, build_dataset, set_threads


def parse_styles(text: str) -> Tuple[str, ...]:
    """``--styles``: "base" (the dataset-version-3 mix, ``synth.BASE_STYLES``), "all"
    (``synth.STYLES``) or a comma list of family names -> tuple of names (ValueError
    naming the unknown ones)."""
    from pipeline.data import synth

    text = str(text).strip()
    if text == "base":
        return tuple(synth.BASE_STYLES)
    if text == "all":
        return tuple(synth.STYLES)
    names = tuple(t.strip() for t in text.split(",") if t.strip())
    unknown = [n for n in names if n not in synth.STYLES]
    if not names or unknown:
        raise ValueError(f"--styles: unknown style(s) {unknown or [text]}; use base, all or a comma list of "
                         f"{', '.join(synth.STYLES)}")
    return names


def _write_sheet(path, paths, side_view: bool = True) -> None:
    """Contact sheet of the first sample of every style among ``paths``."""
    from pipeline.data.contact_sheet import contact_sheet
    from pipeline.data.dataset import load_sample, sample_meta

    seen, samples = set(), []
    for p in paths:
        s = load_sample(p)
        style = sample_meta(s).get("style")
        if style not in seen:
            seen.add(style)
            samples.append(s)
    if not samples:
        raise ValueError("--sheet: this shard has no samples to draw")
    contact_sheet(samples, path, side_view=side_view, photo=True)


def _cmd_synth(args) -> int:
    set_threads(args.threads)
    styles = parse_styles(args.styles)
    paths = build_dataset(args.out, args.count, seed=args.seed, shard=args.shard,
                          from_data=args.from_data, progress=not args.quiet,
                          n_strands=args.n_strands, light=args.light, render=args.render,
                          styles=None if args.from_data else styles)
    print(f"{len(paths)} samples in {args.out} (shard {args.shard})")
    if args.sheet:
        _write_sheet(args.sheet, paths)
        print(f"contact sheet {args.sheet}")
    return 0


def register(subparsers) -> None:
    """Add ``hdhair synth --count N --out DIR --seed S [--shard I/N] [--from-data DIR]
    [--n-strands K] [--styles base|all|a,b] [--light L] [--render R] [--sheet PNG]
    [--threads T]`` to an argparse subparsers object."""
    p = subparsers.add_parser("synth", help="build synthetic training samples",
                              description="Generate procedural hairstyles (or read strand files) "
                                          "and write training samples (resumable, sharded).")
    p.add_argument("--count", type=int, required=True, help="total samples in the dataset")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--seed", type=int, default=0, help="dataset seed (default 0)")
    p.add_argument("--shard", default="0/1", help="I/N: build samples k with k %% N == I")
    p.add_argument("--from-data", dest="from_data", default=None,
                   help="directory of strand files (.data ...) to use instead of the generator")
    p.add_argument("--n-strands", dest="n_strands", type=int, default=10000,
                   help="strands per generated style (default 10000)")
    p.add_argument("--styles", default="base",
                   help="families, sample k gets styles[k %% len]: base (default: the 7 of dataset "
                        "version 3), all (adds ponytail, bun, braids, coily, long_curly) or a comma list")
    p.add_argument("--light", choices=LIGHT_MODES, default="fixed",
                   help="render light: fixed (default, as dataset version 3) or random per sample")
    p.add_argument("--render", choices=RENDER_MODES, default="plain",
                   help="plain (default, as dataset version 3: hair on black) or photo (hair colour, "
                        "specular highlight, skin and background; Gabor and luminance as for photos)")
    p.add_argument("--sheet", default=None,
                   help="also write a contact sheet PNG (front, mask, orientation, side view, photo-like "
                        "render) of the first sample of each style in this shard")
    p.add_argument("--threads", type=int, default=1,
                   help="torch/OpenCV threads in this process (default 1; run shards in parallel for more cores)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_synth)
