"""``hdhair run``: the main job on the command line, for one photo or many.

Its choices and defaults are the job's (:mod:`pipeline.job.run`). One photo (or none: the
shipped example) writes into ``-o OUT`` itself and prints each
stage. Several photos, or a folder of them, write one folder per photo, ``OUT/<stem>/``,
with the networks loaded once, a progress bar over the photos, a photo that fails reported
and skipped, a summary at the end and exit status 1 when any failed. ``--resume`` skips
photos whose folder is complete (it holds the ``manifest.json`` written last,
:mod:`pipeline.job.outputs`).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

#: file name endings read as photos in a folder given to ``hdhair run``
PHOTO_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")


def _photos(items):
    """The photos named on the command line (a folder: its photos, sorted) -> list of Path,
    and whether this is a batch (several photos or a folder). ValueError names an empty
    folder; a missing or unreadable photo is the job's error (in a batch: that photo's)."""
    out, batch = [], len(items) > 1
    for it in items:
        p = Path(it)
        if p.is_dir():
            batch = True
            found = sorted(q for q in p.iterdir() if q.is_file() and q.suffix.lower() in PHOTO_SUFFIXES)
            if not found:
                raise ValueError(f"{p}: no photos in this folder ({', '.join(PHOTO_SUFFIXES)})")
            out += found
        else:
            out.append(p)
    return out, batch


def _out_names(photos):
    """One output folder name per photo: its stem, or ``stem_ext`` where stems collide."""
    stems = [p.stem for p in photos]
    names = [f"{p.stem}_{p.suffix.lstrip('.').lower()}" if stems.count(p.stem) > 1 else p.stem for p in photos]
    seen = {}
    for i, n in enumerate(names):  # the same file named twice: a numbered second folder
        seen[n] = seen.get(n, 0) + 1
        if seen[n] > 1:
            names[i] = f"{n}_{seen[n]}"
    return names


def _is_complete(out_dir) -> bool:
    from pipeline.job.outputs import read_manifest

    return bool(read_manifest(out_dir).get("complete"))


def _run_kwargs(args):
    formats = [f for f in args.format.split(",") if f]
    return dict(grower=args.grower, formats=formats, device=args.device, seed=args.seed, n_strands=args.strands,
                resolution=args.resolution, weights=args.weights, previews=not args.no_previews,
                aligned=args.aligned, flip_average=args.flip_average, face_index=args.face_index,
                hairseg_weights=args.hairseg_weights, rooting=args.rooting, fit=args.fit, dense=args.dense,
                curl=args.curl)


def _cmd_batch(args, photos) -> int:
    """Many photos, one process: OUT/<stem>/ each; failures reported and skipped."""
    from tqdm import tqdm

    from pipeline.job.run import run

    if args.mask:
        raise ValueError("--mask names one photo's mask: use it with a single photo, not a batch")
    out = Path(args.out)
    kwargs = _run_kwargs(args)
    failed, skipped, done = [], [], []
    t_all = time.perf_counter()
    bar = tqdm(list(zip(photos, _out_names(photos))), desc="photos", unit="photo", file=sys.stderr,
               dynamic_ncols=True)
    for photo, name in bar:
        dest = out / name
        bar.set_postfix_str(photo.name, refresh=True)
        if args.resume and _is_complete(dest):
            skipped.append(photo)
            continue
        existed = dest.exists()
        try:
            res = run(str(photo), out_dir=dest, **kwargs)
        except KeyboardInterrupt:
            raise
        except Exception as exc:  # one bad photo must not stop the batch: reported, skipped
            kind = "" if isinstance(exc, (ValueError, OSError)) else f"{type(exc).__name__}: "
            tqdm.write(f"hdhair: {photo}: error: {kind}{exc}", file=sys.stderr)
            failed.append((photo, str(exc)))
            if not existed and dest.is_dir() and not any(dest.iterdir()):
                dest.rmdir()  # the run made the folder and left nothing in it
            continue
        done.append(photo)
        tqdm.write(f"{photo.name}: {res.strands.num_strands} strands -> {dest}", file=sys.stdout)
    bar.close()
    secs = time.perf_counter() - t_all
    print(f"{len(done)} done, {len(skipped)} skipped (complete), {len(failed)} failed of {len(photos)} photos "
          f"in {secs:.1f} s -> {out}", file=sys.stderr)
    for photo, msg in failed:
        print(f"  failed: {photo}: {msg}", file=sys.stderr)
    return 1 if failed else 0

from pipeline.job import run as job


def _cmd_run(args) -> int:
    from pipeline.job.run import EXAMPLE_IMAGE

    photos, batch = _photos(args.image) if args.image else ([Path(EXAMPLE_IMAGE)], False)
    if batch:
        return _cmd_batch(args, photos)
    if args.resume and _is_complete(args.out):
        print(f"{args.out}: complete (manifest.json), skipped (--resume)", file=sys.stderr)
        return 0
    from pipeline.job.run import run

    image = str(photos[0])
    stages = job.stages_for(args.grower, fit=args.fit, rooting=args.rooting)
    t0 = [time.perf_counter()]
    seen = []

    def progress(name):
        now = time.perf_counter()
        if seen:
            print(f"      done in {now - t0[0]:.2f} s", file=sys.stderr, flush=True)
        t0[0] = now
        seen.append(name)
        k = stages.index(name) + 1 if name in stages else len(seen)
        print(f"[{k}/{len(stages)}] {name} ...", file=sys.stderr, flush=True)

    res = run(image, mask=args.mask, out_dir=args.out, progress=progress, **_run_kwargs(args))
    print(f"      done in {time.perf_counter() - t0[0]:.2f} s", file=sys.stderr, flush=True)
    from pipeline.photo.checks import format_warning

    for w in res.report.get("warnings", []):
        print(format_warning(w), file=sys.stderr, flush=True)
    m = res.report["metrics"]
    l1, ang = m["orientation_l1"], m["angle_error_deg"]
    score = (f"orientation L1 {l1:.4f}, angle error {ang:.1f} deg" if l1 is not None and ang is not None
             else "orientation metrics: none (no strand point inside the hair mask)")
    print(f"{res.strands.num_strands} strands, {res.strands.num_points} points ({score})")
    f = res.report.get("fit") or {}
    if f.get("enabled"):
        b, a_ = f["field"]["before"], f["field"]["after"]

        def num(x, spec):
            return "n/a" if x is None else format(x, spec)

        print(f"photo fit: volume vs mask IoU {num(b['silhouette']['iou'], '.3f')} -> "
              f"{num(a_['silhouette']['iou'], '.3f')}, visible angle error {num(b['angle_error_deg'], '.1f')} -> "
              f"{num(a_['angle_error_deg'], '.1f')} deg (+{f['added_voxels']} / -{f['carved_voxels']} voxels, "
              f"{num(f['seconds'], '.2f')} s)")
    a = res.report.get("asset")
    if a:
        print(f"roots on the scalp {100 * a['valid_roots']:.1f} %, points inside the head "
              f"{100 * a['penetration_points']:.2f} %, {a.get('guides', 0)} guides, {a.get('clumps', 0)} clumps")
    c = res.report.get("curl") or {}
    if c.get("applied") and c.get("kind") in ("braids", "locks"):
        print(f"curl: {c['strands_curled']} strands in {c.get('braids', c.get('locks'))} {c['kind']} (median arc/chord "
              f"{c['arc_chord_median_before'] or 0:.2f} -> {c['arc_chord_median_after'] or 0:.2f})")
    elif c.get("applied"):
        print(f"curl: {c['strands_curled']} strands, radius {c['radius_mm_median']:.1f} mm, period "
              f"{c['period_mm_median']:.1f} mm (median arc/chord {c['arc_chord_median_before'] or 0:.2f} -> "
              f"{c['arc_chord_median_after'] or 0:.2f})")
    elif c:
        print(f"curl: none ({'straight hair in the photo' if c.get('mode') == 'auto' else 'off'})")
    for name, path in sorted(res.files.items()):
        print(f"  {path}")
    return 0


def register(subparsers) -> None:
    """``hdhair run [PHOTO ... | DIR] [-o OUT] [--resume] [--mask M] [--grower net|trace]
    [--rooting scalp|volume] [--format ...] [--device ...]``."""
    p = subparsers.add_parser(
        "run", help="portrait photo(s) -> 3-D hair strands, report and previews",
        description="Reconstruct 3-D hair strands from portrait photos. Without IMAGE the shipped "
                    "example portrait is used. One photo writes into OUT; several photos or a folder "
                    "write OUT/<photo name>/ each, with the networks loaded once.")
    p.add_argument("image", nargs="*", metavar="PHOTO",
                   help="portrait photo(s) or folder(s) of photos (default: the shipped example)")
    p.add_argument("-o", "--out", default="out",
                   help="output folder (default: ./out); with several photos, one subfolder per photo")
    p.add_argument("--resume", action="store_true",
                   help="skip photos whose output folder is complete (has its manifest.json)")
    p.add_argument("--mask", help="hair mask image in the photo's pixels (default: automatic, from the "
                                 "hair segmenter; every run writes the mask it used as OUT/mask.png)")
    p.add_argument("--grower", choices=job.GROWERS, default=job.DEFAULT_GROWER,
                   help="GrowingNet ('net') or the traditional Warp tracer ('trace') "
                        f"(default: {job.DEFAULT_GROWER})")
    p.add_argument("--rooting", choices=job.ROOTINGS, default=job.DEFAULT_ROOTING,
                   help="'scalp': --strands roots spread over the covered scalp, grown root to tip "
                        "with head collisions; 'volume': seeds in the predicted volume grown both ways "
                        f"(strands not attached to the scalp) (default: {job.DEFAULT_ROOTING})")
    p.add_argument("--format", default=",".join(job.DEFAULT_FORMATS),
                   help="comma-separated strand formats: " + ",".join(job.KNOWN_FORMATS)
                        + f" (default: {','.join(job.DEFAULT_FORMATS)})")
    p.add_argument("--device", default=None, help="cpu or cuda (default: cuda when available)")
    p.add_argument("--strands", type=int, default=job.DEFAULT_STRANDS,
                   help="number of strands: roots on the scalp, or seeds with --rooting volume "
                        f"(default {job.DEFAULT_STRANDS}, at most {job.MAX_STRANDS})")
    p.add_argument("--resolution", type=int, choices=job.RESOLUTIONS, default=job.RESOLUTIONS[0],
                   help="field resolution multiplier (default 1: 96x128x128)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--weights", help="folder with irhairnet.pt and growingnet.pt (default: shipped)")
    p.add_argument("--aligned", action="store_true",
                   help="the photo is already aligned to the bust frame (skip face detection)")
    p.add_argument("--face-index", type=int, default=0,
                   help="which detected face to use, 0 = the largest (default)")
    p.add_argument("--hairseg-weights", default=None,
                   help="hair-segmenter weights for the automatic mask (default: weights/hairseg.pt)")
    p.add_argument("--no-previews", action="store_true", help="skip the preview PNGs")
    p.add_argument("--curl", default=job.DEFAULT_CURL, metavar="auto|none|RADIUS_MM,PERIOD_MM",
                   help="strand curl after growth: 'auto' (default: estimated from the photo, none on straight "
                        "hair), 'none' (the grown strands as they are) or a fixed radius and period in mm, e.g. 6,25")
    p.add_argument("--flip-average", action="store_true",
                   help="average IRHairNet's fields with those of the mirrored photo (twice its time)")
    p.add_argument("--fit", action=argparse.BooleanOptionalAction, default=job.DEFAULT_FIT,
                   help="fit the network's hair volume and directions to the photo before growth "
                        "(default on; --no-fit grows in the network's fields as they are)")
    p.add_argument("--dense", action="store_true",
                   help="decode IRHairNet at every voxel of the mask's hull (the slower earlier path, for "
                        "comparison; same fields)")
    p.set_defaults(func=_cmd_run)
