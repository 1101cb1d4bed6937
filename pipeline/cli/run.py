"""``hdhair run``: the main job on the command line (its choices and defaults are the job's:
:mod:`pipeline.job.run`)."""
from __future__ import annotations

import argparse
import sys
import time

from pipeline.job import run as job


def _cmd_run(args) -> int:
    from pipeline.job.run import EXAMPLE_IMAGE, run

    image = args.image or str(EXAMPLE_IMAGE)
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

    formats = [f for f in args.format.split(",") if f]
    res = run(image, mask=args.mask, grower=args.grower, out_dir=args.out, formats=formats,
              device=args.device, seed=args.seed, n_strands=args.strands, resolution=args.resolution,
              weights=args.weights, previews=not args.no_previews, progress=progress,
              aligned=args.aligned, flip_average=args.flip_average, face_index=args.face_index,
              hairseg_weights=args.hairseg_weights, rooting=args.rooting, fit=args.fit)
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
    for name, path in sorted(res.files.items()):
        print(f"  {path}")
    return 0


def register(subparsers) -> None:
    """``hdhair run [IMAGE] [-o OUT] [--mask M] [--grower net|trace] [--rooting scalp|volume] [--format ...]
    [--device ...]``."""
    p = subparsers.add_parser(
        "run", help="portrait photo -> 3-D hair strands, report and previews",
        description="Reconstruct 3-D hair strands from one portrait photo. Without IMAGE the shipped "
                    "example portrait is used.")
    p.add_argument("image", nargs="?", help="portrait photo (default: the shipped example)")
    p.add_argument("-o", "--out", default="out", help="output folder (default: ./out)")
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
    p.add_argument("--flip-average", action="store_true",
                   help="average IRHairNet's fields with those of the mirrored photo (twice its time)")
    p.add_argument("--fit", action=argparse.BooleanOptionalAction, default=job.DEFAULT_FIT,
                   help="fit the network's hair volume and directions to the photo before growth "
                        "(default on; --no-fit grows in the network's fields as they are)")
    p.set_defaults(func=_cmd_run)
