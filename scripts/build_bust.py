"""Rebuild the shipped reference-bust asset ``pipeline/assets/bust.npz``.

Usage: ``python scripts/build_bust.py [--out PATH] [--roots N] [--seed S]``.
The asset holds the marching-cubes mesh of :func:`pipeline.data.bust.bust_sdf` and the
``N`` farthest-point scalp roots (default 10000, seed 0) with their normals.
"""
from __future__ import annotations

import argparse
import time

from pipeline.data.bust import ASSET_PATH, save_asset


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ASSET_PATH), help="output .npz path")
    ap.add_argument("--roots", type=int, default=10000, help="number of scalp roots")
    ap.add_argument("--seed", type=int, default=0, help="root sampling seed")
    a = ap.parse_args(argv)
    t = time.perf_counter()
    path = save_asset(a.out, n_roots=a.roots, seed=a.seed)
    print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB) in {time.perf_counter() - t:.1f} s")


if __name__ == "__main__":
    main()
