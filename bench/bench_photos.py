"""Real photos through the front end (and the whole pipeline): masks, faces, strands.

    python bench/bench_photos.py --photos DIR [--photos DIR2 ...] [--weights HAIRSEG.pt]
        --json OUT [--sheet PNG] [--limit N] [--masks-only] [--grabcut] [--refine]
        [--strands 10000] [--runs auto,gt] [--fit on,off] [--growers net,trace] [--device cpu] [--resume]
    python bench/bench_photos.py --calibrate --photos DIR [--limit N] --json OUT

Every photo of DIR (``*.jpg`` / ``*.png``, ``NAME_hair.png`` beside it is its ground-truth
hair mask, uint8 0/255 in the photo's pixels); ``--limit N`` takes N photos evenly spaced
over the sorted list (a fixed subset). Per photo:

- ``face_found``, ``faces``, the face's size (px) and rough yaw, the input warnings
  (``pipeline.photo.checks``), seconds for face detection and for the segmenter;
- ``mask``: IoU / precision / recall of the automatic mask (``pipeline.photo.segment``)
  against the ground truth, in the photo's pixels; ``mask_raw`` the same for the thresholded
  probability before the head-connected filtering; ``--grabcut``: the old face-box GrabCut
  mask (``pipeline.photo.hairmask.auto_hair_mask``, photos with a face); ``--refine``: the
  mask with the GrabCut refinement toggled against ``pipeline.photo.segment.REFINE_GRABCUT``
  (``mask_refined`` when the default is off, ``mask_unrefined`` when it is on);
- without ``--masks-only``: the pipeline's stages (previews off) with the automatic mask and
  with the ground-truth mask, one preprocessing and one IRHairNet prediction shared by every
  variant of ``--fit`` (photo fit on / off) and ``--growers``: orientation L1 and angle error
  (``pipeline.metrics.image``), silhouette IoU / precision / recall of the projected strands
  (parts hidden by the bust removed) against the ground-truth mask in the photo's pixels and
  against the run's own mask, mean strand length, valid roots and points inside the head,
  occupied voxels, strand count, seconds per stage. The default variant (fit on, GrowingNet)
  is ``run_auto`` / ``run_gt``; the others ``run_auto_nofit_trace`` and so on.

``summary`` holds the means per folder and over all photos (a metric's mean skips photos
where it is null, and ``n`` says over how many). ``--sheet``: a contact sheet, one tile per
photo (automatic mask outline green, ground truth red; with the 3-D stages, the strands
projected onto the photo beside it).

``--json`` is rewritten after every photo (``"complete": false`` until the last);
``--resume`` keeps the photos an interrupted run with the same settings left there.

``--calibrate``: the constants of ``pipeline.photo.mask_align`` and ``pipeline.photo.checks``
measured on ground-truth masks of photos with a detected face (use training photos).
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
from typing import Dict, List, Optional

ROOT = pathlib.Path(__file__).resolve().parents[1]
os.environ.setdefault("WARP_CACHE_PATH", str(ROOT / ".warp-cache"))
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

TILE = 192


def list_photos(folder, limit: Optional[int] = None) -> List[pathlib.Path]:
    """Photos of ``folder`` (not ``*_hair.png``), sorted; ``limit`` evenly spaced ones."""
    d = pathlib.Path(folder)
    if not d.is_dir():
        raise ValueError(f"--photos {folder}: not a folder")
    files = sorted(p for p in d.iterdir() if p.suffix.lower() in (".jpg", ".jpeg", ".png")
                   and not p.stem.endswith("_hair"))
    if limit is not None and 0 < limit < len(files):
        idx = np.unique(np.round(np.linspace(0, len(files) - 1, int(limit))).astype(int))
        files = [files[i] for i in idx]
    return files


def read_rgb(path) -> np.ndarray:
    from pipeline.photo.preprocess import load_photo

    return load_photo(path)


def ground_truth(photo_path: pathlib.Path, shape) -> Optional[np.ndarray]:
    """The ``NAME_hair.png`` mask beside the photo as (H,W) bool, or None."""
    p = photo_path.with_name(photo_path.stem + "_hair.png")
    if not p.is_file():
        return None
    m = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
    if m is None or m.shape != tuple(shape):
        raise ValueError(f"{p}: unreadable or not the photo's size {tuple(shape)}")
    return m > 127


def mask_scores(pred: np.ndarray, gt: Optional[np.ndarray]) -> Optional[Dict[str, float]]:
    """IoU / precision / recall of bool masks (:func:`pipeline.metrics.image.mask_overlap`);
    None without a ground truth."""
    from pipeline.metrics.image import mask_overlap

    return None if gt is None else mask_overlap(pred, gt)


def frame_to_photo_mask(frame_mask: np.ndarray, transform: np.ndarray, shape) -> np.ndarray:
    """Look a (N,N) bool mask of the grid frame up at every photo pixel centre through the
    2x3 ``transform`` (photo px -> 256-frame px); (H,W) bool."""
    H, W = shape
    n = frame_mask.shape[0]
    M = np.asarray(transform, np.float64) * (n / 256.0)
    X, Y = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    fx = M[0, 0] * X + M[0, 1] * Y + M[0, 2]
    fy = M[1, 0] * X + M[1, 1] * Y + M[1, 2]
    ix, iy = np.floor(fx).astype(np.int64), np.floor(fy).astype(np.int64)
    ok = (ix >= 0) & (ix < n) & (iy >= 0) & (iy < n)
    out = np.zeros((H, W), bool)
    out[ok] = frame_mask[iy[ok], ix[ok]]
    return out


def strand_silhouette(strands, inputs, size: int = 256) -> np.ndarray:
    """(size,size) bool front view of the strands, the parts behind the bust hidden."""
    from pipeline.metrics.image import strand_silhouette as silhouette

    return silhouette(strands, inputs.bust_depth_256, size=size)


def _outline(img: np.ndarray, mask: Optional[np.ndarray], colour) -> None:
    if mask is None or not mask.any():
        return
    cnts, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(img, cnts, -1, colour, max(1, int(round(max(img.shape[:2]) / 256))))


def _tile(img: np.ndarray, text: str) -> np.ndarray:
    h, w = img.shape[:2]
    s = TILE / max(h, w)
    small = cv2.resize(img, (max(1, int(w * s)), max(1, int(h * s))), interpolation=cv2.INTER_AREA)
    t = np.full((TILE, TILE, 3), 255, np.uint8)
    t[:small.shape[0], :small.shape[1]] = small
    cv2.rectangle(t, (0, TILE - 14), (TILE - 1, TILE - 1), (0, 0, 0), -1)
    cv2.putText(t, text[:34], (3, TILE - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.33, (255, 255, 255), 1, cv2.LINE_AA)
    return t


def contact_sheet(tiles: List[np.ndarray], columns: int = 8) -> np.ndarray:
    """Tiles (TILE,TILE,3) in rows of ``columns``; (rows*TILE, columns*TILE, 3) uint8."""
    if not tiles:
        return np.full((TILE, TILE, 3), 255, np.uint8)
    rows = (len(tiles) + columns - 1) // columns
    sheet = np.full((rows * TILE, columns * TILE, 3), 255, np.uint8)
    for k, t in enumerate(tiles):
        r, c = divmod(k, columns)
        sheet[r * TILE:(r + 1) * TILE, c * TILE:(c + 1) * TILE] = t
    return sheet


def _variant_runs(photo, mask, gt, *, strands: int, device, hairseg_weights, fits=(True,), growers=("net",)):
    """The pipeline's stages with one preprocessing and one IRHairNet prediction shared by
    every variant (photo fit on / off x grower), as ``pipeline.run`` chains them (previews
    off, nothing written) -> ({variant: row}, strands of the first variant, inputs)."""
    import torch

    from kernels.grid import HairGrid
    from pipeline.fit.report import strand_measures
    from pipeline.job.run import _resolve_device, cover_photo, fit_limits, fit_to_photo, grow, predict
    from pipeline.metrics.asset import asset_metrics
    from pipeline.metrics.image import image_angle_error, image_orientation_l1
    from pipeline.photo.preprocess import preprocess

    dev = _resolve_device(device)
    grid = HairGrid(1)
    t = {}
    t0 = time.perf_counter()
    inputs = preprocess(photo, mask=mask, hairseg_weights=hairseg_weights)
    t["preprocess"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    occ, ori = predict(inputs, grid, dev)
    t["irhairnet"] = time.perf_counter() - t0
    out, first = {}, None
    for fit in fits:
        o, r, rep_fit, limits = occ, ori, None, fit_limits(None)
        tt = dict(t)
        if fit:
            t0 = time.perf_counter()
            fitted = fit_to_photo(occ, ori, inputs, grid)
            tt["fit"] = time.perf_counter() - t0
            o, r, limits = fitted.occupancy, fitted.orientation, fit_limits(fitted)
            rep_fit = {"field": {"before": fitted.before, "after": fitted.after}, **fitted.counts}
        for grower in growers:
            t0 = time.perf_counter()
            st = grow(r, o, grid, grower=grower, n_strands=int(strands), seed=0, device=dev, **limits)
            tg = dict(tt, **{f"grow_{grower}": time.perf_counter() - t0})
            if fit:
                t0 = time.perf_counter()
                st = cover_photo(st, fitted, inputs, grid, dev, 0, grower=grower)
                tg["fit_cover"] = time.perf_counter() - t0
                rep_fit.update(fitted.counts)
            sil = frame_to_photo_mask(strand_silhouette(st, inputs), inputs.transform, photo.shape[:2])
            am = asset_metrics(st)
            row = {"orientation_l1": image_orientation_l1(st, inputs.theta_256, inputs.mask_256),
                   "angle_error_deg": image_angle_error(st, inputs.theta_256, inputs.mask_256),
                   "silhouette": mask_scores(sil, gt), "silhouette_run_mask": strand_measures(st, inputs)["silhouette"],
                   "occupied_voxels": int(torch.count_nonzero(o)), "num_strands": st.num_strands,
                   "strand_length_m": float(st.lengths().mean()), "valid_roots": am["valid_roots"],
                   "penetration_points": am["penetration_points"], "timings_s": tg}
            if rep_fit is not None:
                row["fit"] = rep_fit
            out[f"{'fit' if fit else 'nofit'}_{grower}"] = row
            if first is None:
                first = st
    return out, first, inputs


def bench_photo(path: pathlib.Path, model, *, masks_only: bool, grabcut: bool, refine: bool,
                strands: int, device, hairseg_weights, tiles: Optional[list], runs=("auto", "gt"),
                fits=(True,), growers=("net",)) -> Dict:
    """One photo's row (module docstring)."""
    from pipeline.photo.checks import input_warnings
    from pipeline.photo.face import detect_faces
    from pipeline.photo.segment import auto_hair_mask, hair_probability

    photo = read_rgb(path)
    gt = ground_truth(path, photo.shape[:2])
    row: Dict = {"photo": path.name, "folder": path.parent.parent.name + "/" + path.parent.name,
                 "size_hw": list(photo.shape[:2])}
    t0 = time.perf_counter()
    faces = detect_faces(photo)
    row["seconds_face"] = time.perf_counter() - t0
    face = faces[0] if faces else None
    row.update(face_found=face is not None, faces=len(faces),
               face=face.to_dict() if face is not None else None)
    t0 = time.perf_counter()
    prob = hair_probability(photo, model)
    row["seconds_segmenter"] = time.perf_counter() - t0
    mask = auto_hair_mask(photo, face, probability=prob)
    row["mask"] = mask_scores(mask, gt)
    row["mask_raw"] = mask_scores(prob >= 0.5, gt)
    row["mask_area_px"] = int(mask.sum())
    row["warnings"] = [w["code"] for w in input_warnings(mask, face)] if mask.any() else ["empty_mask"]
    if grabcut:
        from pipeline.photo.hairmask import auto_hair_mask as grabcut_mask

        row["mask_grabcut"] = mask_scores(grabcut_mask(photo, face), gt) if face is not None else None
    if refine:
        from pipeline.photo.segment import REFINE_GRABCUT

        t0 = time.perf_counter()
        refined = auto_hair_mask(photo, face, probability=prob, refine=not REFINE_GRABCUT)
        row["seconds_refine"] = time.perf_counter() - t0
        row["mask_refined" if not REFINE_GRABCUT else "mask_unrefined"] = mask_scores(refined, gt)
    overlay = None
    if not masks_only:
        for key, m in (("auto", None), ("gt", gt)):
            if key not in runs or (key == "gt" and gt is None):
                continue
            t0 = time.perf_counter()
            try:
                variants, first, inputs = _variant_runs(photo, m, gt, strands=strands, device=device,
                                                        hairseg_weights=hairseg_weights, fits=fits, growers=growers)
            except ValueError as e:  # no face, empty mask, empty prediction: recorded, not fatal
                row[f"run_{key}"] = {"error": str(e)}
                continue
            sec = time.perf_counter() - t0
            for name, r in variants.items():
                # the default pipeline (fit on, GrowingNet) keeps the short key run_auto / run_gt
                r["seconds_total"] = sec
                row[f"run_{key}" if name == "fit_net" else f"run_{key}_{name}"] = r
            if key == "auto":
                from pipeline.job.preview import overlay_on_photo

                overlay = overlay_on_photo(first, inputs, max_strands=1500)
    if tiles is not None:
        img = photo.copy()
        _outline(img, gt, (255, 0, 0))
        _outline(img, mask, (0, 255, 0))
        iou = row["mask"]["iou"] if row["mask"] else None
        tiles.append(_tile(img, f"{path.stem[:22]} IoU {iou:.2f}" if iou is not None else path.stem))
        if overlay is not None:
            tiles.append(_tile(overlay, "strands"))
    return row


