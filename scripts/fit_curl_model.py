"""Fit the photo curl model (``pipeline/assets/curl_model.json``) on photo-like renders.

    python scripts/fit_curl_model.py --cache DIR [--seeds 1001-1024] [--photos FIGARO_TRAIN --per-class 12]
        [--out pipeline/assets/curl_model.json]

For every training seed and style of :data:`CURLY` + :data:`STRAIGHT`: the generator's
hairstyle (10,000 strands), its photo-like render at 512 px
(:func:`pipeline.data.synth_render.photo_render`) and the Gabor map the job filters at
512 (:func:`pipeline.photo.orientation.orientation_map`, refinement radius 3 px), cached
as ``DIR/STYLE_SEED.npz``. Features (:func:`pipeline.curl.estimate.texture_features`) of
the whole mask and of each row band; targets: curly (the curl families) vs straight, the
family, the period (``curl_period``; ``wave_period`` for long_wavy) and ``radius /
period`` (mean helix radius ``curl_radius (1 + curl_growth / 2)``; ``wave_amplitude``).
Two logistic regressions (IRLS, L2; curl vs straight: on all features, on the texture
features alone, which must agree on the whole mask), a softmax
over the four curl families (L-BFGS, L2) with each family's mean log period and log
ratio, and two ridge regressions of the within-family residuals, on standardised
features. The braids renders of the same seeds are the braid detector's positives,
beside the braids photos.

``--photos``: Figaro1k *training* photos (``fig_NNNNN.jpg`` + ``_hair.png``; class
``(n - 1) // 150``: 0 straight, 1 wavy, 2 curly, 3 kinky, 4 braids, 5 dreadlocks),
``--per-class`` evenly spaced ones of classes 0-5, preprocessed with their ground-truth
mask (the job's 512 px Gabor map and luminance, cached as ``DIR/photo_NAME.npz``). They
join the curl classifier (straight 0; curly and kinky 1; wavy left out) and are the
braid and lock detectors' data (braids vs the rest, dreadlocks vs the rest).
The model file lists its seeds; ``bench/bench_curl.py`` refuses to score on them (it uses
9000+).
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from pipeline.curl.estimate import FEATURE_NAMES, N_REGIONS, SHAPE_NAMES, CurlModel, texture_features  # noqa: E402

CURLY = ("curly", "coily", "long_curly", "long_wavy")
STRAIGHT = ("long_straight", "bob", "shoulder")
#: the 512 px Gabor map of the job (pooled_orientation_map at 2x: refinement radius 1.5 * 2 px)
REFINE_SIGMA_512 = 3.0


def truth(prm: dict):
    """(curly, period m, radius m) of one hairstyle's parameters."""
    st = prm["style"]
    if st in ("curly", "coily", "long_curly"):
        return True, prm["curl_period"], prm["curl_radius"] * (1 + 0.5 * prm["curl_growth"])
    if st == "long_wavy":
        return True, prm["wave_period"], prm["wave_amplitude"]
    if st == "braids":
        return False, prm["braid_period"], prm["braid_width"]
    return False, 0.0, 0.0


def render(style: str, seed: int, cache: pathlib.Path, n_strands: int = 10000) -> dict:
    """The cached render of one hairstyle: theta, conf, mask (512), rgb, params (JSON)."""
    import dataclasses

    p = cache / f"{style}_{seed}.npz"
    if not p.exists():
        from kernels.grid import HairGrid
        from pipeline.data.synth import generate, sample_params
        from pipeline.data.synth_render import photo_render
        from pipeline.photo.orientation import orientation_map

        s = generate(style, seed, n_strands=n_strands)
        prm = sample_params(style, np.random.default_rng(seed))
        rgb, r = photo_render(s.points, s.offsets, HairGrid.default(), 512, seed=seed)
        m = r.mask.cpu().numpy()
        th, cf = orientation_map(rgb, m, refine_sigma=REFINE_SIGMA_512)
        cache.mkdir(parents=True, exist_ok=True)
        tmp = p.with_suffix(".tmp.npz")
        np.savez_compressed(tmp, rgb=rgb, mask=m, theta=th, conf=cf, params=json.dumps(dataclasses.asdict(prm)))
        tmp.replace(p)
    d = np.load(p)
    return {"theta": d["theta"], "conf": d["conf"], "mask": d["mask"].astype(bool), "rgb": d["rgb"],
            "params": json.loads(str(d["params"]))}


def photo_maps(path: pathlib.Path, cache: pathlib.Path) -> dict:
    """The cached 512 px maps of one photo preprocessed with its ground-truth mask."""
    p = cache / f"photo_{path.stem}.npz"
    if not p.exists():
        from pipeline.photo.preprocess import preprocess

        inp = preprocess(path, mask=path.with_name(path.stem + "_hair.png"))
        cache.mkdir(parents=True, exist_ok=True)
        tmp = p.with_suffix(".tmp.npz")
        np.savez_compressed(tmp, theta=inp.theta_fine, conf=inp.confidence_fine, mask=inp.mask_fine,
                            lum=inp.luminance_fine)
        tmp.replace(p)
    d = np.load(p)
    return {"theta": d["theta"], "conf": d["conf"], "mask": d["mask"].astype(bool), "lum": d["lum"]}


