"""The whole job (``pipeline.run``), per stage, cold and warm: the pruned decoder against
the dense one, the CLI's start-up and a batch of photos in one call.

    python bench/bench_run.py --device cpu|cuda --repeats N --json FILE [--dense]
        [--photos N] [--growers net,trace] [--cli] [--match N] [--batch N]

Modes (any combination; the JSON holds one section per mode):

- timing (always): for every path (``fast``; with ``--dense`` also ``dense``, today's path:
  every hull voxel decoded and the networks loaded again for every run) and every grower, a
  fresh worker process runs the job on the shipped example: once cold (the first run in a
  process: weights read, Warp kernels loaded from the on-disk cache or compiled, first
  allocations), then ``--repeats`` times warm, then once on each of ``--photos`` shared
  photos (warm). Outputs are written to a temporary folder with previews, as ``hdhair run``
  does. Workers alternate between the paths, so load changes on a shared machine hit both;
  ``/proc/loadavg`` is recorded beside every worker. Reported: seconds per stage, the stage
  sum, medians over the warm runs, and the process's start-up (imports) for cold runs.
- ``--cli``: wall time of ``python -m pipeline.cli --help`` and of ``python -m pipeline.cli
  run EXAMPLE -o TMP`` (fast and, with ``--dense``, ``--dense``), each a fresh process,
  alternating, ``--cli-repeats`` times; and the time to import ``pipeline.cli.app``.
- ``--match N``: the example and ``N`` shared photos through both decoders in one process
  (same seed): occupancy IoU, the orientation change (mean and max L2 norm of the
  difference over voxels occupied in both), the change of the real-image orientation L1 and
  of the angle error, strand counts. The thresholds of the done-when list are checked.
- ``--batch N``: ``N`` shared photos in one ``hdhair run DIR -o OUT`` call against ``N``
  separate calls (wall seconds, fresh processes, outputs with previews off).

Shared photos: ``HDHAIR_SHARED_DATA/hairseg/lfw/test`` (or ``../shared/data/hairseg``),
evenly spaced (``bench_photos.list_photos``).
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
os.environ.setdefault("WARP_CACHE_PATH", str(ROOT / ".warp-cache"))
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

T_START = time.perf_counter()

import pipeline  # noqa: E402,F401  (before torch, as in the CLI: its OpenMP wait policy applies)
from bench.common import comma_list, cpu_model  # noqa: E402

STAGES = ("preprocess", "irhairnet", "grow_net", "grow_trace", "groom", "metrics", "write")


def loadavg() -> str:
    try:
        return pathlib.Path("/proc/loadavg").read_text().strip()
    except OSError:
        return "unknown"


def shared_photos(n: int):
    """``n`` shared photos of ``hairseg/lfw/test``, evenly spaced (frontal faces: every one
    goes through the whole job; most Figaro photos have no detectable face)."""
    if n <= 0:
        return []
    from bench.bench_photos import list_photos

    base = pathlib.Path(os.environ.get("HDHAIR_SHARED_DATA") or ROOT.parent / "shared" / "data") / "hairseg"
    folder = base / "lfw" / "test"
    if not folder.is_dir():
        raise SystemExit(f"shared photos not found under {base} (set HDHAIR_SHARED_DATA)")
    return list_photos(folder, n)


def _sync(device):
    import torch

    if str(device).startswith("cuda"):
        torch.cuda.synchronize()


def _one_run(image, *, device, grower, dense, out, seed=0):
    from pipeline.job import models
    from pipeline.job.run import run

    if dense:  # today's path: the networks are read again for every run
        models.clear()
    _sync(device)
    t0 = time.perf_counter()
    res = run(image, grower=grower, device=device, out_dir=out, dense=dense, seed=seed)
    _sync(device)
    wall = time.perf_counter() - t0
    t = {k: float(v) for k, v in res.timings.items()}
    return {"wall_s": wall, "stage_sum_s": float(sum(t.values())), "stages_s": t,
            "occupied_voxels": int(res.report["occupied_voxels"]), "num_strands": int(res.strands.num_strands)}


def worker(args) -> dict:
    """One fresh process: cold run, warm repeats on the example, warm runs on the photos."""
    import torch  # noqa: F401

    from pipeline.job.run import EXAMPLE_IMAGE

    import_s = time.perf_counter() - T_START
    tmp = pathlib.Path(tempfile.mkdtemp(prefix="bench_run_"))
    try:
        rows = {"import_s": import_s, "load_before": loadavg()}
        rows["cold"] = _one_run(EXAMPLE_IMAGE, device=args.device, grower=args.grower, dense=args.dense,
                                out=tmp / "cold")
        rows["cold"]["process_to_end_s"] = time.perf_counter() - T_START
        rows["warm"] = [_one_run(EXAMPLE_IMAGE, device=args.device, grower=args.grower, dense=args.dense,
                                 out=tmp / f"warm{k}") for k in range(args.repeats)]
        rows["photos"] = []
        for p in shared_photos(args.photos):
            try:
                r = _one_run(str(p), device=args.device, grower=args.grower, dense=args.dense, out=tmp / p.stem)
            except ValueError as exc:  # no face and no usable mask, empty prediction: recorded
                r = {"error": str(exc)}
            rows["photos"].append({"photo": p.name, **r})
        rows["load_after"] = loadavg()
        return rows
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _median(xs):
    xs = [x for x in xs if x is not None]
    return float(statistics.median(xs)) if xs else None


def summarize(rows: dict) -> dict:
    warm = rows["warm"]
    stages = sorted({k for r in warm for k in r["stages_s"]})
    s = {"warm_stage_sum_median_s": _median([r["stage_sum_s"] for r in warm]),
         "warm_wall_median_s": _median([r["wall_s"] for r in warm]),
         "warm_stages_median_s": {k: _median([r["stages_s"].get(k) for r in warm]) for k in stages},
         "cold_stage_sum_s": rows["cold"]["stage_sum_s"], "cold_stages_s": rows["cold"]["stages_s"],
         "cold_process_s": rows["cold"]["process_to_end_s"], "import_s": rows["import_s"]}
    ok = [r for r in rows["photos"] if "error" not in r]
    if ok:
        s["photos_stage_sum_median_s"] = _median([r["stage_sum_s"] for r in ok])
        s["photos_stages_median_s"] = {k: _median([r["stages_s"].get(k) for r in ok]) for k in stages}
    return s


def _spawn(argv, env=None) -> float:
    t0 = time.perf_counter()
    r = subprocess.run(argv, cwd=ROOT, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(map(str, argv))} failed ({r.returncode}):\n{r.stderr[-2000:]}")
    return wall


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def bench_timing(args, paths) -> dict:
    out = {}
    for grower in args.growers:
        for path in paths:
            out.setdefault(grower, {})[path] = None
        runs = {p: [] for p in paths}
        for path in paths:  # one worker per path, alternating
            with tempfile.NamedTemporaryFile(suffix=".json", delete=False) as f:
                tmp = f.name
            argv = [sys.executable, str(pathlib.Path(__file__)), "--worker", "--json", tmp, "--device", args.device,
                    "--repeats", str(args.repeats), "--photos", str(args.photos), "--grower", grower]
            if path == "dense":
                argv.append("--dense")
            _spawn(argv, _env())
            rows = json.loads(pathlib.Path(tmp).read_text())
            os.unlink(tmp)
            runs[path] = rows
            print(f"[timing] {grower} {path}: warm stage sum {summarize(rows)['warm_stage_sum_median_s']:.2f} s "
                  f"(load {rows['load_before']})", file=sys.stderr, flush=True)
        for path in paths:
            out[grower][path] = {"summary": summarize(runs[path]), "runs": runs[path]}
        if "dense" in paths:
            f, d = out[grower]["fast"]["summary"], out[grower]["dense"]["summary"]
            out[grower]["ratio_fast_over_dense"] = {
                "warm_stage_sum": f["warm_stage_sum_median_s"] / d["warm_stage_sum_median_s"],
                "warm_irhairnet": f["warm_stages_median_s"]["irhairnet"] / d["warm_stages_median_s"]["irhairnet"],
                "cold_process": f["cold_process_s"] / d["cold_process_s"]}
    return out


def bench_cli(args, paths) -> dict:
    from pipeline.paths import EXAMPLE_IMAGE

    py, env = sys.executable, _env()
    res = {"help_s": [], "import_app_s": [], **{f"run_{p}_s": [] for p in paths}, "load": []}
    tmp = pathlib.Path(tempfile.mkdtemp(prefix="bench_cli_"))
    try:
        for k in range(args.cli_repeats):
            res["load"].append(loadavg())
            res["help_s"].append(_spawn([py, "-m", "pipeline.cli", "--help"], env))
            res["import_app_s"].append(_spawn([py, "-c", "import pipeline.cli.app"], env))
            for p in paths:
                argv = [py, "-m", "pipeline.cli", "run", str(EXAMPLE_IMAGE), "-o", str(tmp / f"{p}{k}"),
                        "--device", args.device] + (["--dense"] if p == "dense" else [])
                res[f"run_{p}_s"].append(_spawn(argv, env))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    res["median"] = {k: _median(v) for k, v in res.items() if k.endswith("_s")}
    if "dense" in paths:
        res["median"]["ratio_run_fast_over_dense"] = res["median"]["run_fast_s"] / res["median"]["run_dense_s"]
    return res


def _match_summary(rows) -> dict:
    ok = [r for r in rows if "error" not in r]
    if not ok:
        return {"rows": rows, "photos_compared": 0}
    return {"rows": rows, "photos_compared": len(ok),
            "min_occupancy_iou": min(r["occupancy_iou"] for r in ok),
            "max_orientation_l2_mean": max(r["orientation_l2_mean"] for r in ok),
            "max_real_image_l1_change": max((r["real_image_l1_change"] or 0.0) for r in ok),
            "meets_thresholds": all(r["occupancy_iou"] >= 0.99 and r["orientation_l2_mean"] <= 0.005
                                    and (r["real_image_l1_change"] or 0.0) <= 0.005 for r in ok)}


def bench_match(args, checkpoint=None) -> dict:
    """The ``--match`` section; ``checkpoint(section)`` is called after every photo."""
    import numpy as np

    from pipeline.job.run import EXAMPLE_IMAGE, run

    rows = []
    for p in [EXAMPLE_IMAGE] + shared_photos(args.match):
        row = {"photo": pathlib.Path(p).name}
        try:
            r = {d: run(str(p), device=args.device, dense=d, previews=False, seed=0, grower="net")
                 for d in (True, False)}
        except ValueError as exc:
            rows.append({**row, "error": str(exc)})
            continue
        od, of = r[True].occupancy.cpu().numpy() > 0, r[False].occupancy.cpu().numpy() > 0
        both = od & of
        diff = np.linalg.norm(r[True].orientation.cpu().numpy()[both] - r[False].orientation.cpu().numpy()[both],
                              axis=-1)
        md, mf = r[True].report["metrics"], r[False].report["metrics"]

        def change(k):
            return None if md[k] is None or mf[k] is None else abs(md[k] - mf[k])

        row.update(occupancy_iou=float(both.sum() / max(1, (od | of).sum())), occupied_dense=int(od.sum()),
                   occupied_fast=int(of.sum()), orientation_l2_mean=float(diff.mean()) if diff.size else 0.0,
                   orientation_l2_max=float(diff.max()) if diff.size else 0.0,
                   real_image_l1_dense=md["orientation_l1"], real_image_l1_fast=mf["orientation_l1"],
                   real_image_l1_change=change("orientation_l1"), angle_error_change_deg=change("angle_error_deg"),
                   strands_dense=r[True].strands.num_strands, strands_fast=r[False].strands.num_strands,
                   irhairnet_s={"dense": r[True].timings["irhairnet"], "fast": r[False].timings["irhairnet"]})
        rows.append(row)
        print(f"[match] {row['photo']}: IoU {row['occupancy_iou']:.4f}, ori L2 {row['orientation_l2_mean']:.2e}, "
              f"L1 change {row['real_image_l1_change']}", file=sys.stderr, flush=True)
        if checkpoint is not None:
            checkpoint(dict(_match_summary(rows), complete=False))
    return dict(_match_summary(rows), complete=True)


def bench_batch(args) -> dict:
    py, env = sys.executable, _env()
    photos = shared_photos(args.batch)
    tmp = pathlib.Path(tempfile.mkdtemp(prefix="bench_batch_"))
    try:
        src = tmp / "photos"
        src.mkdir()
        for p in photos:
            shutil.copy(p, src / p.name)
        load0 = loadavg()
        t_batch = _spawn([py, "-m", "pipeline.cli", "run", str(src), "-o", str(tmp / "batch"), "--no-previews",
                          "--device", args.device], env)
        load1 = loadavg()
        t_sep = 0.0
        for p in photos:
            t_sep += _spawn([py, "-m", "pipeline.cli", "run", str(src / p.name), "-o", str(tmp / "sep" / p.stem),
                             "--no-previews", "--device", args.device], env)
        done = sorted(d.name for d in (tmp / "batch").iterdir() if (d / "manifest.json").is_file())
        return {"photos": [p.name for p in photos], "one_call_s": t_batch, "separate_calls_s": t_sep,
                "ratio_one_over_separate": t_batch / t_sep, "folders_complete": len(done),
                "load_before": load0, "load_between": load1, "load_after": loadavg()}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--device", default="cpu", choices=("cpu", "cuda"))
    p.add_argument("--repeats", type=int, default=5, help="warm runs of the example per path (default 5)")
    p.add_argument("--json", required=True, help="write the result here")
    p.add_argument("--dense", action="store_true", help="also time today's dense decoder, side by side")
    p.add_argument("--photos", type=int, default=2, help="shared photos per timing worker (default 2)")
    p.add_argument("--growers", type=lambda s: comma_list(s, ("net", "trace"), "grower"), default=["net"])
    p.add_argument("--cli", action="store_true", help="time the CLI's start-up and a whole CLI run")
    p.add_argument("--cli-repeats", type=int, default=3, help="fresh CLI processes per path (default 3)")
    p.add_argument("--match", type=int, default=None, metavar="N",
                   help="compare fast and dense outputs on the example and N shared photos")
    p.add_argument("--batch", type=int, default=None, metavar="N",
                   help="N shared photos in one CLI call against N separate calls")
    p.add_argument("--no-timing", action="store_true", help="skip the timing workers")
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--grower", default="net", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.worker:
        pathlib.Path(a.json).write_text(json.dumps(worker(a)))
        return 0
    import torch

    paths = ["fast", "dense"] if a.dense else ["fast"]
    dev_name = torch.cuda.get_device_name(0) if a.device == "cuda" else cpu_model()
    res = {"bench": "run", "device": a.device, "device_name": dev_name, "platform": platform.platform(),
           "cpu_count": os.cpu_count(), "torch": torch.__version__, "torch_threads": torch.get_num_threads(),
           "repeats": a.repeats, "load_start": loadavg(), "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY"),
           "paths": {"fast": "pruned decoder (coarse to fine in the visual hull), models cached per process",
                     "dense": "every hull voxel decoded, networks read for every run (the earlier path)"}}
    if not a.no_timing:
        res["timing"] = bench_timing(a, paths)
    if a.cli:
        res["cli"] = bench_cli(a, paths)
    out = pathlib.Path(a.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    if a.match is not None:
        res["match"] = bench_match(a, checkpoint=lambda m: out.write_text(json.dumps(dict(res, match=m), indent=1)))
    if a.batch:
        res["batch"] = bench_batch(a)
    res["load_end"] = loadavg()
    out.write_text(json.dumps(res, indent=1) + "\n")
    brief = {k: v for k, v in res.items() if k not in ("timing", "cli", "match", "batch")}
    for g, t in res.get("timing", {}).items():
        brief[f"timing_{g}"] = {k: (v["summary"] if isinstance(v, dict) and "summary" in v else v) for k, v in t.items()}
    if "cli" in res:
        brief["cli"] = res["cli"]["median"]
    if "match" in res:
        brief["match"] = {k: v for k, v in res["match"].items() if k != "rows"}
    if "batch" in res:
        brief["batch"] = res["batch"]
    print(json.dumps(brief, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
