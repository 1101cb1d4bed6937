"""``hdhair run``: the main job on the command line."""
from __future__ import annotations

import sys
import time


def _cmd_run(args) -> int:
    from pipeline.job.run import EXAMPLE_IMAGE, run

    image = args.image or str(EXAMPLE_IMAGE)
    stages = ["preprocess", "irhairnet", f"grow_{args.grower}", "curl", "groom", "metrics", "write"]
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
              hairseg_weights=args.hairseg_weights, rooting=args.rooting, curl=args.curl)
    print(f"      done in {time.perf_counter() - t0[0]:.2f} s", file=sys.stderr, flush=True)
    from pipeline.photo.checks import format_warning

    for w in res.report.get("warnings", []):
        print(format_warning(w), file=sys.stderr, flush=True)
    m = res.report["metrics"]
    l1, ang = m["orientation_l1"], m["angle_error_deg"]
    score = (f"orientation L1 {l1:.4f}, angle error {ang:.1f} deg" if l1 is not None and ang is not None
             else "orientation metrics: none (no strand point inside the hair mask)")
    print(f"{res.strands.num_strands} strands, {res.strands.num_points} points ({score})")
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
    p.add_argument("--grower", choices=("net", "trace"), default="net",
                   help="GrowingNet ('net', default) or the traditional Warp tracer ('trace')")
    p.add_argument("--rooting", choices=("scalp", "volume"), default="scalp",
                   help="'scalp' (default): --strands roots spread over the covered scalp, grown root to tip "
                        "with head collisions; 'volume': seeds in the predicted volume grown both ways "
                        "(strands not attached to the scalp)")
    from pipeline.io.formats import FORMATS  # every writer (the main job checks the same list)

    p.add_argument("--format", default="data,hair,ply,npz",
                   help="comma-separated strand formats: " + ",".join(e.lstrip(".") for e in FORMATS))
    p.add_argument("--device", default=None, help="cpu or cuda (default: cuda when available)")
    p.add_argument("--strands", type=int, default=10000,
                   help="number of strands: roots on the scalp, or seeds with --rooting volume (default 10000)")
    p.add_argument("--resolution", type=int, choices=(1, 2, 4), default=1,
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
    p.add_argument("--curl", default="auto", metavar="auto|none|RADIUS_MM,PERIOD_MM",
                   help="strand curl after growth: 'auto' (default: estimated from the photo, none on straight "
                        "hair), 'none' (the grown strands as they are) or a fixed radius and period in mm, e.g. 6,25")
    p.add_argument("--flip-average", action="store_true",
                   help="average IRHairNet's fields with those of the mirrored photo (twice its time)")
    p.set_defaults(func=_cmd_run)