def _get(row: Dict, dotted: str):
    v = row
    for k in dotted.split("."):
        if not isinstance(v, dict) or v.get(k) is None:
            return None
        v = v[k]
    return v


SUMMARY_KEYS = ("face_found", "mask.iou", "mask.precision", "mask.recall", "mask_raw.iou",
                "mask_grabcut.iou", "mask_grabcut.precision", "mask_grabcut.recall", "mask_refined.iou", "mask_refined.precision", "mask_refined.recall", "mask_unrefined.iou",
                "seconds_face", "seconds_segmenter", "seconds_refine",
                "run_auto.orientation_l1", "run_auto.angle_error_deg", "run_auto.silhouette.iou",
                "run_auto.occupied_voxels", "run_auto.num_strands", "run_auto.seconds_total",
                "run_auto.timings_s.preprocess", "run_auto.timings_s.irhairnet", "run_auto.timings_s.grow_net",
                "run_gt.orientation_l1", "run_gt.angle_error_deg", "run_gt.silhouette.iou",
                "run_gt.occupied_voxels", "run_gt.num_strands")


#: per-run numbers summarised for every run variant present (run_auto_nofit_trace, ...)
RUN_KEYS = ("orientation_l1", "angle_error_deg", "silhouette.iou", "silhouette.precision", "silhouette.recall",
            "silhouette_run_mask.iou", "silhouette_run_mask.recall", "strand_length_m", "valid_roots",
            "penetration_points", "timings_s.fit", "timings_s.fit_cover", "fit.field.after.silhouette.iou",
            "fit.branches", "num_strands")


