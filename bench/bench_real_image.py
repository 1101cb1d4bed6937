"""Real-image metric over perturbed copies of one portrait: a steadier yardstick than one run.

    python bench/bench_real_image.py --weights weights [--weights OTHER_DIR ...]
        [--image PHOTO] [--variants orig,flip,...] [--grower net|trace] [--strands 10000]
        [--device cpu|cuda] [--flip-average on|off|both] [--json FILE] [--markdown FILE]

The paper's real-image metric (``pipeline.metrics.image.image_orientation_l1``: projected strand
directions against the photo's 2-D orientation map, inside the hair mask; paper 0.1458) is
measured on a single photo, and on the shipped example portrait small changes to the photo
move it by more than the differences between weight files: in GPU run 6's comparison the
shipped weights scored 0.42 on the photo and 0.43-0.63 on its variants. This bench runs
the networks' pipeline (preprocess -> IRHairNet -> growth -> prune; not the photo fit nor the
curl, which would blur a comparison of weight files) on deterministic variants
of the photo (mirror, +-6 deg rotation, 0.85x / 1.1x zoom about the centre, gamma 0.7,
Gaussian blur sigma 1.5 px), once per variant for every ``--weights`` folder, and reports
the per-variant L1 and angle error, their mean, and how many variants each folder wins
against the first one. Preprocessing is shared by all weight folders (it does not depend
on the weights), so every folder sees the same inputs. ``--flip-average`` (default ``off``,
as ``pipeline.job.run``) sets IRHairNet's mirrored-photo averaging; ``both`` runs every folder
both ways (rows "... (flip-averaged)" and "... (one pass)").
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import sys
import time
from typing import Callable, Dict

ROOT = pathlib.Path(__file__).resolve().parents[1]
os.environ.setdefault("WARP_CACHE_PATH", str(ROOT / ".warp-cache"))
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import cv2  # noqa: E402
import numpy as np  # noqa: E402


def _affine(img: np.ndarray, angle_deg: float, scale: float) -> np.ndarray:
    """Rotate by ``angle_deg`` (counter-clockwise on screen) and scale about the image centre;
    borders are mirrored so no black wedge enters the hair mask."""
    h, w = img.shape[:2]
    m = cv2.getRotationMatrix2D(((w - 1) / 2.0, (h - 1) / 2.0), angle_deg, scale)
    return cv2.warpAffine(img, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)


def _gamma(img: np.ndarray, g: float) -> np.ndarray:
    return np.clip(np.rint(255.0 * (img.astype(np.float64) / 255.0) ** g), 0, 255).astype(np.uint8)


#: name -> (H,W,3) uint8 RGB -> (H,W,3) uint8 RGB. ``orig`` first: it is the single-photo number.
VARIANTS: Dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "orig": lambda im: im,
    "flip": lambda im: np.ascontiguousarray(im[:, ::-1]),
    "rot+6": lambda im: _affine(im, 6.0, 1.0),
    "rot-6": lambda im: _affine(im, -6.0, 1.0),
    "zoom0.85": lambda im: _affine(im, 0.0, 0.85),
    "zoom1.1": lambda im: _affine(im, 0.0, 1.1),
    "gamma0.7": lambda im: _gamma(im, 0.7),
    "blur1.5": lambda im: cv2.GaussianBlur(im, (0, 0), 1.5),
}


def make_variant(img: np.ndarray, name: str) -> np.ndarray:
    """One named variant of an (H,W,3) uint8 RGB photo."""
    if name not in VARIANTS:
        raise ValueError(f"unknown variant {name!r}; choose from {', '.join(VARIANTS)}")
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"expected an (H,W,3) uint8 RGB image, got {img.dtype} {img.shape}")
    return VARIANTS[name](img)


def read_rgb(path) -> np.ndarray:
    im = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if im is None:
        raise ValueError(f"cannot read image {path}")
    return cv2.cvtColor(im, cv2.COLOR_BGR2RGB)


FLIP_MODES = {"on": (True,), "off": (False,), "both": (True, False)}


def run_bench(weights, image=None, variants=None, grower: str = "net", n_strands: int = 10000,
              seed: int = 0, device=None, progress: bool = True, flip_average: str = "off") -> dict:
    """Real-image metrics of every weight folder (and flip-average mode) on every variant
    -> JSON-ready dict."""
    from kernels.grid import HairGrid
    from pipeline.job.run import EXAMPLE_IMAGE, _resolve_device, _weights_path, grow, make_report, predict
    from pipeline.photo.preprocess import preprocess

    weights = [str(w) for w in weights]
    if not weights:
        raise ValueError("give at least one weights folder")
    if len(set(weights)) != len(weights):
        raise ValueError(f"a weights folder is given twice: {weights}")
    names = list(VARIANTS) if variants is None else list(variants)
    for n in names:
        if n not in VARIANTS:
            raise ValueError(f"unknown variant {n!r}; choose from {', '.join(VARIANTS)}")
    if flip_average not in FLIP_MODES:
        raise ValueError(f"flip_average must be one of {', '.join(FLIP_MODES)}, got {flip_average!r}")
    modes = FLIP_MODES[flip_average]

    def key(w, f):
        return w if len(modes) == 1 else f"{w} ({'flip-averaged' if f else 'one pass'})"

    configs = [(key(w, f), w, f) for w in weights for f in modes]
    if grower not in ("net", "trace"):
        raise ValueError(f"grower must be 'net' or 'trace', got {grower!r}")
    for w in weights:  # a missing file is named before any photo is processed
        for name in ("irhairnet.pt",) + (("growingnet.pt",) if grower == "net" else ()):
            _weights_path(w, name)
    photo = pathlib.Path(image) if image is not None else EXAMPLE_IMAGE
    base = read_rgb(photo)
    dev = _resolve_device(device)
    grid = HairGrid(1)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(names) * len(configs), desc="real-image bench", dynamic_ncols=True)
    rows = {k: {} for k, _, _ in configs}
    for name in names:
        inputs = preprocess(make_variant(base, name))
        for k, w, f in configs:
            t0 = time.perf_counter()
            occ, ori = predict(inputs, grid, dev, w, flip_average=f)
            strands = grow(ori, occ, grid, grower=grower, n_strands=n_strands, seed=seed, device=dev,
                           weights=w)
            rep = make_report(strands, inputs, occ, grid, grower, dev, seed)
            rows[k][name] = {**rep["metrics"], "occupied_voxels": rep["occupied_voxels"],
                             "num_strands": rep["num_strands"], "face_found": rep["face_found"],
                             "seconds": time.perf_counter() - t0}
            if bar is not None:
                bar.update(1)
    if bar is not None:
        bar.close()
    ref = configs[0][0]
    summary = {}
    for w, _, _ in configs:
        l1 = np.array([rows[w][n]["orientation_l1"] for n in names])
        ang = np.array([rows[w][n]["angle_error_deg"] for n in names])
        ref_l1 = np.array([rows[ref][n]["orientation_l1"] for n in names])
        summary[w] = {"orientation_l1_mean": float(l1.mean()), "orientation_l1_median": float(np.median(l1)),
                      "angle_error_deg_mean": float(ang.mean()),
                      "variants_better_than_first": int((l1 < ref_l1).sum())}
    return {"image": str(photo), "variants": names, "grower": grower, "n_strands": int(n_strands),
            "seed": int(seed), "device": str(dev), "platform": platform.platform(),
            "flip_average": flip_average,
            "results": rows, "summary": summary}


def to_markdown(res: dict) -> str:
    names = res["variants"]
    lines = [f"Real-image orientation L1 ({res['grower']} grower, {res['n_strands']} strands, "
             f"device {res['device']}; `bench/bench_real_image.py`)", "",
             "| weights | " + " | ".join(names) + " | mean | angle mean (deg) | better than first |",
             "| --- | " + " | ".join("---" for _ in names) + " | --- | --- | --- |"]
    for w, per in res["results"].items():
        s = res["summary"][w]
        lines.append(f"| `{w}` | " + " | ".join(f"{per[n]['orientation_l1']:.3f}" for n in names)
                     + f" | {s['orientation_l1_mean']:.3f} | {s['angle_error_deg_mean']:.1f}"
                     + f" | {s['variants_better_than_first']} of {len(names)} |")
    return "\n".join(lines) + "\n"


def _write_text(path: pathlib.Path, text: str) -> None:
    from pipeline.io.atomic import atomic_write

    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path, "w") as f:
        f.write(text)


def main(argv=None) -> int:
    from pipeline.paths import WEIGHTS_DIR

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--weights", action="append", default=None,
                   help="weights folder (irhairnet.pt + growingnet.pt); repeat to compare; the first "
                        "is the reference (default: the shipped weights/)")
    p.add_argument("--image", default=None, help="portrait photo (default: the shipped example)")
    p.add_argument("--variants", default=None, help=f"comma-separated subset of {','.join(VARIANTS)}")
    p.add_argument("--grower", default="net", choices=["net", "trace"])
    p.add_argument("--strands", type=int, default=10000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default=None)
    p.add_argument("--flip-average", choices=tuple(FLIP_MODES), default="off",
                   help="IRHairNet averaged with the mirrored photo (on), not (off, as pipeline.job.run), or both")
    p.add_argument("--json", default=None)
    p.add_argument("--markdown", default=None)
    a = p.parse_args(argv)
    if a.strands < 1:
        p.error(f"--strands must be >= 1, got {a.strands}")
    weights = a.weights or [str(WEIGHTS_DIR)]
    variants = None if a.variants is None else [v.strip() for v in a.variants.split(",") if v.strip()]
    try:
        res = run_bench(weights, a.image, variants, a.grower, a.strands, a.seed, a.device,
                        flip_average=a.flip_average)
    except ValueError as e:  # pipeline.job.run.RunError is one too
        p.error(str(e))
    text = json.dumps(res, indent=1)
    if a.json:
        _write_text(pathlib.Path(a.json), text + "\n")
    if a.markdown:
        _write_text(pathlib.Path(a.markdown), to_markdown(res))
    print(to_markdown(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
