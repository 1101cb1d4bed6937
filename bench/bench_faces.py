"""Face detector comparison on real photos: dlib HOG + 5-point landmarks against OpenCV Haar.

    python bench/bench_faces.py --photos DIR [--photos DIR2 ...] [--limit N] --json OUT

Per folder and detector: the share of photos with a face found, seconds per photo, and the
stability of the two eye centres (the input of the alignment) under a mirror and +-8 deg
rotations about the photo centre: each variant's eyes mapped back into the original's
pixels, the largest distance to the original's eyes in interocular distances (median and
90th percentile over photos where both were found). ``haar`` is the previous front end
(``haarcascade_frontalface_alt2`` then ``_default``, eyes from ``haarcascade_eye`` /
``_eye_tree_eyeglasses`` in the upper box, else a fixed box relation), kept here only for
the comparison; ``dlib`` is ``pipeline.photo.face``.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
os.environ.setdefault("WARP_CACHE_PATH", str(ROOT / ".warp-cache"))
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from bench.bench_photos import list_photos  # noqa: E402

_CASCADES: dict = {}


def _cascade(name):
    if name not in _CASCADES:
        _CASCADES[name] = cv2.CascadeClassifier(cv2.data.haarcascades + name)
    return _CASCADES[name]


def haar_eyes(rgb: np.ndarray):
    """(2,2) eye centres (image-left first) of the largest Haar face, or None."""
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    s = min(1.0, 640 / float(max(gray.shape)))
    small = cv2.resize(gray, None, fx=s, fy=s, interpolation=cv2.INTER_AREA) if s < 1 else gray
    small = cv2.equalizeHist(small)
    ms = max(24, int(0.08 * min(small.shape)))
    boxes = ()
    for name in ("haarcascade_frontalface_alt2.xml", "haarcascade_frontalface_default.xml"):
        boxes = _cascade(name).detectMultiScale(small, 1.1, 5, minSize=(ms, ms))
        if len(boxes):
            break
    if not len(boxes):
        return None
    x, y, w, h = max(boxes, key=lambda b: b[2] * b[3])
    roi = small[y:y + int(0.6 * h), x:x + w]
    for name in ("haarcascade_eye.xml", "haarcascade_eye_tree_eyeglasses.xml"):
        found = _cascade(name).detectMultiScale(roi, 1.1, 3, minSize=(max(w // 10, 4),) * 2,
                                                maxSize=(max(w // 2, 5),) * 2)
        c = [(x + ex + ew / 2.0, y + ey + eh / 2.0) for ex, ey, ew, eh in found]
        left = [p for p in c if p[0] < x + 0.5 * w]
        right = [p for p in c if p[0] >= x + 0.5 * w]
        best, score = None, None
        for a in left:
            for b in right:
                dx, dy = b[0] - a[0], b[1] - a[1]
                d = np.hypot(dx, dy)
                if not (0.3 * w <= d <= 0.7 * w) or abs(dy) > np.tan(np.radians(25)) * abs(dx):
                    continue
                sc = abs(d - 0.48 * w) + abs(0.5 * (a[1] + b[1]) - (y + 0.356 * h))
                if score is None or sc < score:
                    best, score = [a, b], sc
        if best is not None:
            return np.asarray(best, np.float64) / s
    yy = y + 0.356 * h
    return np.array([[x + (0.5 - 0.236) * w, yy], [x + (0.5 + 0.236) * w, yy]], np.float64) / s


def dlib_eyes(rgb: np.ndarray):
    from pipeline.photo.face import detect_faces

    f = detect_faces(rgb)
    return f[0].eye_points() if f else None


DETECTORS = {"dlib": dlib_eyes, "haar": haar_eyes}


def _variants(rgb):
    """(name, image, 2x3 map original px -> variant px)."""
    h, w = rgb.shape[:2]
    out = [("mirror", np.ascontiguousarray(rgb[:, ::-1]), np.array([[-1.0, 0, w], [0, 1.0, 0]]))]
    for deg in (8.0, -8.0):
        A = cv2.getRotationMatrix2D((w / 2.0, h / 2.0), deg, 1.0)
        Mcv = A.copy()
        Mcv[:, 2] = A[:, 2] + A[:, :2] @ np.array([0.5, 0.5]) - 0.5
        img = cv2.warpAffine(rgb, Mcv, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        out.append((f"rot{deg:+.0f}", img, A))
    return out


def bench(folders, limit=None):
    from pipeline.photo.preprocess import load_photo

    res = {"bench": "faces", "folders": [str(f) for f in folders], "limit": limit,
           "platform": platform.platform(), "cpu_count": os.cpu_count(), "results": {}}
    for folder in folders:
        files = list_photos(folder, limit)
        per = {}
        for name, fn in DETECTORS.items():
            found, secs, errs = 0, 0.0, []
            for p in files:
                rgb = load_photo(p)
                t0 = time.perf_counter()
                e = fn(rgb)
                secs += time.perf_counter() - t0
                if e is None:
                    continue
                found += 1
                iod = float(np.hypot(*(e[1] - e[0])))
                worst = 0.0
                for _, img, A in _variants(rgb):
                    v = fn(img)
                    if v is None:
                        worst = np.inf
                        break
                    Ainv = cv2.invertAffineTransform(A)
                    back = v @ Ainv[:, :2].T + Ainv[:, 2]
                    back = back[np.argsort(back[:, 0])]
                    worst = max(worst, float(np.abs(back - e).max()) / max(iod, 1e-6))
                errs.append(worst)
            errs = np.asarray(errs)
            fin = errs[np.isfinite(errs)]
            per[name] = {"photos": len(files), "found": found, "found_rate": found / max(len(files), 1),
                         "sec_per_photo": secs / max(len(files), 1),
                         "variants_all_found": int(len(fin)),
                         "eye_shift_iod_median": float(np.median(fin)) if len(fin) else None,
                         "eye_shift_iod_p90": float(np.percentile(fin, 90)) if len(fin) else None}
            print(folder, name, per[name], file=sys.stderr, flush=True)
        res["results"][str(folder)] = per
    return res


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--photos", action="append", required=True)
    p.add_argument("--limit", type=int, default=None)
    p.add_argument("--json", required=True)
    a = p.parse_args(argv)
    res = bench(a.photos, a.limit)
    out = pathlib.Path(a.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=1, allow_nan=False) + "\n")
    print(json.dumps(res["results"], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