def figaro_photos(folder: pathlib.Path, per_class: int):
    """[(class, path)] of ``per_class`` evenly spaced photos of each class 0-5."""
    by = {}
    for p in sorted(folder.glob("fig_*.jpg")):
        c = (int(p.stem.split("_")[1]) - 1) // 150
        if c <= 5:
            by.setdefault(c, []).append(p)
    out = []
    for c, files in sorted(by.items()):
        idx = np.unique(np.round(np.linspace(0, len(files) - 1, min(per_class, len(files)))).astype(int))
        out += [(c, files[i]) for i in idx]
    return out


def region_rows(mask, n=N_REGIONS):
    rows = np.nonzero(mask.any(axis=1))[0]
    e = np.linspace(rows[0], rows[-1] + 1, n + 1).round().astype(int)
    return [slice(int(a), int(b)) for a, b in zip(e[:-1], e[1:])]


def sample_rows(d: dict):
    """Feature rows of one render: the whole mask and each row band with enough patches."""
    from pipeline.photo.preprocess import luminance_map

    cache: dict = {}
    out = []
    lum = d["lum"] if "lum" in d else luminance_map(d["rgb"], d["mask"])
    for rows in [None] + region_rows(d["mask"]):
        f, n = texture_features(d["theta"], d["conf"], d["mask"], rows, cache, lum=lum)
        if n >= 6:
            out.append(f)
    return out


def _logistic(X, y, lam=1.0, iters=50):
    w = np.zeros(X.shape[1] + 1)
    A = np.concatenate([X, np.ones((len(X), 1))], 1)
    reg = lam * np.eye(A.shape[1])
    reg[-1, -1] = 0.0
    for _ in range(iters):
        p = 1 / (1 + np.exp(-A @ w))
        g = A.T @ (p - y) + reg @ w
        H = (A * (p * (1 - p))[:, None]).T @ A + reg
        w -= np.linalg.solve(H, g)
    return w[:-1], float(w[-1])


def _ridge(X, y, lam=1.0):
    A = np.concatenate([X, np.ones((len(X), 1))], 1)
    reg = lam * np.eye(A.shape[1])
    reg[-1, -1] = 0.0
    w = np.linalg.solve(A.T @ A + reg, A.T @ y)
    return w[:-1], float(w[-1])


def _softmax_fit(X, k, K, lam=1.0):
    """Multinomial logistic regression (L2 ``lam`` on the weights) -> (F, K) weights, (K,) biases."""
    from scipy.optimize import minimize

    n, F = X.shape
    Y = np.eye(K)[k]

    def f(v):
        W, b = v[:F * K].reshape(F, K), v[F * K:]
        a = X @ W + b
        a = a - a.max(1, keepdims=True)
        lse = np.log(np.exp(a).sum(1, keepdims=True))
        P = np.exp(a - lse)
        loss = -(Y * (a - lse)).sum() + 0.5 * lam * (W ** 2).sum()
        G = P - Y
        return loss, np.concatenate([(X.T @ G + lam * W).ravel(), G.sum(0)])

    r = minimize(f, np.zeros(F * K + K), jac=True, method="L-BFGS-B", options={"maxiter": 2000})
    return r.x[:F * K].reshape(F, K), r.x[F * K:]