def summarize(rows: List[Dict]) -> Dict:
    """Means (and counts) of :data:`SUMMARY_KEYS` and of :data:`RUN_KEYS` for every run
    variant over ``rows``, nulls skipped."""
    out: Dict = {"photos": len(rows)}
    variants = sorted({k for r in rows for k in r if k.startswith("run_")})
    keys = list(SUMMARY_KEYS) + [f"{v}.{k}" for v in variants for k in RUN_KEYS]
    for k in dict.fromkeys(keys):
        vals = [_get(r, k) for r in rows]
        vals = [float(v) for v in vals if v is not None and np.isfinite(v)]
        if vals:
            out[k] = {"mean": float(np.mean(vals)), "median": float(np.median(vals)), "n": len(vals)}
    return out


def _settings(folders, weights, limit, masks_only, strands, device, runs, fits=(True,), growers=("net",)) -> Dict:
    """What a partial result must match to be resumed."""
    return {"bench": "photos", "masks_only": bool(masks_only), "folders": [str(f) for f in folders],
            "limit": limit, "runs": list(runs) if not masks_only else [],
            "weights": str(weights or "weights/hairseg.pt"), "strands": int(strands), "device": str(device),
            "fit": ["on" if f else "off" for f in fits], "growers": list(growers)}


def resumable_rows(path, settings: Dict) -> List[Dict]:
    """Rows of an earlier, interrupted run written to ``path`` with the same ``settings``
    (empty when the file is absent); a file from other settings is a ``ValueError``."""
    path = pathlib.Path(path)
    if not path.is_file():
        return []
    with open(path) as f:
        old = json.load(f)
    differ = sorted(k for k, v in settings.items() if old.get(k) != v)
    if differ:
        raise ValueError(f"--resume: {path} was written with other settings ({', '.join(differ)})")
    return list(old.get("rows", []))


