"""``hdhair serve`` benchmark (project issue 39): time from upload to the first frame of the
3-D viewer on the shipped example, and status requests per second.

    python bench/bench_serve.py [--repeats 2] [--grower net] [--strands 10000]
                                [--status-seconds 5] [--threads 1,8] [--json OUT] [--screenshot PNG]

The server (``python -m pipeline.cli serve --port 0 --device cpu``, one worker) is started
in a subprocess with a fresh runs folder; ``ready_s`` is the time until its worker has loaded
the networks (``/api/health``). Each repeat opens the page in a fresh headless Chromium
(:class:`pipeline.viewer.headless.Browser`, software WebGL), sets the options, clicks "use
the example" and waits for the embedded viewer's first frame (its ``hdhairReport``):

- ``upload_to_first_frame_s``: the click -> the viewer's first frame drawn, seen by this
  script polling every 50 ms (the upload, the queue, every stage of ``pipeline.run``, the
  page's polling of the status, the viewer page's load and first frame);
- ``run_s``: the run's stages as the server reports them (``stages`` in ``GET /api/runs/{id}``),
  ``viewer_first_frame_ms``: the viewer's own navigation -> first frame.

``--screenshot``: a PNG of the page once the first run's viewer has drawn every point (the
README's picture, ``docs/serve_page.png``).

Status requests per second: ``GET /api/runs/{id}`` of a done run for ``--status-seconds`` from
``T`` client threads (one keep-alive connection each), for each ``T`` of ``--threads``, with
no run in progress; also the median latency. The JSON names the CPU, the cores and the
1-minute load average before each measurement (the machine may be shared).
"""
from __future__ import annotations

import argparse
import http.client
import json
import os
import pathlib
import re
import statistics
import subprocess
import sys
import tempfile
import threading
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
os.environ.setdefault("WARP_CACHE_PATH", str(ROOT / ".warp-cache"))
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from bench.common import cpu_model  # noqa: E402


def load1() -> float:
    return os.getloadavg()[0]


def start_server(runs: pathlib.Path):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
               PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "pipeline.cli", "serve", "--port", "0", "--device", "cpu",
                             "--runs-dir", str(runs), "--ttl", "0"], stdout=subprocess.PIPE, text=True, env=env,
                            cwd=ROOT)
    m = re.search(r"http://127\.0\.0\.1:(\d+)/", proc.stdout.readline())
    if not m:
        proc.kill()
        raise SystemExit("the server did not start")
    return proc, int(m.group(1))


def get_json(port: int, path: str):
    c = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
    c.request("GET", path)
    r = c.getresponse()
    out = json.loads(r.read())
    c.close()
    return out


def one_run(port: int, grower: str, strands: int, screenshot=None) -> dict:
    from pipeline.viewer import headless

    with headless.Browser((1100, 1500), timeout=600) as b:
        session = b.open(f"http://127.0.0.1:{port}/")
        while not b.evaluate("!!(window.hdhairServe && window.hdhairServe.info)", session):
            time.sleep(0.05)
        load = load1()
        t0 = time.monotonic()
        b.evaluate(f"""(() => {{ document.getElementById('grower').value = {json.dumps(grower)};
            document.getElementById('strands').value = '{int(strands)}';
            document.getElementById('example').click(); }})()""", session)
        expr = ("(() => { const f = document.getElementById('viewer'); const r = f && f.src && f.contentWindow"
                " && f.contentWindow.hdhairReport; const s = window.hdhairServe.last;"
                " return JSON.stringify({ff: r ? r.first_frame_ms : null, err: (r && r.error) || (s && s.error),"
                " status: s && s.status, id: s && s.id}); })()")
        while True:
            out = json.loads(b.evaluate(expr, session))
            if out["ff"] is not None or out["err"] or out["status"] == "failed":
                break
            if time.monotonic() - t0 > 1200:
                raise SystemExit(f"no first frame after 1200 s: {out}")
            time.sleep(0.05)
        t1 = time.monotonic()
        if screenshot is not None and not out["err"]:  # the page once the viewer has drawn every point
            while not b.evaluate("document.getElementById('viewer').contentWindow.hdhairReport.done", session):
                time.sleep(0.1)
            b.call("Emulation.setDeviceMetricsOverride", {"width": 1100, "height": 1420, "deviceScaleFactor": 1,
                                                         "mobile": False}, session)
            time.sleep(1.0)
            pathlib.Path(screenshot).write_bytes(b.screenshot(session))
    if out["err"] or out["ff"] is None:
        raise SystemExit(f"the run or the viewer failed: {out}")
    st = get_json(port, f"/api/runs/{out['id']}")
    return {"upload_to_first_frame_s": round(t1 - t0, 3), "viewer_first_frame_ms": round(out["ff"], 1),
            "run_s": {x["name"]: x["seconds"] for x in st["stages"]},
            "run_total_s": round(sum(x["seconds"] or 0 for x in st["stages"]), 3), "load1_before": load,
            "id": out["id"]}


