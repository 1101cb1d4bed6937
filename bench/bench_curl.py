"""Curl detail (``pipeline.curl``): cost, synthetic held-out accuracy and real photos.

    python bench/bench_curl.py --json OUT [--sheet JPG] [--parts cost,synth,photos]
        [--count 4] [--seed 9000] [--strands 10000] [--gt-strands 10000] [--grower trace]
        [--photos DIR] [--photo-count 3] [--device cpu] [--fields net|gt] [--baseline-model JSON]

Parts (``--parts``):

- ``cost``: the curl stage on 10,000 strands (``--strands``) warm, median of 3: clump ids
  (:func:`pipeline.groom.structure.guides_and_clumps`; the groom stage reuses them, so they
  move there from the groom rather than add to the run), the photo estimate on a 512 px map
  (:func:`pipeline.curl.estimate.estimate_curl`) and the operator with bust collisions
  (:func:`pipeline.curl.apply.curl_strands`). Paths: the trace grower's step (2.84 mm) on
  the generator's long_straight strands.
- ``synth``: ``--count`` held-out hairstyles (generator seeds ``--seed`` + i, never used by
  the training sets (their sample seeds are
  31-bit hashes) nor the curl model (refused)) of curly, coily, long_curly, long_wavy, braids and
  of the straight styles long_straight, bob, shoulder: photo-like render (10,000 strands) ->
  the sample's network inputs -> IRHairNet (:func:`pipeline.job.run.predict`; ``--fields gt``:
  the ground truth voxelized instead, no network time) -> growth
  (``--grower``; the tracer keeps the bench affordable on CPU) -> strands before (``curl
  none``) and after (``curl auto``, the estimate from the render's 512 px Gabor map). Per
  sample: the estimated and true period (``curl_period``; ``wave_period`` for long_wavy;
  braids: ``braid_period``), the curvature-histogram distance to the ground truth
  (:func:`pipeline.curl.apply.histogram_distance`, earth mover's, in 20 1/m bins) and
  F@4mm/40deg (:mod:`pipeline.metrics.strands`) before and after. ``--baseline-model``: the
  same grown strands also curled by that (earlier) curl model file's estimate, side by side.
  ``--fields net`` is the job's set-up; ``gt`` grows in the ground truth voxelized, whose
  paths already follow curls wider than a voxel (not what the job's fields carry).
- ``photos``: Figaro1k test photos (``--photos``, default ``$HDHAIR_SHARED_DATA/hairseg/figaro1k/test``)
  with a detected face, ``--photo-count`` per class of straight, curly, kinky, braids,
  dreadlocks: the job with ``curl="none"`` and the curl stage applied to the same strands;
  median arc/chord ratio of strands over 4 cm before and after; ``--sheet``: photo,
  before / after front and side views.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import statistics
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
os.environ.setdefault("WARP_CACHE_PATH", str(ROOT / ".warp-cache"))
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from bench.common import comma_list, cpu_model  # noqa: E402
from kernels.grid import HairGrid  # noqa: E402

CURL_STYLES = ("curly", "coily", "long_curly", "long_wavy", "braids")
STRAIGHT_STYLES = ("long_straight", "bob", "shoulder")
PARTS = ("cost", "synth", "photos")
FIGARO_CLASSES = {0: "straight", 2: "curly", 3: "kinky", 4: "braids", 5: "dreadlocks"}
TRACE_STEP_M = 0.5 * 0.00567194


def _median_time(fn, reps=3):
    ts = []
    out = None
    for _ in range(reps):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts), out


def bench_cost(n_strands: int) -> dict:
    from pipeline.curl.apply import clump_params, curl_strands
    from pipeline.curl.estimate import estimate_curl
    from pipeline.data.synth import generate
    from pipeline.data.synth_render import photo_render
    from pipeline.groom.structure import guides_and_clumps
    from pipeline.photo.orientation import orientation_map

    s = generate("long_straight", 9000, n_strands=n_strands).resample(step=TRACE_STEP_M, smooth=False)
    rgb, r = photo_render(s.points, s.offsets, HairGrid.default(), 512, seed=9000)
    m = r.mask.cpu().numpy()
    th, cf = orientation_map(rgb, m, refine_sigma=3.0)
    from pipeline.photo.preprocess import luminance_map

    lum = luminance_map(rgb, m)
    estimate_curl(th, cf, m, luminance=lum)  # warm (imports, model)
    t_est, _ = _median_time(lambda: estimate_curl(th, cf, m, luminance=lum))
    t_clump, (_, group) = _median_time(lambda: guides_and_clumps(s, seed=0))
    params = clump_params(group, 0.008, 0.025, 0)
    curl_strands(s, params)  # warm (kernel compile)
    t_op, out = _median_time(lambda: curl_strands(s, params))
    return {"strands": s.num_strands, "points_in": s.num_points, "points_out": out.num_points,
            "seconds": {"estimate": t_est, "clumps": t_clump, "operator_with_collisions": t_op,
                        "total": t_est + t_clump + t_op},
            "target_total_s": 1.0, "load_avg": list(os.getloadavg())}


def _truth_period(prm):
    st = prm["style"]
    if st in ("curly", "coily", "long_curly"):
        return prm["curl_period"], prm["curl_radius"] * (1 + 0.5 * prm["curl_growth"])
    if st == "long_wavy":
        return prm["wave_period"], prm["wave_amplitude"]
    if st == "braids":
        return prm["braid_period"], prm["braid_width"]
    return None, 0.0


def _scores(s, gs, h_gt, device) -> dict:
    from pipeline.curl.apply import arc_chord_ratio, curvature_histogram, histogram_distance
    from pipeline.metrics.strands import BENCH_STEP_M, StrandSamples, strand_f_score

    f = strand_f_score(StrandSamples.of(s, BENCH_STEP_M), gs, 0.004, 40.0, device=device)
    ac = arc_chord_ratio(s)
    return {"hist_distance": histogram_distance(curvature_histogram(s), h_gt), "f_4mm_40deg": f["f"],
            "arc_chord_median": float(np.median(ac)) if ac.size else None, "num_points": s.num_points}


def bench_synth(styles, count, seed0, strands, gt_strands, grower, device, on_row=None, fields="net",
                baseline=None) -> list:
    import dataclasses
    import types

    from pipeline.curl import apply_curl
    from pipeline.curl.apply import arc_chord_ratio, curvature_histogram
    from pipeline.curl.estimate import estimate_curl
    from pipeline.data.dataset import build_sample
    from pipeline.data.synth import generate, sample_params
    from pipeline.data.synth_render import photo_render
    from pipeline.job.run import grow, predict
    from pipeline.metrics.strands import BENCH_STEP_M, StrandSamples
    from pipeline.photo.orientation import orientation_map
    from pipeline.photo.preprocess import luminance_map

    grid = HairGrid.default()
    rows = []
    for i in range(count):  # seed-major: a stopped run has every style
        for style in styles:
            seed = seed0 + i
            t0 = time.perf_counter()
            gt = generate(style, seed, n_strands=gt_strands)
            prm = dataclasses.asdict(sample_params(style, np.random.default_rng(seed)))
            rgb, r512 = photo_render(gt.points, gt.offsets, grid, 512, seed=seed)
            m512 = r512.mask.cpu().numpy()
            th, cf = orientation_map(rgb, m512, refine_sigma=3.0)
            est = estimate_curl(th, cf, m512, luminance=luminance_map(rgb, m512))
            t1 = time.perf_counter()
            if fields == "net":
                smp = build_sample(gt, seed=seed, augment=False, render="photo", n_near=100, n_uniform=100,
                                   n_column=100)
                inputs = types.SimpleNamespace(theta_256=smp["gabor_theta_256"].astype(np.float32),
                                               mask_256=smp["mask_256"].astype(bool),
                                               bust_depth_256=smp["bust_depth_256"].astype(np.float32),
                                               luminance_fine=smp["luminance_512"].astype(np.float32))
                occ, ori = predict(inputs, grid, device)
            else:  # the ground truth voxelized and hole-filled, as the training targets
                from kernels.fill import fill_holes
                from kernels.voxelize import voxelize

                vf = voxelize(gt.to_torch("cpu"), grid)
                ori, occ = fill_holes(vf.orientation, vf.occupancy)
            before = grow(ori, occ, grid, grower=grower, n_strands=strands, seed=i, device=device)
            t2 = time.perf_counter()
            after, rep = apply_curl(before, None, "auto", seed=i, grid=grid, estimate=est)
            t3 = time.perf_counter()
            h_gt = curvature_histogram(gt)
            gs = StrandSamples.of(gt, BENCH_STEP_M)
            row = {"style": style, "seed": seed, "fields": fields, "truth_period_m": _truth_period(prm)[0],
                   "truth_radius_m": _truth_period(prm)[1], "estimate": est.to_dict(),
                   "curl_applied": bool(rep.get("applied")), "seconds": {"prepare": t1 - t0, "predict_grow": t2 - t1,
                                                                         "curl": t3 - t2}}
            w = est.whole
            row["estimated_period_m"] = w.period_m if est.curly else None
            if row["truth_period_m"] and est.curly:
                row["period_rel_error"] = abs(w.period_m / row["truth_period_m"] - 1)
            for name, s in (("before", before), ("after", after)):
                row[name] = _scores(s, gs, h_gt, device)
            if baseline is not None:  # the same grown strands curled by the baseline model's estimate
                eb = estimate_curl(th, cf, m512, luminance=luminance_map(rgb, m512), model=baseline)
                ab, rb = apply_curl(before, None, "auto", seed=i, grid=grid, estimate=eb)
                row["baseline"] = {"estimate": eb.to_dict(), "curl_applied": bool(rb.get("applied")),
                                   "estimated_period_m": eb.whole.period_m if eb.curly else None,
                                   **_scores(ab, gs, h_gt, device)}
                if row["truth_period_m"] and eb.curly:
                    row["baseline"]["period_rel_error"] = abs(eb.whole.period_m / row["truth_period_m"] - 1)
            acg = arc_chord_ratio(gt)
            row["gt_arc_chord_median"] = float(np.median(acg)) if acg.size else None
            rows.append(row)
            if on_row is not None:
                on_row(rows)
            print(f"{style} {seed}: period est {row['estimated_period_m']} true {row['truth_period_m']}, "
                  f"hist {row['before']['hist_distance']:.2f} -> {row['after']['hist_distance']:.2f}, "
                  f"F {row['before']['f_4mm_40deg']:.3f} -> {row['after']['f_4mm_40deg']:.3f}", flush=True)
    return rows


def summarize_synth(rows) -> dict:
    out = {}
    for style in sorted({r["style"] for r in rows}):
        rs = [r for r in rows if r["style"] == style]
        errs = [r["period_rel_error"] for r in rs if r.get("period_rel_error") is not None]
        hb = [r["before"]["hist_distance"] for r in rs]
        ha = [r["after"]["hist_distance"] for r in rs]
        base = [r["baseline"] for r in rs if "baseline" in r]
        if base:
            be = [b["period_rel_error"] for b in base if b.get("period_rel_error") is not None]
            out[f"{style} (baseline model)"] = {
                "n": len(base), "curl_applied": sum(b["curl_applied"] for b in base),
                "period_within_25pct": sum(e <= 0.25 for e in be),
                "period_rel_error_median": float(np.median(be)) if be else None,
                "hist_distance_before": float(np.mean(hb)),
                "hist_distance_after": float(np.mean([b["hist_distance"] for b in base])),
                "f_before": float(np.mean([r["before"]["f_4mm_40deg"] for r in rs])),
                "f_after": float(np.mean([b["f_4mm_40deg"] for b in base]))}
        out[style] = {"n": len(rs), "curl_applied": sum(r["curl_applied"] for r in rs),
                      "period_within_25pct": sum(e <= 0.25 for e in errs), "period_rel_error_median":
                      float(np.median(errs)) if errs else None,
                      "hist_distance_before": float(np.mean(hb)), "hist_distance_after": float(np.mean(ha)),
                      "hist_ratio_after_before": float(np.mean(ha) / max(np.mean(hb), 1e-9)),
                      "f_before": float(np.mean([r["before"]["f_4mm_40deg"] for r in rs])),
                      "f_after": float(np.mean([r["after"]["f_4mm_40deg"] for r in rs]))}
    return out


def _face_photos(folder: pathlib.Path, per_class: int, skip: int = 0) -> list:
    from pipeline.photo.face import detect_faces
    from pipeline.photo.preprocess import load_photo

    by = {}
    for p in sorted(folder.glob("fig_*.jpg")):
        c = (int(p.stem.split("_")[1]) - 1) // 150
        if c in FIGARO_CLASSES:
            by.setdefault(c, []).append(p)
    picked = []
    for c, files in sorted(by.items()):
        n = 0
        for p in files:
            if n >= per_class + skip:
                break
            if detect_faces(load_photo(p)):
                if n >= skip:
                    picked.append((FIGARO_CLASSES[c], p))
                n += 1
    return picked


def bench_photos(folder, per_class, strands, grower, device, sheet, on_row=None, skip=0) -> list:
    import cv2

    from pipeline.curl import apply_curl
    from pipeline.curl.apply import arc_chord_ratio
    from pipeline.job.preview import render_view
    from pipeline.job.run import run
    from pipeline.photo.preprocess import load_photo

    rows, tiles = [], []
    for cls, p in _face_photos(pathlib.Path(folder), per_class, skip):
        t0 = time.perf_counter()
        res = run(p, grower=grower, n_strands=strands, device=device, previews=False, out_dir=None, curl="none")
        t1 = time.perf_counter()
        after, rep = apply_curl(res.strands, res.inputs, "auto", seed=0, grid=res.grid)
        t2 = time.perf_counter()
        b, a = arc_chord_ratio(res.strands), arc_chord_ratio(after)
        row = {"photo": p.name, "class": cls, "arc_chord_before": float(np.median(b)) if b.size else None,
               "arc_chord_after": float(np.median(a)) if a.size else None, "curl": rep,
               "seconds": {"run": t1 - t0, "curl": t2 - t1}}
        rows.append(row)
        if on_row is not None:
            on_row(rows)
        print(f"{cls} {p.name}: arc/chord {row['arc_chord_before']} -> {row['arc_chord_after']}", flush=True)
        if sheet:
            sz = 256
            ph = load_photo(p)
            s = sz / max(ph.shape[:2])
            ph = cv2.resize(ph, (max(1, int(ph.shape[1] * s)), max(1, int(ph.shape[0] * s))))
            tile = np.full((sz, sz, 3), 255, np.uint8)
            tile[:ph.shape[0], :ph.shape[1]] = ph
            views = [render_view(x, yaw=y, size=sz) for x, y in
                     ((res.strands, 0.0), (after, 0.0), (res.strands, 90.0), (after, 90.0))]
            tiles.append(np.concatenate([tile] + views, 1))
            cv2.putText(tiles[-1], f"{cls} {p.stem}: arc/chord {row['arc_chord_before'] or 0:.2f} -> "
                        f"{row['arc_chord_after'] or 0:.2f}", (4, sz - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                        (20, 20, 20), 1, cv2.LINE_AA)
    if sheet and tiles:
        head = np.full((20, tiles[0].shape[1], 3), 255, np.uint8)
        for k, t in enumerate(("photo", "before, front", "after, front", "before, side", "after, side")):
            cv2.putText(head, t, (4 + 256 * k, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        img = np.concatenate([head] + tiles, 0)
        cv2.imwrite(str(sheet), img[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 85])
    return rows


def summarize_photos(rows) -> dict:
    out = {}
    for cls in FIGARO_CLASSES.values():
        rs = [r for r in rows if r["class"] == cls]
        if not rs:
            continue
        b = [r["arc_chord_before"] for r in rs if r["arc_chord_before"] is not None]
        a = [r["arc_chord_after"] for r in rs if r["arc_chord_after"] is not None]
        out[cls] = {"n": len(rs), "curled": sum(bool(r["curl"].get("applied")) for r in rs),
                    "arc_chord_median_before": float(np.median(b)) if b else None,
                    "arc_chord_median_after": float(np.median(a)) if a else None}
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", required=True)
    ap.add_argument("--sheet", default=None, help="contact sheet (JPEG) of the photo part")
    ap.add_argument("--parts", type=lambda t: comma_list(t, PARTS, "part(s)"), default=list(PARTS))
    ap.add_argument("--count", type=int, default=4, help="held-out samples per style")
    ap.add_argument("--seed", type=int, default=9000, help="first held-out generator seed")
    ap.add_argument("--styles", type=lambda t: comma_list(t, CURL_STYLES + STRAIGHT_STYLES, "style(s)"),
                    default=list(CURL_STYLES + STRAIGHT_STYLES))
    ap.add_argument("--strands", type=int, default=10000)
    ap.add_argument("--gt-strands", type=int, default=10000)
    ap.add_argument("--grower", default="trace", choices=("trace", "net"))
    ap.add_argument("--photos", default=None)
    ap.add_argument("--photo-count", type=int, default=3, help="photos with a face per class")
    ap.add_argument("--photo-skip", type=int, default=0, help="skip the first N photos with a face per class")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--baseline-model", default=None,
                    help="synth: also curl the same grown strands by this curl model file's estimate "
                         "(an earlier pipeline/assets/curl_model.json), side by side")
    ap.add_argument("--fields", default="net", choices=("net", "gt"),
                    help="synth: grow in IRHairNet's fields (net, the job's) or in the ground truth voxelized "
                         "(gt: no network time, the curl stage on well-grown paths)")
    a = ap.parse_args(argv)
    from pipeline.curl.estimate import default_model

    fitted = set(default_model().info.get("seeds", []))
    if fitted & set(range(a.seed, a.seed + a.count)):
        ap.error(f"--seed: the curl model was fitted on generator seeds {sorted(fitted)}: hold them out")
    dev = torch.device(a.device)
    out = pathlib.Path(a.json)
    res = {"benchmark": "curl", "command": "python bench/bench_curl.py " + " ".join(sys.argv[1:] if argv is None else argv),
           "environment": {"device": str(dev), "cpu_model": cpu_model(), "cpu_count": os.cpu_count(),
                           "torch_threads": torch.get_num_threads(), "load_avg_start": list(os.getloadavg())},
           "settings": {k: v for k, v in vars(a).items() if k not in ("json", "sheet")}}

    def write():
        res["environment"]["load_avg_end"] = list(os.getloadavg())
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(res, indent=1))

    if "cost" in a.parts:
        res["cost"] = bench_cost(a.strands)
        print("cost", json.dumps(res["cost"]["seconds"]), flush=True)
        write()
    if "synth" in a.parts:
        def synth_rows(rows, complete=False):
            res["synth"] = {"complete": complete, "samples": rows, "summary": summarize_synth(rows)}
            write()

        from pipeline.curl.estimate import CurlModel

        base = CurlModel.load(a.baseline_model) if a.baseline_model else None
        if base is not None and set(base.info.get("seeds", [])) & set(range(a.seed, a.seed + a.count)):
            ap.error("--baseline-model was fitted on some of the benchmark's seeds")
        synth_rows(bench_synth(a.styles, a.count, a.seed, a.strands, a.gt_strands, a.grower, dev, synth_rows,
                               a.fields, base), complete=True)
    if "photos" in a.parts:
        folder = a.photos or os.path.join(os.environ.get("HDHAIR_SHARED_DATA", str(ROOT.parent / "shared" / "data")),
                                          "hairseg", "figaro1k", "test")
        def photo_rows(rows, complete=False):
            res["photos"] = {"folder": "hairseg/figaro1k/test", "complete": complete, "samples": rows,
                             "summary": summarize_photos(rows)}
            write()

        photo_rows(bench_photos(folder, a.photo_count, a.strands, a.grower, dev, a.sheet, photo_rows, a.photo_skip),
                   complete=True)
    return res


if __name__ == "__main__":
    main()