def run_bench(folders, *, weights=None, limit=None, masks_only=False, grabcut=False, refine=False,
              strands=10000, device="cpu", sheet=None, progress=True, runs=("auto", "gt"),
              checkpoint=None, resume=False, fits=(True,), growers=("net",)) -> Dict:
    """The whole bench (module docstring) -> the JSON-ready result. ``checkpoint``: a JSON
    path rewritten after every photo (``"complete": false`` until the end); ``resume``: keep
    the rows already there (same settings) and run only the missing photos (the contact
    sheet then shows only the photos run now)."""
    import torch

    from pipeline.photo.checks import strict_json
    from pipeline.photo.segment import load_segmenter

    settings = _settings(folders, weights, limit, masks_only, strands, device, runs, fits, growers)
    rows: List[Dict] = resumable_rows(checkpoint, settings) if (resume and checkpoint) else []
    done = {(r["folder"], r["photo"]) for r in rows}
    model = load_segmenter(weights)
    from pipeline.paths import HAIRSEG_WEIGHTS

    wpath = pathlib.Path(weights) if weights else HAIRSEG_WEIGHTS
    md5 = hashlib.md5((wpath / "hairseg.pt" if wpath.is_dir() else wpath).read_bytes()).hexdigest()
    tiles = [] if sheet else None
    t_all = time.perf_counter()

    def result(complete: bool) -> Dict:
        groups = sorted({r["folder"] for r in rows})
        return strict_json({
            **settings, "weights_md5": md5, "complete": complete, "torch_threads": torch.get_num_threads(),
            "platform": platform.platform(), "cpu_count": os.cpu_count(), "seconds": time.perf_counter() - t_all,
            "summary": {"all": summarize(rows), **{g: summarize([r for r in rows if r["folder"] == g]) for g in groups}},
            "rows": rows,
        })

    for folder in folders:
        files = list_photos(folder, limit)
        for k, p in enumerate(files):
            if (p.parent.parent.name + "/" + p.parent.name, p.name) in done:
                continue
            rows.append(bench_photo(p, model, masks_only=masks_only, grabcut=grabcut, refine=refine,
                                    strands=strands, device=device, hairseg_weights=weights, tiles=tiles,
                                    runs=runs, fits=fits, growers=growers))
            if checkpoint:
                _write_json(pathlib.Path(checkpoint), result(False))
            if progress:
                m = rows[-1]["mask"]
                print(f"[{k + 1}/{len(files)}] {p.name}: face {rows[-1]['face_found']}, "
                      f"IoU {m['iou']:.3f}" if m else f"[{k + 1}/{len(files)}] {p.name}", file=sys.stderr, flush=True)
    if sheet:
        _write_png(pathlib.Path(sheet), contact_sheet(tiles))
    return result(True)


