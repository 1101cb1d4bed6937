"""How close synthetic renders are to real photos in what the orientation filter sees.

``python bench/bench_render_vs_photos.py --json out.json [--photos DIR] [--count 40]
[--samples 36] [--n-strands 3000]``

On the gray image the Gabor filter of the photo pipeline reads
(:func:`pipeline.photo.orientation.orientation_map`: ``cv2`` RGB->gray / 255 of the photo,
the plain render's luminance), with its hair mask, three numbers per image:
``hair_level`` (median gray of the hair), ``outside_level`` (median gray of a 3 px band just
outside the mask) and ``edge_contrast`` (median gray of a 3 px band just inside minus
``outside_level``). Real: the first ``--count`` photos (sorted) of ``--photos`` (default
``hairseg/figaro1k/test`` of ``$HDHAIR_SHARED_DATA`` or ``../shared/data``, ground-truth
masks), longest side 512. Synthetic:
``--samples`` generated hairstyles (every family in turn, seed k) rendered at 512 both
``plain`` (:func:`kernels.raster.rasterize_strands` over black) and ``photo``
(:func:`pipeline.data.synth_render.photo_render`). Reported: each statistic's quartiles,
and the 1-D Wasserstein distance (mean absolute difference of matched quantiles) between
the real and each synthetic distribution; lower is closer to the photos.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform

import numpy as np


def image_stats(gray: np.ndarray, mask: np.ndarray) -> dict:
    """The three statistics of a gray image (H, W) in [0, 1] with hair mask (H, W) bool."""
    import cv2

    k = np.ones((7, 7), np.uint8)  # 3 px either side of the boundary
    m = mask.astype(np.uint8)
    inner = mask & ~cv2.erode(m, k).astype(bool)
    outer = cv2.dilate(m, k).astype(bool) & ~mask
    out = float(np.median(gray[outer])) if outer.any() else 0.0
    return {"hair_level": float(np.median(gray[mask])), "outside_level": out,
            "edge_contrast": float(np.median(gray[inner]) - out) if inner.any() else 0.0}


def wasserstein_1d(a, b, n: int = 101) -> float:
    q = np.linspace(0.0, 1.0, n)
    return float(np.mean(np.abs(np.quantile(a, q) - np.quantile(b, q))))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", required=True)
    ap.add_argument("--photos", default=None)
    ap.add_argument("--count", type=int, default=40)
    ap.add_argument("--samples", type=int, default=36)
    ap.add_argument("--n-strands", type=int, default=3000)
    a = ap.parse_args(argv)

    import cv2

    from kernels.grid import HairGrid
    from kernels.raster import rasterize_strands
    from pipeline.data import synth
    from pipeline.data.bust import bust_depth_map
    from pipeline.data.dataset import set_threads
    from pipeline.data.synth_render import photo_render

    set_threads(1)
    base = os.environ.get("HDHAIR_SHARED_DATA")
    shared = pathlib.Path(base) if base else pathlib.Path(__file__).resolve().parents[2] / "shared" / "data"
    root = pathlib.Path(a.photos) if a.photos else shared / "hairseg" / "figaro1k" / "test"
    if not root.is_dir():
        raise SystemExit(f"{root}: no photo folder (pass --photos)")
    names = sorted(p for p in root.glob("*.jpg") if (root / f"{p.stem}_hair.png").exists())[:a.count]
    if not names:
        raise SystemExit(f"{root}: no NAME.jpg with NAME_hair.png")
    real = []
    for p in names:
        img = cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB)
        mask = cv2.imread(str(root / f"{p.stem}_hair.png"), cv2.IMREAD_GRAYSCALE) > 127
        s = 512 / max(img.shape[:2])
        if s < 1:
            img = cv2.resize(img, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
            mask = cv2.resize(mask.astype(np.uint8), (img.shape[1], img.shape[0]), interpolation=cv2.INTER_NEAREST) > 0
        if mask.sum() < 100:
            continue
        real.append(image_stats(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0, mask))

    grid = HairGrid.default()
    bd, _ = bust_depth_map(512, grid)
    plain, photo = [], []
    for k in range(a.samples):
        st = synth.STYLES[k % len(synth.STYLES)]
        s = synth.generate(st, seed=k, n_strands=a.n_strands)
        r = rasterize_strands(s.points, s.offsets, grid, 512, seed=k, occluder_depth=bd)
        m = r.mask.numpy()
        plain.append(image_stats(r.luminance.numpy(), m))
        rgb, rp = photo_render(s.points, s.offsets, grid, 512, seed=k)
        photo.append(image_stats(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0, rp.mask.numpy()))

    keys = ("hair_level", "outside_level", "edge_contrast")
    table = {}
    for key in keys:
        rv = np.array([x[key] for x in real])
        row = {"real_quartiles": np.quantile(rv, [0.25, 0.5, 0.75]).round(4).tolist()}
        for name, vals in (("plain", plain), ("photo", photo)):
            sv = np.array([x[key] for x in vals])
            row[f"{name}_quartiles"] = np.quantile(sv, [0.25, 0.5, 0.75]).round(4).tolist()
            row[f"{name}_w1_to_real"] = round(wasserstein_1d(rv, sv), 4)
        table[key] = row
    out = {"bench": "render_vs_photos", "photos": f"{root.parent.name}/{root.name}", "n_photos": len(real),
           "n_samples": a.samples, "n_strands": a.n_strands, "stats": table, "cpu_count": os.cpu_count(),
           "load_average": list(os.getloadavg()), "platform": platform.platform()}
    tmp = a.json + ".tmp"
    with open(tmp, "w") as f:
        json.dump(out, f, indent=2)
    os.replace(tmp, a.json)
    print(json.dumps(table, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
