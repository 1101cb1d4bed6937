"""Strand-quality benchmark in the form of HairBench-3D (project issue 30): the main job's
networks and growers on held-out synthetic samples, scored against their own strands.

    python bench/bench_quality.py --data DIR --json OUT [--markdown MD] [--quick]
        [--weights W] [--growers net,trace] [--count N] [--strands K] [--gt-strands G]
        [--seed 31000] [--device cpu|cuda] [--rootings scalp,volume] [--fit off|on|on,off|no-PART]

Data: the first ``--count`` samples ``DIR/sample_XXXXXX.npz`` of a dataset built by
:func:`pipeline.data.dataset.build_dataset` with ``--seed`` (default 31000; the training
sets used seeds 1000-17000, which the bench refuses), ``--gt-strands`` strands per
hairstyle and no augmentation (canonical head coordinates, as HairBench-3D: the training
augmentation scales and turns the hair but not the bust, which moves augmented roots
4-6 mm off the scalp); missing samples are built first (resumable), and samples of another
strand count or with augmentation are refused. Per sample:

1. input: the sample's stored network inputs (``gabor_theta_256``, ``mask_256``,
   ``bust_depth_256``, ``luminance_512``: what the training loop feeds IRHairNet) ->
   :func:`pipeline.job.run.predict` (fields, once per sample);
2. per grower, rooting (``--rootings``, default ``scalp``, the main job's) and photo fit
   (``--fit``, default off; ``on`` fits the fields to the sample's own render,
   :func:`pipeline.job.run.fit_to_photo`, and branches strands into visible hair no scalp
   strand reached, as the main job does): :func:`pipeline.job.run.grow` with ``--strands``
   roots/seeds (the main job's growth, rooting and pruning);
3. metrics against the sample's strands (the ground truth): Chamfer (mm) and F-scores at
   (2 mm, 20 deg), (3 mm, 30 deg), (4 mm, 40 deg) on 1 mm samples
   (:mod:`pipeline.metrics.strands`); F on hidden hair and side/back silhouette IoU
   (:mod:`pipeline.metrics.views`); export round trip (:mod:`pipeline.metrics.export`);
   and, when :mod:`pipeline.metrics.asset` exists, penetration / roots / lengths
   (also for the ground truth, as a check of the measure);
4. seconds of every stage.

The JSON is keyed by grower (``GROWER`` for scalp rooting, ``GROWER/volume`` for volume
seeds, ``+fit`` appended with the photo fit) then metric: ``growers[g]["metrics"][name] = {"mean", "per_sample"}`` (shares in
[0, 1], distances in mm) and ``growers[g]["seconds"][stage]``.
The Markdown table puts the means beside the published HairBench-3D rows, which come from
other data (1,551 held-out hairstyles of that benchmark) and are not comparable number
for number.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import os
import pathlib
import platform
import subprocess
import sys
import time
import types

ROOT = pathlib.Path(__file__).resolve().parents[1]
os.environ.setdefault("WARP_CACHE_PATH", str(ROOT / ".warp-cache"))
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from bench.common import comma_list, cpu_model  # noqa: E402
from kernels.grid import HairGrid  # noqa: E402
from kernels.interop import init as warp_init  # noqa: E402
from kernels.strands import Strands  # noqa: E402
from pipeline.data.dataset import build_dataset, load_sample, sample_meta, sample_path  # noqa: E402
from pipeline.job.run import GROWERS, cover_photo, fit_limits, fit_to_photo, grow, predict  # noqa: E402
from pipeline.metrics.export import export_check  # noqa: E402
from pipeline.metrics.strands import BENCH_STEP_M, STRAND_THRESHOLDS, StrandSamples, strand_chamfer_mm, strand_f_score  # noqa: E402
from pipeline.metrics.views import front_surface_depth, invisible_f_score, silhouette_iou  # noqa: E402

#: dataset seeds of the training sets: never a held-out set
TRAINING_SEEDS = range(1000, 17001)
HELDOUT_SEED = 31000
QUICK = dict(count=1, strands=2000, gt_strands=2000)
FULL = dict(count=10, strands=10000, gt_strands=10000)
#: query points stored per built sample (the bench needs none; the file format wants some)
SAMPLE_POINTS = dict(n_near=1000, n_uniform=1000, n_column=1000)
#: HairBench-3D (SAFE-Hair, NeurIPS 2026): Chamfer mm, F@4mm/40deg %, F invisible %,
#: silhouette IoU, penetration %, root distance mm, valid roots %, export success %
PUBLISHED = {
    "NeuralHDHair": (4.36, 71.8, 56.2, 0.824, 6.1, 3.8, 82.1, 71.3),
    "HairStep": (4.48, 70.6, 59.4, 0.872, 7.2, 2.9, 87.4, 76.8),
    "DiffLocks": (3.91, 76.5, 63.8, 0.847, 5.4, 2.4, 89.6, 82.5),
    "Im2Haircut": (3.74, 77.9, 66.1, 0.861, 4.8, 1.7, 93.2, 88.1),
    "SAFE-Hair": (3.28, 81.7, 69.8, 0.884, 3.9, 0.2, 99.8, 99.6),
}
#: table column -> (metric key in the JSON, scale to the column's unit, format)
COLUMNS = (
    ("Chamfer mm", "chamfer_mm", 1.0, "{:.2f}"),
    ("F@4mm,40deg %", "f_4mm_40deg", 100.0, "{:.1f}"),
    ("F invisible %", "f_invisible_4mm_40deg", 100.0, "{:.1f}"),
    ("silhouette IoU", "silhouette_iou", 1.0, "{:.3f}"),
    ("penetration %", "penetration_points", 100.0, "{:.1f}"),
    ("root distance mm", "root_distance_mm_median", 1.0, "{:.1f}"),
    ("valid roots %", "valid_roots", 100.0, "{:.1f}"),
    ("export success %", "export_success", 100.0, "{:.1f}"),
)
GROWER_LABELS = {"net": "hdhair GrowingNet", "trace": "hdhair Warp tracer"}
ROOTINGS = ("scalp", "volume")


#: ``--fit`` values: off, on, or on without one part of the fit (an ablation)
FIT_PARTS = ("outline", "direction", "length", "roots", "cover", "trim")
FIT_CHOICES = ("on", "off") + tuple(f"no-{p}" for p in FIT_PARTS)


def run_key(grower: str, rooting: str, fit="off") -> str:
    """The JSON key of one grower, rooting and photo fit: the grower for scalp rooting (the
    main job's), ``grower/rooting`` otherwise; ``+fit`` when the photo fit ran (``+fit-no-PART``
    without one of its parts)."""
    fit = {True: "on", False: "off"}.get(fit, fit)
    return ((grower if rooting == "scalp" else f"{grower}/{rooting}")
            + ("" if fit == "off" else "+fit" if fit == "on" else f"+fit-{fit}"))


def fit_switches(fit: str) -> dict:
    """``--fit`` value -> on/off of each of :data:`FIT_PARTS`."""
    return {p: fit != f"no-{p}" for p in FIT_PARTS}


def run_label(key: str) -> str:
    key, plus, fit = key.partition("+")
    g, _, rooting = key.partition("/")
    part = fit.partition("-")[2].removeprefix("no-")
    return (GROWER_LABELS.get(g, g) + (f", {rooting} seeds (no rooting)" if rooting else "")
            + ((", photo fit" + (f" without {part}" if part else "")) if plus else ""))


def _tkey(d: float, a: float) -> str:
    return f"{d * 1000:g}mm_{a:g}deg"


# ----------------------------------------------------------------------------- environment
def environment(device: torch.device) -> dict:
    cpu = cpu_model()
    import warp as wp

    env = {"device": str(device), "torch": torch.__version__, "warp": wp.config.version,
           "python": platform.python_version(), "cpu_model": cpu, "cpu_count": os.cpu_count(),
           "torch_threads": torch.get_num_threads(), "load_avg_start": list(os.getloadavg())}
    env["device_name"] = torch.cuda.get_device_name(device) if device.type == "cuda" else cpu
    try:
        env["git_commit"] = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True,
                                           text=True, timeout=10).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        env["git_commit"] = None
    return env


# ----------------------------------------------------------------------------- data
def heldout_samples(data: pathlib.Path, count: int, seed: int, gt_strands: int, n_orient: int,
                    styles=None, render: str = "plain"):
    """Paths of samples 0..count-1 of the held-out set in ``data`` (built when missing)."""
    if seed in TRAINING_SEEDS:
        raise SystemExit(f"--seed {seed} is a training seed ({TRAINING_SEEDS.start}-{TRAINING_SEEDS.stop - 1}): "
                         f"use a held-out seed such as {HELDOUT_SEED}")
    missing = [k for k in range(count) if not sample_path(data, k).exists()]
    if missing:
        print(f"building {len(missing)} held-out samples in {data} (seed {seed})", flush=True)
    t0 = time.perf_counter()
    paths = build_dataset(data, count, seed=seed, progress=False, n_strands=gt_strands, n_orient=n_orient,
                          augment=False, styles=styles, render=render, **SAMPLE_POINTS)
    build_s = time.perf_counter() - t0
    for p in paths:
        meta = sample_meta(load_sample(p))
        if int(meta.get("n_strands", -1)) != gt_strands:
            raise SystemExit(f"{p} holds {meta.get('n_strands')} strands, --gt-strands is {gt_strands}: "
                             f"use another --data folder")
        aug = meta.get("augmentation", {})
        if aug.get("flip") or aug.get("scale", 1.0) != 1.0 or aug.get("rotation_deg", 0.0) != 0.0:
            raise SystemExit(f"{p} was built with augmentation {aug}: the held-out set must be unaugmented "
                             f"(use another --data folder)")
    return paths, build_s, len(missing)


def sample_inputs(sample: dict) -> types.SimpleNamespace:
    """The sample's stored network inputs in the fields :func:`pipeline.job.run.predict` and
    the photo fit (:mod:`pipeline.fit`, which also reads the Gabor confidence) read."""
    return types.SimpleNamespace(theta_256=sample["gabor_theta_256"].astype(np.float32),
                                 mask_256=sample["mask_256"].astype(bool),
                                 bust_depth_256=sample["bust_depth_256"].astype(np.float32),
                                 luminance_fine=sample["luminance_512"].astype(np.float32),
                                 confidence_256=sample["gabor_conf_256"].astype(np.float32))


def asset_module():
    """:func:`pipeline.metrics.asset.asset_metrics` when that module exists, else None."""
    if importlib.util.find_spec("pipeline.metrics.asset") is None:
        return None
    from pipeline.metrics.asset import asset_metrics

    return asset_metrics


# ----------------------------------------------------------------------------- metrics
def strand_metrics(pred: Strands, gt: Strands, gt_samples: StrandSamples, surface: np.ndarray,
                   grid: HairGrid, device, asset, timings: dict) -> dict:
    """Flat ``{metric: value}`` of one prediction against one ground truth."""
    m: dict = {"num_strands": pred.num_strands, "length_mean_m": float(pred.lengths().mean()) if pred.num_strands else 0.0}
    t = time.perf_counter()
    ps = StrandSamples.of(pred, BENCH_STEP_M)
    m["chamfer_mm"] = strand_chamfer_mm(ps, gt_samples, device=device)
    timings["chamfer"] = time.perf_counter() - t
    t = time.perf_counter()
    for d, a in STRAND_THRESHOLDS:
        f = strand_f_score(ps, gt_samples, d, a, device=device)
        k = _tkey(d, a)
        m[f"precision_{k}"], m[f"recall_{k}"], m[f"f_{k}"] = f["precision"], f["recall"], f["f"]
    timings["f_score"] = time.perf_counter() - t
    t = time.perf_counter()
    inv = invisible_f_score(ps, gt, grid=grid, surface_depth=surface, gt_samples=gt_samples, device=device)
    m["precision_invisible_4mm_40deg"], m["recall_invisible_4mm_40deg"] = inv["precision"], inv["recall"]
    m["f_invisible_4mm_40deg"] = inv["f"]
    m["hidden_gt_share"] = inv["hidden_gt_share"]
    timings["f_invisible"] = time.perf_counter() - t
    t = time.perf_counter()
    iou = silhouette_iou(pred, gt, grid=grid)
    m["silhouette_iou"] = iou.pop("mean")
    for k, v in iou.items():
        m[f"silhouette_iou_{k}"] = v
    timings["silhouette"] = time.perf_counter() - t
    m.update(asset_and_export(pred, asset, timings))
    return m


def asset_and_export(strands: Strands, asset, timings: dict) -> dict:
    m = {}
    t = time.perf_counter()
    ex = export_check(strands)
    m["export_success"] = ex["success"]
    m["export_formats_checked"] = ex["checked"]
    m["export_failures"] = {f: v["error"] for f, v in ex["formats"].items() if v.get("ok") is False}
    timings["export"] = time.perf_counter() - t
    if asset is not None:
        t = time.perf_counter()
        a = asset(strands)
        for k in ("penetration_points", "penetration_points_0p5mm", "penetration_strands", "valid_roots"):
            m[k] = a[k]
        m["root_distance_mm_median"] = a["root_distance_mm"]["median"]
        m["root_distance_mm_p95"] = a["root_distance_mm"]["p95"]
        timings["asset"] = time.perf_counter() - t
    return m


def aggregate(rows: list) -> dict:
    """[{metric: value}] per sample -> {metric: {"mean", "per_sample"}} for numeric metrics."""
    out = {}
    for k in rows[0]:
        vals = [r[k] for r in rows]
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
            out[k] = {"mean": float(np.mean(vals)), "per_sample": [float(v) for v in vals]}
        else:
            out[k] = {"per_sample": vals}
    return out


# ----------------------------------------------------------------------------- table
def markdown(result: dict) -> str:
    s = result["settings"]
    head = "| method | data | " + " | ".join(c[0] for c in COLUMNS) + " |"
    lines = [head, "|" + " --- |" * (len(COLUMNS) + 2)]
    ours = f"this project's held-out synthetic set ({result['samples_measured']} samples, seed {s['seed']})"
    for g, r in result["growers"].items():
        cells = []
        for _, key, scale, fmt in COLUMNS:
            v = r["metrics"].get(key, {}).get("mean")
            cells.append(fmt.format(v * scale) if v is not None else "n/a")
        lines.append(f"| {run_label(g)} | {ours} | " + " | ".join(cells) + " |")
    for name, vals in PUBLISHED.items():
        cells = [fmt.format(v) for (_, _, _, fmt), v in zip(COLUMNS, vals)]
        lines.append(f"| {name} (published) | HairBench-3D (1,551 held-out hairstyles) | " + " | ".join(cells) + " |")
    g0 = result.get("ground_truth", {}).get("metrics", {})
    notes = [
        "",
        f"Ours: `{result['command']}`, {result['environment']['device_name']} "
        f"({result['environment']['device']}); {s['strands']} roots per run, ground truth "
        f"{s['gt_strands']} strands per hairstyle; means over samples. Published rows: SAFE-Hair "
        "(NeurIPS 2026), HairBench-3D, other data and other hairstyles: not comparable number "
        "for number.",
    ]
    if "penetration_points" in g0:
        notes.append(f"Asset measures on the ground-truth strands themselves: penetration "
                     f"{100 * g0['penetration_points']['mean']:.1f} %, valid roots "
                     f"{100 * g0['valid_roots']['mean']:.1f} %, root distance "
                     f"{g0['root_distance_mm_median']['mean']:.1f} mm.")
    elif not result["asset_metrics"]:
        notes.append("Penetration and root columns: n/a (pipeline.metrics.asset not present).")
    secs = "; ".join(f"{g}: " + ", ".join(f"{k} {v['mean']:.1f}" for k, v in r["seconds"].items())
                     for g, r in result["growers"].items())
    notes.append(f"Seconds per sample: predict {result['seconds']['predict']['mean']:.1f}; {secs}.")
    return "\n".join(lines + notes) + "\n"


# ----------------------------------------------------------------------------- main
def _growers(text: str):
    return comma_list(text, GROWERS, "grower(s)")


def _fits(text: str):
    return comma_list(text, FIT_CHOICES, "--fit")


def _rootings(text: str):
    return comma_list(text, ROOTINGS, "rooting(s)")


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True, help="held-out sample folder (built there when missing)")
    ap.add_argument("--json", required=True, help="output JSON file")
    ap.add_argument("--markdown", default=None, help="also write the Markdown table to this file")
    ap.add_argument("--quick", action="store_true", help=f"small form: {QUICK}")
    ap.add_argument("--weights", default=None, help="weights folder (default: the shipped weights/)")
    ap.add_argument("--growers", type=_growers, default=list(GROWERS))
    ap.add_argument("--count", type=int, default=None, help="held-out samples")
    ap.add_argument("--strands", type=int, default=None, help="roots/seeds per run")
    ap.add_argument("--gt-strands", type=int, default=None, help="strands per held-out hairstyle")
    ap.add_argument("--seed", type=int, default=HELDOUT_SEED, help="held-out dataset seed")
    ap.add_argument("--n-orient", type=int, default=180, help="Gabor bank of built samples (training: 180)")
    ap.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    ap.add_argument("--styles", default=None,
                    help="comma-separated style families of built samples (default: the training mix; "
                         "'all' for the 12 families)")
    ap.add_argument("--render", default="plain", choices=["plain", "photo"],
                    help="renders of built samples: plain (default) or photo-like")
    ap.add_argument("--fit", type=_fits, default=["off"],
                    help="photo fit of the runs: off (default: the network's fields), on, or on,off "
                         "(both on the same prediction); no-PART runs the fit without one part ("
                         + ", ".join(FIT_PARTS) + ")")
    ap.add_argument("--rootings", type=_rootings, default=["scalp"],
                    help="comma-separated: scalp (roots on the scalp, the main job's) and/or volume (seeds in the volume)")
    a = ap.parse_args(argv)
    for k, lo, hi in (("count", 1, 2000), ("strands", 1, 1_000_000), ("gt_strands", 1, 1_000_000),
                      ("n_orient", 4, 720)):
        v = getattr(a, k)
        if v is not None and not lo <= v <= hi:
            ap.error(f"--{k.replace('_', '-')} must be in [{lo}, {hi}], got {v}")
    if a.device == "cuda" and not torch.cuda.is_available():
        ap.error("--device cuda but torch sees no CUDA device")
    return a


def write_result(result: dict, a, rows, secs, gt_rows, gt_secs, predict_s, complete: bool) -> None:
    """Aggregate the samples measured so far into ``result`` and write the JSON (and Markdown)."""
    result["samples_measured"] = len(predict_s)
    result["complete"] = bool(complete)
    result["seconds"] = {"predict": {"mean": float(np.mean(predict_s)), "per_sample": predict_s}}
    result["growers"] = {g: {"label": run_label(g), "metrics": aggregate(rows[g]),
                             "seconds": aggregate(secs[g])} for g in rows}
    result["ground_truth"] = {"metrics": aggregate(gt_rows), "seconds": aggregate(gt_secs)}
    result["environment"]["load_avg_end"] = list(os.getloadavg())
    result["markdown"] = markdown(result)
    out = pathlib.Path(a.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    if a.markdown:
        pathlib.Path(a.markdown).write_text(result["markdown"])


def main(argv=None) -> dict:
    a = parse_args(argv)
    warp_init()
    cfg = dict(QUICK if a.quick else FULL)
    for k in ("count", "strands", "gt_strands"):
        if getattr(a, k) is not None:
            cfg[k] = getattr(a, k)
    device = torch.device(a.device)
    grid = HairGrid.default()
    data = pathlib.Path(a.data)
    from pipeline.data.synth import STYLES

    styles = None if a.styles is None else (list(STYLES) if a.styles == "all"
                                            else comma_list(a.styles, STYLES, "--styles"))
    paths, build_s, built = heldout_samples(data, cfg["count"], a.seed, cfg["gt_strands"], a.n_orient,
                                            styles=styles, render=a.render)
    asset = asset_module()
    result = {"benchmark": "quality", "quick": bool(a.quick),
              "command": "python bench/bench_quality.py " + " ".join(sys.argv[1:] if argv is None else argv),
              "environment": environment(device),
              "settings": {**cfg, "seed": a.seed, "growers": a.growers, "rootings": a.rootings, "weights": a.weights or "weights/",
                           "fit": list(a.fit), "styles": styles, "render": a.render,
                           "grid_scale": grid.scale, "resample_step_m": BENCH_STEP_M,
                           "thresholds": [list(t) for t in STRAND_THRESHOLDS]},
              "asset_metrics": asset is not None,
              "build": {"seconds": build_s, "built": built},
              "published": {k: dict(zip([c[1] for c in COLUMNS], v)) for k, v in PUBLISHED.items()},
              "published_units": {c[1]: c[0] for c in COLUMNS},
              "samples": []}
    keys = [(g, r, f, run_key(g, r, f)) for g in a.growers for r in a.rootings for f in a.fit]
    rows = {k: [] for *_, k in keys}
    secs = {k: [] for *_, k in keys}
    gt_rows, gt_secs, predict_s = [], [], []
    for i, p in enumerate(paths):
        t = time.perf_counter()
        s = load_sample(p)
        meta = sample_meta(s)
        gt = Strands(s["strands_points"].astype(np.float32), s["strands_offsets"].astype(np.int64))
        gt_samples = StrandSamples.of(gt, BENCH_STEP_M)
        surface = front_surface_depth(gt, grid)
        load_s = time.perf_counter() - t
        t = time.perf_counter()
        occ, ori = predict(sample_inputs(s), grid, device, a.weights)
        predict_s.append(time.perf_counter() - t)
        result["samples"].append({"file": p.name, "style": meta.get("style"), "seed": meta.get("seed"),
                                  "dataset_seed": meta.get("dataset_seed"), "gt_strands": gt.num_strands,
                                  "gt_points_1mm": len(gt_samples), "occupied_voxels": int(occ.sum()),
                                  "load_s": load_s})
        gts = {}
        gt_rows.append(asset_and_export(gt, asset, gts))
        gt_secs.append(gts)
        fits, fit_s = {}, {}  # one fit per set of field stages
        for fit in {f for *_, f, _ in keys} - {"off"}:
            sw = fit_switches(fit)
            stages = tuple(sw[p] for p in ("outline", "direction", "length"))
            if stages not in fits:
                t = time.perf_counter()
                fits[stages] = fit_to_photo(occ, ori, sample_inputs(s), grid,
                                            **dict(zip(("outline", "direction", "length"), stages)))
                fit_s[stages] = time.perf_counter() - t
        for g, rooting, fit, k in keys:
            tm = {}
            sw = fit_switches(fit)
            stages = tuple(sw[p] for p in ("outline", "direction", "length"))
            fitted = fits.get(stages) if fit != "off" else None
            o, r = (fitted.occupancy, fitted.orientation) if fitted is not None else (occ, ori)
            t = time.perf_counter()
            pred = grow(r, o, grid, grower=g, n_strands=cfg["strands"], seed=i, device=device,
                        weights=a.weights, rooting=rooting, **fit_limits(fitted, roots=sw["roots"]))
            tm["grow"] = time.perf_counter() - t
            if fitted is not None:
                tm["fit"] = fit_s[stages]
                if rooting == "scalp":
                    t = time.perf_counter()
                    pred = cover_photo(pred, fitted, sample_inputs(s), grid, device, i,
                                       cover=sw["cover"], trim=sw["trim"], grower=g, weights=a.weights)
                    tm["fit_cover"] = time.perf_counter() - t
            rows[k].append(strand_metrics(pred, gt, gt_samples, surface, grid, device, asset, tm))
            secs[k].append(tm)
            print(f"[{i + 1}/{len(paths)}] {meta.get('style')} {k}: chamfer {rows[k][-1]['chamfer_mm']:.2f} mm, "
                  f"F@4mm {rows[k][-1]['f_4mm_40deg']:.3f}, grow {tm['grow']:.1f} s", flush=True)
        # written after every sample: a long run that is stopped keeps what it measured
        write_result(result, a, rows, secs, gt_rows, gt_secs, predict_s, complete=i + 1 == len(paths))
    print(result["markdown"])
    return result


if __name__ == "__main__":
    main()
