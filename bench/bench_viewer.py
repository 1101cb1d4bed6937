"""Viewer page benchmark (project issue 31): page size and time from navigation start to the
first drawn frame in headless Chromium (software WebGL), the page of this checkout side by
side with the page of an earlier commit, for the same strands, in one run.

    python bench/bench_viewer.py [--strands 10000] [--points 100] [--repeats 5]
                                 [--baseline REF] [--json OUT]

Strands: the generator's ``long_wavy`` style (seed 0, ``--points`` points per strand; the
page shows at most ``DEFAULT_MAX_POINTS``, thinned along each strand). Pages: this
checkout's ``pipeline.viewer.page.build_page`` (bust included) and, with ``--baseline REF``
(default: the commit before the preview first frame; ``none`` to skip), the same data in
``REF``'s ``pipeline/viewer/viewer.html`` (read with ``git show``) as that template reads
it: one data block (the bust moved into it, no preview), the points as they are for a
template that inflates them (``DecompressionStream``), else as plain int16 codes. Each repeat opens every page once, alternating, in a fresh ``chromium --headless
--disable-gpu`` (SwiftShader WebGL) driven over the DevTools pipe
(:class:`pipeline.viewer.headless.Browser`), and waits for the page to finish.

Reported per page, medians over the repeats (all values kept), from the page's own
``performance.now()`` marks (ms since navigation start, real time):

- ``load_ms``: navigation -> the block the first frame is drawn from is parsed (file read,
  HTML parse up to it: the small first block for a page with a preview, the data block
  otherwise; the GL context, shaders and pipeline warm-up run before it, in the pages since
  8043658);
- ``js_decode_ms``: that block's JSON parse and the strands' decoding and buffer build
  (base64 -> typed arrays, tangents, index, upload calls);
- ``js_other_ms``: the rest of the script before the frame is waited on: bust, camera and
  controls, the draw calls;
- ``draw_ms``: draw issued -> frame finished (``readPixels`` waits for the GPU process);
- ``first_frame_ms``: their sum, the first frame with strands (``first_frame_kind``:
  ``preview``, ``coarse`` or ``full``); ``shown_ms``: the first animation frame after it
  (the page composited); ``data_ms``: the data block parsed; ``full_frame_ms``: the frame
  with every point, where the first frame is a preview or a coarse level;
- ``cpu_s``: CPU seconds (user + system) of the whole browser from navigation until the page
  is done (full frame included), a measure of the work that load on the machine does not
  stretch the way it stretches wall time.

One more run per page with ``#bench=3`` gives the mean redraw time. The JSON names the
device (CPU model, cores, the WebGL renderer), the 1-minute load average before every run,
the process's niceness and CPU affinity (run under ``nice``/``taskset`` to change them).
"""
from __future__ import annotations

import argparse
import base64
import json
import os
import pathlib
import platform
import re
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
os.environ.setdefault("WARP_CACHE_PATH", str(ROOT / ".warp-cache"))
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from bench.common import cpu_model  # noqa: E402
from pipeline.viewer import headless  # noqa: E402
from pipeline.viewer.page import DATA_MARK, build_page, decode_points  # noqa: E402

#: main before the preview first frame (3.7 s to its coarse first frame, docs/bench/viewer_cpu.json
#: of that commit); ec239b94eb9acf800c1d6c5fa95ace2f0566c848 is main before any startup work
BASELINE_REF = "f0c34e74828c37a0b8430416a071366c8ca4296d"
DATA_RE = re.compile(r'(<script type="application/json" id="hdhair-data">)(.*?)(</script>)', re.S)
FIRST_RE = re.compile(r'<script type="application/json" id="hdhair-first">(.*?)</script>', re.S)


def baseline_page(html: str, ref: str) -> str:
    """The data of page ``html`` in the viewer template of git commit ``ref``, laid out as
    that template reads it (module docstring)."""
    r = subprocess.run(["git", "-C", str(ROOT), "show", f"{ref}:pipeline/viewer/viewer.html"],
                       capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"cannot read the viewer template of {ref!r}: {r.stderr.strip()}")
    template = r.stdout
    if template.count(DATA_MARK) != 1:
        raise RuntimeError(f"the viewer template of {ref!r} lacks the data mark {DATA_MARK}")
    m = DATA_RE.search(html)
    if m is None:
        raise RuntimeError("the page has no data block")
    d = json.loads(m.group(2))
    first = FIRST_RE.search(html)
    if first is not None and "bust" in json.loads(first.group(1)):
        d["bust"] = json.loads(first.group(1))["bust"]
    if "DecompressionStream" not in template:  # plain int16 codes (the layout before 83256a6)
        counts = np.frombuffer(base64.b64decode(d["counts"]), "<u4")
        q = decode_points(base64.b64decode(d["points"]), counts)
        d["points"] = base64.b64encode(q.astype("<i2").tobytes()).decode("ascii")
    # the same escaping as build_page
    text = json.dumps(d, separators=(",", ":")).replace("<", "\\u003c").replace("://", ":\\/\\/")
    return template.replace(DATA_MARK, text)


