"""Viewer page benchmark (project issue 31): page size and load-to-first-frame time in
headless Chromium (software WebGL) for procedural hair of several strand counts.

    python bench/bench_viewer.py [--counts 1000,10000] [--points 30] [--runs 3] [--json FILE]

For each count: the generator's ``long_wavy`` style (seed 0, ``--points`` points per strand)
-> ``pipeline.viewer.page.build_page`` (bust included) -> the page opened from disk
(``file://``) in ``chromium --headless --disable-gpu`` (SwiftShader WebGL) ``--runs``
times. The page itself reports ``performance.now()`` (ms since navigation start, real time)
when its first frame is finished (a 1-pixel ``readPixels`` waits for it), with the phases
before it (JSON parsed, GL context, strands decoded and uploaded, bust ready, draw issued)
and the mean time of three further redraws (``#bench=3``). Reported: the median run's
numbers, all runs' first-frame times, the Python build time and the page size; the 1-minute
load average before each run is recorded because software rendering shares the CPU. One more
run with ``--in-process-gpu`` (the software rasteriser inside the browser process, so the
operating system counts its work) gives ``cpu_s``: the CPU seconds (user + system) the whole
Chromium process tree used from start to exit, a load-independent measure of the work.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import resource
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
os.environ.setdefault("WARP_CACHE_PATH", str(ROOT / ".warp-cache"))
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from pipeline.viewer import headless  # noqa: E402
from pipeline.viewer.page import build_page  # noqa: E402


def bench_count(n: int, points: int, runs: int, tmp: pathlib.Path, size=(800, 600)) -> dict:
    from pipeline.data.synth import generate

    strands = generate("long_wavy", seed=0, n_strands=n, points_per_strand=points)
    t0 = time.perf_counter()
    html = build_page(strands, title=f"bench {n}")
    build_s = time.perf_counter() - t0
    page = tmp / f"bench_{n}.html"
    page.write_text(html, encoding="utf-8")
    rows = []
    for _ in range(runs):
        load = os.getloadavg()[0]
        t0 = time.perf_counter()
        r = headless.first_frame(page, "view=front&bench=3", size)
        r["process_s"] = time.perf_counter() - t0
        r["load_avg_1min"] = load
        if r["error"] or r["first_frame_ms"] is None:
            raise RuntimeError(f"page reported no first frame: {r}")
        rows.append(r)
    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    r = headless.first_frame(page, "view=front", size, extra_flags=("--in-process-gpu",))
    ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu_s = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
    med = sorted(rows, key=lambda r: r["first_frame_ms"])[len(rows) // 2]
    return {
        "strands": n, "points": strands.num_points, "page_bytes": len(html.encode()),
        "build_s": round(build_s, 3),
        "first_frame_ms_median": med["first_frame_ms"],
        "first_frame_ms_all": [r["first_frame_ms"] for r in rows],
        "phases_ms_median_run": med["phases"],
        "redraw_ms_median_run": med["redraw_ms"],
        "chromium_process_s_median_run": round(med["process_s"], 2),
        "load_avg_1min": [round(r["load_avg_1min"], 2) for r in rows],
        "in_process_gpu": {"cpu_s": round(cpu_s, 2), "first_frame_ms": r["first_frame_ms"]},
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--counts", default="10,1000,10000")
    ap.add_argument("--points", type=int, default=30)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--json", help="write the results here (default: print)")
    args = ap.parse_args(argv)
    if headless.chromium_path() is None:
        print("bench_viewer: chromium is not installed (apt-get install chromium)", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as d:
        results = [bench_count(int(c), args.points, args.runs, pathlib.Path(d))
                   for c in args.counts.split(",") if c]
    out = {"bench": "viewer", "chromium_flags": list(headless.FLAGS), "window": [800, 600],
           "cpu_count": os.cpu_count(), "platform": platform.platform(), "results": results}
    text = json.dumps(out, indent=2)
    if args.json:
        pathlib.Path(args.json).write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
