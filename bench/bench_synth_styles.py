"""Per-family statistics of the procedural generator: strands, length, generation time.

``python bench/bench_synth_styles.py --json out.json [--n-strands 10000] [--points 100]
[--seeds 1] [--styles all] [--sheet sheet.png] [--sheet-strands 3000]``

For every family of ``--styles`` (base, all or a comma list, as ``hdhair synth --styles``)
and seed ``1 .. --seeds``: ``pipeline.data.synth.generate`` timed once (after a warm-up
that compiles the kernels and builds the bust's SDF grid), then strand count, mean / 5th /
95th percentile strand length (cm), the lowest point (m) and the fraction of points more
than 1.5 cm off the bust. ``--sheet``: a contact sheet of every family (front, mask,
orientation, side view, photo-like render) from ``--sheet-strands`` strands each.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", required=True, help="output JSON file")
    ap.add_argument("--n-strands", type=int, default=10000)
    ap.add_argument("--points", type=int, default=100, help="points per strand")
    ap.add_argument("--seeds", type=int, default=1, help="seeds 1..N per family")
    ap.add_argument("--styles", default="all")
    ap.add_argument("--sheet", default=None, help="also write a contact sheet PNG")
    ap.add_argument("--sheet-strands", type=int, default=3000)
    a = ap.parse_args(argv)

    import numpy as np

    from pipeline.cli.synth import parse_styles
    from pipeline.data import bust, synth
    from pipeline.data.dataset import set_threads

    set_threads(1)
    styles = parse_styles(a.styles)
    synth.generate("short", seed=0, n_strands=200, points_per_strand=20)  # warm-up
    synth.generate("ponytail", seed=0, n_strands=200, points_per_strand=20)
    rows = []
    for st in styles:
        for seed in range(1, a.seeds + 1):
            t0 = time.perf_counter()
            s = synth.generate(st, seed=seed, n_strands=a.n_strands, points_per_strand=a.points)
            dt = time.perf_counter() - t0
            c = s.points.astype(np.float64).reshape(s.num_strands, a.points, 3)
            L = np.linalg.norm(np.diff(c, axis=1), axis=2).sum(axis=1)
            d = bust.bust_sdf(s.points.astype(np.float64))
            rows.append({"style": st, "seed": seed, "strands": int(s.num_strands), "points": int(s.num_points),
                         "mean_length_cm": float(100 * L.mean()), "p5_length_cm": float(100 * np.quantile(L, 0.05)),
                         "p95_length_cm": float(100 * np.quantile(L, 0.95)), "lowest_y_m": float(c[..., 1].min()),
                         "off_bust_fraction": float(np.mean(d > 0.015)), "min_sdf_mm": float(1000 * d.min()),
                         "generate_seconds": dt})
            print(f"{st:14s} seed {seed}: {s.num_strands} strands, mean {rows[-1]['mean_length_cm']:.1f} cm, "
                  f"{dt:.2f} s", flush=True)
    out = {"bench": "synth_styles", "n_strands": a.n_strands, "points_per_strand": a.points,
           "generator_version": synth.GENERATOR_VERSION, "rows": rows, "cpu_count": os.cpu_count(),
           "load_average": list(os.getloadavg()), "platform": platform.platform()}
    if a.sheet:
        from pipeline.data.contact_sheet import contact_sheet

        items = [synth.generate(st, seed=1, n_strands=a.sheet_strands, points_per_strand=a.points) for st in styles]
        contact_sheet(items, a.sheet, labels=list(styles), side_view=True, photo=True)
        out["sheet"] = a.sheet
    tmp = a.json + ".tmp"
    with open(tmp, "w") as f:
        json.dump(out, f, indent=2)
    os.replace(tmp, a.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
