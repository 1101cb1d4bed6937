"""Synthetic training-sample throughput: samples/minute and seconds per stage.

``python bench/bench_synth.py --json out.json [--count 3] [--n-strands 10000] [--device cpu] [--threads 1]``

``--threads``: torch/OpenCV intra-op threads, as ``hdhair synth --threads`` (default 1 there
and here; 0 keeps torch's default).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", required=True, help="output JSON file")
    ap.add_argument("--count", type=int, default=3)
    ap.add_argument("--n-strands", type=int, default=10000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=1, help="intra-op threads (0: torch's default)")
    a = ap.parse_args(argv)

    import torch

    from pipeline.data.dataset import set_threads

    if a.threads > 0:
        set_threads(a.threads)

    from pipeline.data import synth
    from pipeline.data.dataset import build_sample, sample_seed, write_sample

    # warm-up: compile kernels, build cached bust maps
    build_sample(synth.generate(synth.BASE_STYLES[0], seed=1, n_strands=200), seed=1, n_near=1000,
                 n_uniform=100, device=a.device)
    stages = {"generate": 0.0}
    per = []
    with tempfile.TemporaryDirectory() as d:
        t_all = time.perf_counter()
        for k in range(a.count):
            t0 = time.perf_counter()
            sk = sample_seed(a.seed, k)
            s = synth.generate(synth.BASE_STYLES[k % len(synth.BASE_STYLES)], seed=sk, n_strands=a.n_strands)
            stages["generate"] += time.perf_counter() - t0
            smp = build_sample(s, seed=sk, device=a.device, timings=stages)
            t1 = time.perf_counter()
            write_sample(os.path.join(d, f"sample_{k:06d}.npz"), smp)
            stages["write"] = stages.get("write", 0.0) + time.perf_counter() - t1
            per.append(time.perf_counter() - t0)
        total = time.perf_counter() - t_all
    out = {"bench": "synth", "count": a.count, "n_strands": a.n_strands, "device": a.device,
           "samples_per_minute": 60.0 * a.count / total, "seconds_per_sample": per,
           "stage_seconds_total": stages, "cpu_count": os.cpu_count(), "torch_threads": torch.get_num_threads(),
           "load_average": list(os.getloadavg()), "platform": platform.platform()}
    tmp = a.json + ".tmp"
    with open(tmp, "w") as f:
        json.dump(out, f, indent=2)
    os.replace(tmp, a.json)
    print(json.dumps({k: out[k] for k in ("samples_per_minute", "stage_seconds_total")}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
