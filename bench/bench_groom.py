"""Groom-readiness before/after: scalp rooting + collisions against volume seeding.

    python bench/bench_groom.py [--photos N] [--data DIR] [--strands 10000] [--device cpu|cuda]
        [--cache DIR] [--no-example] [--growers net,trace] [--rootings volume,scalp] [--json FILE]

For the shipped example portrait and the first ``--photos`` photos (sorted by name) of
``DIR`` (default the FIGARO-1k test split) that the pipeline accepts, with the photo's
ground-truth hair mask (``NAME_hair.png``) passed as ``mask=`` so the front end does not
matter: preprocess + IRHairNet once per photo (cached in ``--cache``; the fields do not
depend on the growth), then both growers with ``rooting="volume"`` (before: seeds in the
volume, pruning, root orientation) and ``rooting="scalp"`` (after: blue-noise scalp
roots, bust collisions during growth). Per run: the asset numbers
(``pipeline.metrics.asset.asset_metrics`` against the reference bust), the real-image
orientation L1 and angle error (``pipeline.metrics.image``), strand lengths and the
growth + groom time. The JSON has every run and per (grower, rooting) means, medians and
pass counts against the targets (valid roots >= 99.5 %, points > 0.5 mm inside <= 0.5 %).
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import pickle
import platform
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
os.environ.setdefault("WARP_CACHE_PATH", str(ROOT / ".warp-cache"))
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import torch  # noqa: E402

DEFAULT_DATA = ROOT.parent.parent / "shared" / "data" / "hairseg" / "figaro1k" / "test"
VALID_ROOTS_TARGET = 0.995
DEEP_PENETRATION_TARGET = 0.005


def photo_list(data: pathlib.Path):
    """(name, image path, mask path or None) for the example portrait and every photo of
    ``data`` with a ``_hair.png`` mask, sorted by name."""
    from pipeline.paths import EXAMPLE_IMAGE

    out = [("example_portrait", pathlib.Path(EXAMPLE_IMAGE), None)]
    for p in sorted(data.glob("*.jpg")):
        m = p.with_name(p.stem + "_hair.png")
        if m.is_file():
            out.append((p.stem, p, m))
    return out


def fields_for(name, image, mask, cache: pathlib.Path, device):
    """(inputs, occupancy, orientation) of one photo, from the cache when present."""
    from kernels.grid import HairGrid
    from pipeline.job.run import predict
    from pipeline.photo.preprocess import preprocess

    f = cache / f"{name}.pkl"
    if f.is_file():
        with open(f, "rb") as fh:
            return pickle.load(fh)
    inputs = preprocess(str(image), mask=None if mask is None else str(mask))
    occ, ori = predict(inputs, HairGrid(1), device)
    item = (inputs, occ.cpu(), ori.cpu())
    tmp = f.with_suffix(".tmp")
    with open(tmp, "wb") as fh:
        pickle.dump(item, fh)
    os.replace(tmp, f)
    return item


def measure(inputs, occ, ori, grower, rooting, n_strands, device, seed=0):
    from kernels.grid import HairGrid
    from pipeline.job.run import grow, make_groom
    from pipeline.metrics.asset import asset_metrics
    from pipeline.metrics.image import image_angle_error, image_orientation_l1

    grid = HairGrid(1)
    info = []
    t0 = time.perf_counter()
    strands = grow(ori.to(device), occ.to(device), grid, grower=grower, n_strands=n_strands, seed=seed,
                   device=device, rooting=rooting, info=info)
    t_grow = time.perf_counter() - t0
    t0 = time.perf_counter()
    groom = make_groom(strands, inputs, seed)
    t_groom = time.perf_counter() - t0
    a = asset_metrics(strands)
    row = {k: a[k] for k in ("num_strands", "valid_roots", "root_distance_mm", "penetration_points",
                             "penetration_points_0p5mm", "penetration_strands", "length_m")}
    row.update(orientation_l1=image_orientation_l1(strands, inputs.theta_256, inputs.mask_256),
               angle_error_deg=image_angle_error(strands, inputs.theta_256, inputs.mask_256),
               grow_s=round(t_grow, 3), groom_s=round(t_groom, 3),
               guides=int(groom.guide.sum()), clumps=int(len(np.unique(groom.group_id))))
    if info:
        row["roots_not_reaching_hair"] = info[0].unreached
        row["covered_scalp_fraction"] = info[0].covered_scalp_fraction
    return row


def summarise(rows):
    failed = [r for r in rows if "error" in r]
    rows = [r for r in rows if "error" not in r]
    out = {"failed_runs": [{k: r[k] for k in ("photo", "grower", "rooting", "error")} for r in failed]}
    for key in sorted({(r["grower"], r["rooting"]) for r in rows}):
        rs = [r for r in rows if (r["grower"], r["rooting"]) == key]
        col = lambda k: np.array([r[k] for r in rs], np.float64)
        out[f"{key[0]}/{key[1]}"] = {
            "runs": len(rs),
            "valid_roots_mean": float(col("valid_roots").mean()),
            "valid_roots_min": float(col("valid_roots").min()),
            "penetration_points_mean": float(col("penetration_points").mean()),
            "penetration_points_0p5mm_mean": float(col("penetration_points_0p5mm").mean()),
            "penetration_points_0p5mm_max": float(col("penetration_points_0p5mm").max()),
            "penetration_strands_mean": float(col("penetration_strands").mean()),
            "orientation_l1_mean": float(col("orientation_l1").mean()),
            "angle_error_deg_mean": float(col("angle_error_deg").mean()),
            "length_m_median_mean": float(np.mean([r["length_m"]["p50"] for r in rs])),
            "grow_s_mean": float(col("grow_s").mean()),
            "runs_meeting_targets": int(sum(r["valid_roots"] >= VALID_ROOTS_TARGET
                                            and r["penetration_points_0p5mm"] <= DEEP_PENETRATION_TARGET for r in rs)),
        }
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--photos", type=int, default=20)
    ap.add_argument("--data", type=pathlib.Path, default=DEFAULT_DATA)
    ap.add_argument("--strands", type=int, default=10000)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--cache", type=pathlib.Path, default=pathlib.Path("/tmp/hdhair_bench_groom_cache"))
    ap.add_argument("--no-example", action="store_true", help="leave the example portrait out")
    ap.add_argument("--growers", default="net,trace")
    ap.add_argument("--rootings", default="volume,scalp")
    ap.add_argument("--fields-only", action="store_true", help="only fill the field cache")
    ap.add_argument("--cached-only", action="store_true", help="skip photos whose fields are not cached yet")
    ap.add_argument("--reuse-rows", action="store_true",
                    help="reuse per-run rows already in the cache (rows/PHOTO.GROWER.ROOTING.json)")
    ap.add_argument("--json", type=pathlib.Path, default=None)
    args = ap.parse_args(argv)
    from pipeline.job.run import RunError
    from pipeline.photo.face import NoFaceError
    from pipeline.photo.preprocess import PreprocessError

    args.cache.mkdir(parents=True, exist_ok=True)
    dev = torch.device(args.device)
    rows, used, skipped = [], [], []
    (args.cache / "rows").mkdir(exist_ok=True)
    photos = photo_list(args.data)[1 if args.no_example else 0:]
    for name, image, mask in photos:
        if name != "example_portrait" and len([u for u in used if u != "example_portrait"]) >= args.photos:
            break
        if args.cached_only and not (args.cache / f"{name}.pkl").is_file():
            if any(s["photo"] == name for s in skipped):
                continue
            bad = (args.cache / f"{name}.skip").is_file()
            if bad:
                skipped.append({"photo": name, "reason": (args.cache / f"{name}.skip").read_text()})
                continue
            print(f"not cached yet: {name}", flush=True)
            break
        try:
            inputs, occ, ori = fields_for(name, image, mask, args.cache, dev)
        except (NoFaceError, PreprocessError, ValueError) as exc:
            skipped.append({"photo": name, "reason": str(exc)[:200]})
            (args.cache / f"{name}.skip").write_text(str(exc)[:200])
            print(f"skip {name}: {exc}", flush=True)
            continue
        if int(occ.sum()) == 0:
            skipped.append({"photo": name, "reason": "empty predicted occupancy"})
            continue
        used.append(name)
        if args.fields_only:
            print(f"fields {name}", flush=True)
            continue
        for grower in args.growers.split(","):
            for rooting in args.rootings.split(","):
                rf = args.cache / "rows" / f"{name}.{grower}.{rooting}.{args.strands}.json"
                if args.reuse_rows and rf.is_file():
                    r = json.loads(rf.read_text())
                else:
                    try:
                        r = measure(inputs, occ, ori, grower, rooting, args.strands, dev)
                    except RunError as exc:
                        r = {"error": str(exc)}
                        print(f"{name} {grower} {rooting}: {exc}", flush=True)
                    r.update(photo=name, grower=grower, rooting=rooting)
                    rf.write_text(json.dumps(r))
                rows.append(r)
                if "error" in r:
                    continue
                print(json.dumps({k: r[k] for k in ("photo", "grower", "rooting", "valid_roots",
                                                     "penetration_points_0p5mm", "orientation_l1")}), flush=True)
    out = {"bench": "groom", "device": str(dev), "cpu_count": os.cpu_count(), "platform": platform.platform(),
           "strands": args.strands, "photos": used, "skipped": skipped,
           "targets": {"valid_roots_min": VALID_ROOTS_TARGET, "penetration_points_0p5mm_max": DEEP_PENETRATION_TARGET},
           "summary": summarise(rows) if rows else {}, "runs": rows}
    text = json.dumps(out, indent=2)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text)
    print(json.dumps(out["summary"], indent=2))
    return out


if __name__ == "__main__":
    main()
