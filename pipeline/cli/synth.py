"""``hdhair synth``: build synthetic training samples (pipeline.data.dataset)."""
from __future__ import annotations

from pipeline.data.dataset import LIGHT_MODES, build_dataset, set_threads


def _cmd_synth(args) -> int:
    set_threads(args.threads)
    paths = build_dataset(args.out, args.count, seed=args.seed, shard=args.shard,
                          from_data=args.from_data, progress=not args.quiet,
                          n_strands=args.n_strands, light=args.light)
    print(f"{len(paths)} samples in {args.out} (shard {args.shard})")
    return 0


def register(subparsers) -> None:
    """Add ``hdhair synth --count N --out DIR --seed S [--shard I/N] [--from-data DIR]
    [--n-strands K] [--threads T]`` to an argparse subparsers object."""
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
    p.add_argument("--light", choices=LIGHT_MODES, default="fixed",
                   help="render light: fixed (default, as dataset version 3) or random per sample")
    p.add_argument("--threads", type=int, default=1,
                   help="torch/OpenCV threads in this process (default 1; run shards in parallel for more cores)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_synth)
