"""Contact sheet of the photo fit: real photos, their strands without and with the fit.

    python bench/sheet_photo_fit.py PHOTO [PHOTO ...] --out docs/bench/photo_fit_sheet.jpg
        [--grower trace|net] [--strands 10000] [--device cpu]

One row per photo, tiles of 256 px: the photo with the automatic mask's outline (green) and,
when ``NAME_hair.png`` lies beside it, the ground truth's (red); the strands drawn into the
photo (parts hidden by the head and body left out) without the fit and with it; the
strands from the side (the viewer's colours) without and with the fit. Both variants share
one preprocessing and one IRHairNet prediction; each tile names its silhouette IoU against
the ground truth (or the run's mask) and the angle error.
"""
from __future__ import annotations

import argparse
import os
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
os.environ.setdefault("WARP_CACHE_PATH", str(ROOT / ".warp-cache"))
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

TILE = 256


def _tile(img: np.ndarray, text: str) -> np.ndarray:
    h, w = img.shape[:2]
    s = TILE / max(h, w)
    small = cv2.resize(img, (max(1, int(w * s)), max(1, int(h * s))), interpolation=cv2.INTER_AREA)
    t = np.full((TILE, TILE, 3), 255, np.uint8)
    y0, x0 = (TILE - small.shape[0]) // 2, (TILE - small.shape[1]) // 2
    t[y0:y0 + small.shape[0], x0:x0 + small.shape[1]] = small
    cv2.rectangle(t, (0, 0), (TILE, 20), (255, 255, 255), -1)
    cv2.putText(t, text, (4, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (20, 20, 20), 1, cv2.LINE_AA)
    return t


def row(photo_path: pathlib.Path, grower: str, strands: int, device: str):
    from bench.bench_photos import _outline, frame_to_photo_mask, ground_truth, mask_scores, strand_silhouette
    from kernels.grid import HairGrid
    from pipeline.job.preview import overlay_on_photo, render_view
    from pipeline.job.run import _resolve_device, cover_photo, fit_limits, fit_to_photo, grow, predict
    from pipeline.metrics.image import image_angle_error
    from pipeline.photo.preprocess import load_photo, preprocess

    dev = _resolve_device(device)
    grid = HairGrid(1)
    photo = load_photo(photo_path)
    gt = ground_truth(photo_path, photo.shape[:2])
    inputs = preprocess(photo)
    occ, ori = predict(inputs, grid, dev)
    img = photo.copy()
    _outline(img, gt, (255, 0, 0))
    _outline(img, inputs.mask_photo, (0, 200, 0))
    tiles = [_tile(img, photo_path.stem[:30])]
    fronts, sides = [], []
    for fit in (False, True):
        o, r, fitted = occ, ori, None
        if fit:
            fitted = fit_to_photo(occ, ori, inputs, grid)
            o, r = fitted.occupancy, fitted.orientation
        st = grow(r, o, grid, grower=grower, n_strands=strands, seed=0, device=dev,
                  **fit_limits(fitted))
        if fitted is not None:
            st = cover_photo(st, fitted, inputs, grid, dev, 0, grower=grower)
        sil = frame_to_photo_mask(strand_silhouette(st, inputs), inputs.transform, photo.shape[:2])
        ref = gt if gt is not None else inputs.mask_photo
        iou = mask_scores(sil, ref)["iou"]
        ang = image_angle_error(st, inputs.theta_256, inputs.mask_256)
        name = "fit" if fit else "no fit"
        fronts.append(_tile(overlay_on_photo(st, inputs, max_strands=2500),
                            f"{name}: IoU {iou:.2f} ({'GT' if gt is not None else 'mask'}), {ang:.0f} deg"))
        sides.append(_tile(render_view(st, yaw=90.0, size=TILE, grid=grid)[:, :, :3], f"{name}: side"))
    return np.concatenate(tiles + fronts + sides, axis=1)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("photos", nargs="+")
    ap.add_argument("--out", required=True)
    ap.add_argument("--grower", default="trace", choices=["trace", "net"])
    ap.add_argument("--strands", type=int, default=10000)
    ap.add_argument("--device", default="cpu")
    a = ap.parse_args(argv)
    rows = []
    for p in a.photos:
        try:
            rows.append(row(pathlib.Path(p), a.grower, a.strands, a.device))
            print(f"{p}: done", flush=True)
        except ValueError as e:  # no face found, empty mask: said, not fatal
            print(f"{p}: skipped ({e})", flush=True)
    if not rows:
        print("no photo could be run", file=sys.stderr)
        return 1
    sheet = np.concatenate(rows, axis=0)
    out = pathlib.Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    ok, buf = cv2.imencode(out.suffix or ".jpg", cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 88])
    if not ok:
        raise RuntimeError("image encoding failed")
    out.write_bytes(buf.tobytes())
    return 0


if __name__ == "__main__":
    sys.exit(main())