def calibrate(folders, limit=None) -> Dict:
    """Medians / percentiles of the mask-alignment and mask-area statistics (module docstring)."""
    from pipeline.photo.face import alignment_transform, detect_faces
    from pipeline.photo.mask_align import measure_mask
    from pipeline.photo.preprocess import _warp_mask

    vals = []
    for folder in folders:
        for p in list_photos(folder, limit):
            photo = read_rgb(p)
            gt = ground_truth(p, photo.shape[:2])
            faces = detect_faces(photo, upsample=0)
            if gt is None or not gt.any() or not faces:
                continue
            mf = _warp_mask(gt, alignment_transform(faces[0], 256), 256)
            if mf.any():
                vals.append(list(measure_mask(mf)) + [gt.sum() / faces[0].interocular ** 2])
    a = np.asarray(vals, np.float64)
    pct = (1, 2, 5, 25, 50, 75, 95, 98, 99)
    return {"n": len(vals), "percentiles": list(pct),
            **{name: np.percentile(a[:, k], pct).tolist() for k, name in
               enumerate(("frame_top", "frame_center_x", "frame_width", "area_over_iod2"))}}


def _write_png(path: pathlib.Path, rgb: np.ndarray) -> None:
    from pipeline.io.atomic import atomic_write

    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise RuntimeError("PNG encoding failed")
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path) as f:
        f.write(buf.tobytes())