def status_rate(port: int, rid: str, threads: int, seconds: float) -> dict:
    counts, lat = [0] * threads, [[] for _ in range(threads)]
    stop = time.monotonic() + seconds

    def worker(i):
        c = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
        while time.monotonic() < stop:
            t = time.perf_counter()
            c.request("GET", f"/api/runs/{rid}")
            r = c.getresponse()
            r.read()
            if r.status != 200:
                raise RuntimeError(r.status)
            lat[i].append(time.perf_counter() - t)
            counts[i] += 1
        c.close()

    load = load1()
    t0 = time.monotonic()
    ts = [threading.Thread(target=worker, args=(i,)) for i in range(threads)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    wall = time.monotonic() - t0
    all_lat = sorted(x for xs in lat for x in xs)
    return {"threads": threads, "requests": sum(counts), "seconds": round(wall, 3),
            "requests_per_s": round(sum(counts) / wall, 1),
            "latency_median_ms": round(1000 * all_lat[len(all_lat) // 2], 2), "load1_before": load}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--grower", default="net", choices=("net", "trace"))
    ap.add_argument("--strands", type=int, default=10000)
    ap.add_argument("--status-seconds", type=float, default=5.0)
    ap.add_argument("--threads", default="1,8")
    ap.add_argument("--json", default=None)
    ap.add_argument("--screenshot", default=None, help="save a PNG of the page once the first run is shown")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench-serve-") as tmp:
        t0 = time.monotonic()
        proc, port = start_server(pathlib.Path(tmp) / "runs")
        try:
            while get_json(port, "/api/health")["workers_ready"] < 1:
                time.sleep(0.1)
            ready = time.monotonic() - t0
            runs = []
            for i in range(args.repeats):
                runs.append(one_run(port, args.grower, args.strands, args.screenshot if i == 0 else None))
                print(f"run {i + 1}: {runs[-1]['upload_to_first_frame_s']:.1f} s upload -> first frame "
                      f"(run {runs[-1]['run_total_s']:.1f} s, load {runs[-1]['load1_before']:.2f})", flush=True)
            rates = [status_rate(port, runs[-1]["id"], int(t), args.status_seconds) for t in args.threads.split(",")]
            for r in rates:
                print(f"status: {r['requests_per_s']:.0f} requests/s with {r['threads']} thread(s), "
                      f"median {r['latency_median_ms']:.1f} ms (load {r['load1_before']:.2f})", flush=True)
        finally:
            proc.terminate()
            proc.wait(30)
    out = {
        "benchmark": "bench_serve",
        "device": {"cpu": cpu_model(), "cores": os.cpu_count(), "torch_device": "cpu"},
        "options": {"grower": args.grower, "strands": args.strands, "workers": 1, "photo": "the shipped example"},
        "server_ready_s": round(ready, 3),
        "upload_to_first_frame_s": {"median": statistics.median(r["upload_to_first_frame_s"] for r in runs),
                                    "all": [r["upload_to_first_frame_s"] for r in runs]},
        "runs": [{k: v for k, v in r.items() if k != "id"} for r in runs],
        "status_requests": rates,
    }
    text = json.dumps(out, indent=2)
    if args.json:
        pathlib.Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        pathlib.Path(args.json).write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