def fit(rows, lam_logit=1.0, lam_ridge=30.0, photo_rows=(), lam_family=1.0, extra_braids=()) -> CurlModel:
    """rows: [(features, curly, period, radius, family)] of renders (``family`` the style
    name); photo_rows: [(features, Figaro class)]; extra_braids: feature rows of braids
    renders (positives of the braid detector) -> CurlModel (module docstring)."""
    F = np.array([r[0] for r in rows])
    y = np.array([float(r[1]) for r in rows])
    P = np.array([r[0] for r in photo_rows]).reshape(-1, F.shape[1])
    pc = np.array([r[1] for r in photo_rows], np.int64)
    B = np.array(list(extra_braids)).reshape(-1, F.shape[1])
    allF = np.concatenate([F, P, B])
    mean, scale = allF.mean(0), allF.std(0) + 1e-9
    X = (F - mean) / scale
    XP = (P - mean) / scale
    use = np.isin(pc, (0, 2, 3))
    lw, lb = _logistic(np.concatenate([X, XP[use]]), np.concatenate([y, (pc[use] >= 2).astype(float)]), lam_logit)
    # the same score on the texture alone (photos' masks are unlike the renders'): the
    # photo curls only where this one agrees on the whole mask
    tex = len(FEATURE_NAMES) - len(SHAPE_NAMES)
    tw, tb = _logistic(np.concatenate([X, XP[use]])[:, :tex], np.concatenate([y, (pc[use] >= 2).astype(float)]),
                       lam_logit)
    tw = np.concatenate([tw, np.zeros(len(SHAPE_NAMES))])
    XB = (B - mean) / scale
    det = {}
    for name, cls in (("braid", 4), ("locks", 5)):
        if (pc == cls).any():
            extra = XB if name == "braid" else XB[:0]
            det[name] = _logistic(np.concatenate([X, XP, extra]),
                                  np.concatenate([np.zeros(len(X)), (pc == cls).astype(float), np.ones(len(extra))]),
                                  lam_logit)
    c = y > 0.5
    fams = [f for f in CURLY if any(r[4] == f for r in rows)]
    k = np.array([fams.index(r[4]) for r, on in zip(rows, c) if on])
    logP = np.log([r[2] for r, on in zip(rows, c) if on])
    logR = np.log([r[3] / r[2] for r, on in zip(rows, c) if on])
    fw, fb = _softmax_fit(X[c], k, len(fams), lam_family)
    mu_p = np.array([logP[k == j].mean() for j in range(len(fams))])
    mu_r = np.array([logR[k == j].mean() for j in range(len(fams))])
    # within-family residuals (targets centred on their family's mean), heavily regularised
    pw, pb = _ridge(X[c], logP - mu_p[k], lam_ridge)
    rw, rb = _ridge(X[c], logR - mu_r[k], lam_ridge)
    return CurlModel(mean=mean.tolist(), scale=scale.tolist(), logit_w=lw.tolist(), logit_b=lb,
                     period_w=pw.tolist(), period_b=pb, ratio_w=rw.tolist(), ratio_b=rb,
                     texture_logit_w=tw.tolist(), texture_logit_b=tb,
                     family_names=fams, family_w=fw.tolist(), family_b=fb.tolist(),
                     family_log_period=mu_p.tolist(), family_log_ratio=mu_r.tolist(),
                     braid_w=det["braid"][0].tolist() if "braid" in det else None,
                     braid_b=det["braid"][1] if "braid" in det else 0.0,
                     locks_w=det["locks"][0].tolist() if "locks" in det else None,
                     locks_b=det["locks"][1] if "locks" in det else 0.0)


def _seeds(text: str):
    a, _, b = text.partition("-")
    s = list(range(int(a), int(b) + 1)) if b else [int(x) for x in text.split(",")]
    if not s or any(x < 0 for x in s):
        raise argparse.ArgumentTypeError("seeds must be non-negative integers")
    return s


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cache", required=True, help="render cache folder")
    ap.add_argument("--seeds", type=_seeds, default=_seeds("1001-1024"))
    ap.add_argument("--out", default=str(ROOT / "pipeline" / "assets" / "curl_model.json"))
    ap.add_argument("--photos", default=None, help="Figaro1k training folder (optional)")
    ap.add_argument("--per-class", type=int, default=12, help="photos per Figaro class")
    a = ap.parse_args(argv)
    rows, braid_rows = [], []
    for seed in a.seeds:
        for style in CURLY + STRAIGHT + ("braids",):
            d = render(style, seed, pathlib.Path(a.cache))
            curly, per, rad = truth(d["params"])
            for f in sample_rows(d):
                if style == "braids":
                    braid_rows.append(f)
                else:
                    rows.append((f, curly, per, rad, style))
            print(f"{style} {seed}", flush=True)
    photo_rows = []
    if a.photos:
        if "test" in pathlib.Path(a.photos).name:
            raise SystemExit("--photos: use the training split (the benchmark scores the test split)")
        for c, p in figaro_photos(pathlib.Path(a.photos), a.per_class):
            d = photo_maps(p, pathlib.Path(a.cache))
            f, n = texture_features(d["theta"], d["conf"], d["mask"], None, {}, lum=d["lum"])
            if n >= 6:
                photo_rows.append((f, c))
            print(f"photo {p.name} class {c}", flush=True)
    m = fit(rows, photo_rows=photo_rows, extra_braids=braid_rows)
    # training fit, reported in the model file
    pred = [m.predict(r[0]) for r in rows]
    acc = np.mean([(p["p_curl"] >= m.threshold) == r[1] for p, r in zip(pred, rows)])
    err = [abs(p["period_m"] / r[2] - 1) for p, r in zip(pred, rows) if r[1]]
    m.info = {"seeds": a.seeds, "styles_curly": list(CURLY), "styles_straight": list(STRAIGHT), "rows": len(rows),
              "train_accuracy": float(acc), "train_period_rel_error_median": float(np.median(err)),
              "train_period_within_25pct": float(np.mean(np.array(err) <= 0.25)),
              "photos": len(photo_rows), "photo_classes": sorted({int(c) for _, c in photo_rows}),
              "braid_render_rows": len(braid_rows)}
    m.save(a.out)
    print(json.dumps(m.info, indent=1))


if __name__ == "__main__":
    main()
