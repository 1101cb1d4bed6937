"""What the photo fit adds to a run: seconds, determinism and the asset checks.

    python bench/bench_fit.py [--photo PATH] [--repeats 3] [--growers net,trace]
        [--strands 10000] [--device cpu] --json OUT

The photo (default: the shipped example) is preprocessed and IRHairNet predicts its fields
once (96x128x128); then, per repeat and grower, side by side:

- ``off``: growth in the network's fields (``hdhair run --no-fit``);
- ``on``: the fit (:func:`pipeline.job.run.fit_to_photo`), growth in the fitted fields and
  the branch strands (:func:`pipeline.job.run.cover_photo`), as ``hdhair run`` does.

The JSON holds the medians of every stage, ``added_s`` = median(on) - median(off) (what the
fit adds to ``hdhair run``, growth in the larger volume included), whether every repeat gave
the same strands (deterministic per seed), valid roots and points inside the head, the
strands' silhouette and angle error against the run's mask with and without the fit, the
CPU model, the load average and the device.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import pathlib
import platform
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
os.environ.setdefault("WARP_CACHE_PATH", str(ROOT / ".warp-cache"))
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from bench.common import comma_list, cpu_model  # noqa: E402


def _digest(strands) -> str:
    h = hashlib.sha256(np.ascontiguousarray(strands.points).tobytes())
    h.update(np.ascontiguousarray(strands.offsets).tobytes())
    return h.hexdigest()[:16]


def bench(photo, repeats: int, growers, strands: int, device: str) -> dict:
    from kernels.grid import HairGrid
    from pipeline.fit.report import strand_measures
    from pipeline.job.run import EXAMPLE_IMAGE, _resolve_device, cover_photo, fit_limits, fit_to_photo, grow, predict
    from pipeline.metrics.asset import asset_metrics
    from pipeline.photo.preprocess import preprocess

    dev = _resolve_device(device)
    grid = HairGrid(1)
    inputs = preprocess(EXAMPLE_IMAGE if photo is None else photo)
    occ, ori = predict(inputs, grid, dev)

    def sync():
        if dev.type == "cuda":
            torch.cuda.synchronize(dev)

    out = {}
    for g in growers:
        # warm-up: kernel compiles and the growers' one-time set-up stay out of the medians
        fitted = fit_to_photo(occ, ori, inputs, grid)
        cover_photo(grow(fitted.orientation, fitted.occupancy, grid, grower=g, n_strands=strands, seed=0, device=dev,
                         **fit_limits(fitted)),
                    fitted, inputs, grid, dev, 0, grower=g)
        grow(ori, occ, grid, grower=g, n_strands=strands, seed=0, device=dev)
        sec = {"off_grow": [], "on_fit": [], "on_grow": [], "on_cover": [], "off": [], "on": []}
        digests = {"off": set(), "on": set()}
        last = {}
        for _ in range(repeats):
            sync()
            t0 = time.perf_counter()
            st = grow(ori, occ, grid, grower=g, n_strands=strands, seed=0, device=dev)
            sync()
            sec["off_grow"].append(time.perf_counter() - t0)
            sec["off"].append(sec["off_grow"][-1])
            digests["off"].add(_digest(st))
            last["off"] = st
            t0 = time.perf_counter()
            fitted = fit_to_photo(occ, ori, inputs, grid)
            sync()
            t1 = time.perf_counter()
            st = grow(fitted.orientation, fitted.occupancy, grid, grower=g, n_strands=strands, seed=0, device=dev,
                      **fit_limits(fitted))
            sync()
            t2 = time.perf_counter()
            st = cover_photo(st, fitted, inputs, grid, dev, 0, grower=g)
            sync()
            t3 = time.perf_counter()
            sec["on_fit"].append(t1 - t0)
            sec["on_grow"].append(t2 - t1)
            sec["on_cover"].append(t3 - t2)
            sec["on"].append(t3 - t0)
            digests["on"].add(_digest(st))
            last["on"] = st
        med = {k: float(np.median(v)) for k, v in sec.items()}
        res = {"median_s": med, "per_repeat_s": sec, "added_s": med["on"] - med["off"],
               "deterministic": {k: len(v) == 1 for k, v in digests.items()}}
        for k, st in last.items():
            a = asset_metrics(st)
            m = strand_measures(st, inputs, grid)
            res[k] = {"num_strands": st.num_strands, "strand_length_m": float(st.lengths().mean()),
                      "valid_roots": a["valid_roots"], "penetration_points": a["penetration_points"],
                      "silhouette_run_mask": m["silhouette"], "angle_error_deg": m["angle_error_deg"]}
        res["fit_counts"] = dict(fitted.counts)
        out[g] = res
        print(f"{g}: fit adds {res['added_s']:.2f} s (fit {med['on_fit']:.2f}, grow {med['off_grow']:.2f} -> "
              f"{med['on_grow']:.2f}, cover {med['on_cover']:.2f}), deterministic {res['deterministic']}",
              flush=True)
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--photo", default=None, help="portrait photo (default: the shipped example)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--growers", type=lambda t: comma_list(t, ("net", "trace"), "--growers"), default=["net", "trace"])
    ap.add_argument("--strands", type=int, default=10000)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--json", required=True)
    a = ap.parse_args(argv)
    if not 1 <= a.repeats <= 50:
        ap.error("--repeats must be in [1, 50]")
    load0 = list(os.getloadavg())
    t0 = time.perf_counter()
    res = bench(a.photo, a.repeats, a.growers, a.strands, a.device)
    result = {"benchmark": "photo_fit", "command": "python bench/bench_fit.py " + " ".join(sys.argv[1:] if argv is None else argv),
              "photo": a.photo or "example", "repeats": a.repeats, "strands": a.strands, "grid": [96, 128, 128],
              "device": a.device, "cpu": cpu_model(), "cpu_count": os.cpu_count(), "torch_threads": torch.get_num_threads(),
              "platform": platform.platform(), "load_avg_start": load0, "load_avg_end": list(os.getloadavg()),
              "seconds": time.perf_counter() - t0, "growers": res}
    p = pathlib.Path(a.json)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