def _write_json(path: pathlib.Path, obj) -> None:
    from pipeline.io.atomic import atomic_write

    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path, "w") as f:
        json.dump(obj, f, indent=1, allow_nan=False)
        f.write("\n")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--photos", action="append", required=True, help="folder of photos (repeatable)")
    p.add_argument("--weights", default=None, help="hairseg weights (default weights/hairseg.pt)")
    p.add_argument("--json", required=True, help="write the result here")
    p.add_argument("--sheet", default=None, help="contact sheet PNG")
    p.add_argument("--limit", type=int, default=None, help="N photos per folder, evenly spaced")
    p.add_argument("--masks-only", action="store_true", help="face + mask only (skip the 3-D stages)")
    p.add_argument("--grabcut", action="store_true", help="also score the old face-box GrabCut mask")
    p.add_argument("--refine", action="store_true", help="also score the GrabCut refinement of the segmenter")
    p.add_argument("--strands", type=int, default=10000)
    p.add_argument("--runs", default="auto,gt", help="whole-pipeline runs: auto (segmenter mask), gt "
                                                     "(ground-truth mask), or both (default)")
    p.add_argument("--fit", default="on", help="photo fit of the runs: on, off or on,off (both on the same "
                                               "preprocessing and prediction; default on)")
    p.add_argument("--growers", default="net", help="growers of the runs: net, trace or net,trace (default net)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    p.add_argument("--calibrate", action="store_true", help="measure the mask-alignment constants")
    p.add_argument("--resume", action="store_true", help="--json is rewritten after every photo; with --resume "
                                                         "the photos already there (same settings) are kept")
    a = p.parse_args(argv)
    fits = tuple(dict.fromkeys({"on": True, "off": False}[f] for f in a.fit.split(",") if f))
    growers = tuple(dict.fromkeys(g for g in a.growers.split(",") if g))
    if not fits or not growers or any(g not in ("net", "trace") for g in growers):
        p.error("--fit takes on/off and --growers net/trace, comma-separated")
    if a.threads:
        import torch

        torch.set_num_threads(a.threads)
    if a.calibrate:
        res = calibrate(a.photos, a.limit)
    else:
        res = run_bench(a.photos, weights=a.weights, limit=a.limit, masks_only=a.masks_only, grabcut=a.grabcut,
                        refine=a.refine, strands=a.strands, device=a.device, sheet=a.sheet,
                        runs=tuple(r for r in a.runs.split(",") if r), checkpoint=a.json, resume=a.resume,
                        fits=fits, growers=growers)
    _write_json(pathlib.Path(a.json), res)
    print(json.dumps(res.get("summary", res), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