def split(phases: dict) -> dict:
    """The page's phase marks (ms since navigation) -> the durations of the module docstring."""
    p = phases
    if "first_decoded" in p:  # a preview drawn from the first block
        loaded = p["first_data"]
        decode = (p["first_parsed"] - loaded) + (p["first_decoded"] - p["bust"])
    elif "first_data" in p:  # this layout without a preview: the bust decoded before "data"
        loaded = p["data"]
        decode = p["strands"] - loaded
    else:  # earlier layouts: the bust decoded after the data block's parse
        loaded = p.get("data", p["start"])  # the data block is parsed; the script may start earlier
        strands0 = p.get("bust", p["context"])  # the strands' decoding starts after the bust's
        decode = (p["parsed"] - loaded) + (p["strands"] - strands0)
    out = {"load_ms": loaded, "js_decode_ms": decode, "js_other_ms": p["drawn"] - loaded - decode,
           "draw_ms": p["first_frame"] - p["drawn"], "first_frame_ms": p["first_frame"]}
    for key, mark in (("shown_ms", "first_shown"), ("data_ms", "data"), ("full_frame_ms", "full_frame")):
        if mark in p:
            out[key] = p[mark]
    return {k: round(v, 1) for k, v in out.items()}


def run_page(path: pathlib.Path, hash_: str, size) -> dict:
    load = os.getloadavg()[0]
    out = headless.page_report(path, hash_, size)
    rep, data = out["report"], out["data"]
    if rep:
        phases, err = rep.get("phases", {}), rep.get("error")
    else:  # a page without window.hdhairReport reports in its body's data attributes
        phases, err = json.loads(data.get("phases", "{}")), data.get("error")
    if err or "first_frame" not in phases:
        raise RuntimeError(f"{path.name}: the page reported no first frame: {out}")
    row = split(phases)
    row.update(cpu_s=round(out["cpu_s"], 2), load_avg_1min=round(load, 2))
    if rep:
        row["first_frame_coarse"] = bool(rep.get("first_frame_coarse"))
        row["first_frame_kind"] = rep.get("first_frame_kind") or ("coarse" if rep.get("first_frame_coarse") else "full")
        if rep.get("preview_points"):
            row.update(preview_strands=rep["preview_strands"], preview_points=rep["preview_points"])
        row["renderer"] = rep.get("renderer")
        for k in ("redraw_ms", "redraw_coarse_ms"):
            if rep.get(k) is not None:
                row[k] = round(rep[k], 1)
    elif "redrawMs" in data:
        row["redraw_ms"] = float(data["redrawMs"])
    return row


def summarise(rows) -> dict:
    keys = [k for k, v in rows[0].items() if isinstance(v, (int, float)) and not isinstance(v, bool)]
    out = {f"{k}_median": round(statistics.median(r[k] for r in rows if k in r), 2) for k in keys}
    out["runs"] = rows
    return out


def device() -> dict:
    ver = subprocess.run([headless.chromium_path(), "--version"], capture_output=True, text=True).stdout.strip()
    return {"cpu_model": cpu_model(), "cpu_count": os.cpu_count(),
            "cpu_affinity": len(os.sched_getaffinity(0)), "niceness": os.nice(0), "chromium": ver,
            "platform": platform.platform()}


def bench(n: int, points: int, repeats: int, ref: str, size, tmp: pathlib.Path) -> dict:
    from pipeline.data.synth import generate

    strands = generate("long_wavy", seed=0, n_strands=n, points_per_strand=points)
    t0 = time.perf_counter()
    html = build_page(strands, title=f"bench {n}")
    build_s = time.perf_counter() - t0
    pages = {"optimised": html}
    if ref != "none":
        pages["baseline"] = baseline_page(html, ref)
    paths = {}
    for name, text in pages.items():
        paths[name] = tmp / f"{name}_{n}.html"
        paths[name].write_text(text, encoding="utf-8")
    rows = {name: [] for name in pages}
    for i in range(repeats):
        for name in (sorted(pages) if i % 2 else sorted(pages, reverse=True)):
            rows[name].append(run_page(paths[name], "view=front", size))
    res = {"strands": n, "points": strands.num_points, "build_s": round(build_s, 3), "pages": {}}
    for name in pages:
        redraw = run_page(paths[name], "view=front&bench=3", size)
        res["pages"][name] = {"page_bytes": len(pages[name].encode()), **summarise(rows[name]),
                              "redraw": {k: v for k, v in redraw.items() if k.startswith("redraw")}}
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--strands", default="10000", help="strand counts, comma-separated")
    ap.add_argument("--points", type=int, default=100, help="points per generated strand")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--baseline", default=BASELINE_REF, help="git commit of the page to compare, or none")
    ap.add_argument("--json", help="write the results here (default: print)")
    args = ap.parse_args(argv)
    if headless.chromium_path() is None:
        print("bench_viewer: chromium is not installed (apt-get install chromium)", file=sys.stderr)
        return 2
    size = (800, 600)
    uptime_before = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    with tempfile.TemporaryDirectory() as d:
        results = [bench(int(c), args.points, args.repeats, args.baseline, size, pathlib.Path(d))
                   for c in args.strands.split(",") if c]
    dev = device()
    dev["webgl_renderer"] = next((r.get("renderer") for res in results for r in res["pages"]["optimised"]["runs"]), None)
    out = {"bench": "viewer", "device": dev, "chromium_flags": list(headless.FLAGS), "window": list(size),
           "baseline_ref": args.baseline, "uptime_before": uptime_before,
           "uptime_after": subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip(),
           "results": results}
    text = json.dumps(out, indent=2)
    if args.json:
        pathlib.Path(args.json).write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
