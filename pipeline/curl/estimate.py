"""How the hair curls, from the photo: curl period and radius per region of the hair mask.

Input: the 512 px Gabor orientation map of the aligned photo (``theta`` (N, N) in [0, pi),
``confidence`` (N, N), the hair ``mask`` (N, N) bool; the same frame as
``pipeline.photo.preprocess.HairInputs``, pixel size ``HairGrid.image_pixel_size(N)``).

Texture statistics (:func:`texture_features`): the hair is cut into overlapping square
patches (``PATCH_PX`` wide, at least :data:`MIN_PATCH_COVER` of the patch in the mask);
in each, the confidence-weighted double-angle field ``z = c exp(2i theta)`` is
autocorrelated (FFT, mask-normalised) and read along the patch's mean hair direction and
across it at the lags :data:`LAGS_PX`. A curl turns the orientation along the hair, so the
along-hair correlation falls within half a period; straight hair keeps it. The
confidence-weighted means over a region's patches, plus the median deviation of theta
from its 6 and 12 px smoothed field, are the region's features.

Model (:class:`CurlModel`, a JSON file ``pipeline/assets/curl_model.json`` fitted by
``scripts/fit_curl_model.py`` on photo-like renders of the generator's training seeds and
Figaro1k training photos), on the standardised features: a curl score ``p_curl`` (curly
vs straight, logistic; the photo curls only where a second logistic score on the texture
alone agrees on the whole mask, as photos' masks are unlike the renders'); a softmax over the four curl families
(curly, coily, long_curly, long_wavy) whose posterior weighs each family's mean log period
and log(radius / period), plus two ridge regressions of the within-family residuals
(renders only: the only data with a known period); the curl's ellipticity ``1 - P(wave
family)`` (a planar wave for long_wavy); and two logistic detectors ``p_braid`` /
``p_locks`` (braids renders and photos / dreadlocks photos vs the rest). Mask shape
features (:data:`SHAPE_NAMES`) are what tells long and short families apart. A region curls when
``p_curl >= threshold``; :attr:`CurlEstimate.kind` says braids / locks where a detector
says so.

Regions (:func:`estimate_curl`): the mask's rows split into :data:`N_REGIONS` bands of
equal height (top to bottom: loose waves above, tight curls at the ends), plus the whole
mask; a band with too few patches takes the whole mask's estimate.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Dict, List, Optional

import cv2
import numpy as np

PATCH_PX = 48
PATCH_STRIDE = 16
MIN_PATCH_COVER = 0.6
LAGS_PX = (2, 3, 4, 6, 8, 11, 16, 22)
N_REGIONS = 2
#: the style family whose curl is a planar wave (the generator's ``wave_*`` parameters)
WAVE_FAMILY = "long_wavy"
MIN_PATCHES = 6
#: mask shape in the aligned 512 frame (fractions of the frame): top and bottom row,
#: width, area, and the share of the hair below the frame's middle row (long hair)
SHAPE_NAMES = ("mask_top", "mask_bottom", "mask_width", "mask_area", "mask_below_mid")
FEATURE_NAMES = tuple([f"along_{d}" for d in LAGS_PX] + [f"across_{d}" for d in LAGS_PX]
                      + [f"lum_along_{d}" for d in LAGS_PX] + [f"lum_across_{d}" for d in LAGS_PX]
                      + ["dev6_deg", "dev12_deg", "conf_mean"] + list(SHAPE_NAMES))


class CurlEstimateError(ValueError):
    """The curl estimate cannot be made (bad maps, no model)."""


def _deviation(theta, conf, mask, sigma):
    c = (conf * mask).astype(np.float32)
    z = np.stack([np.cos(2 * theta), np.sin(2 * theta)], -1).astype(np.float32)
    w = cv2.GaussianBlur(c, (0, 0), sigma) + 1e-6
    zs = np.stack([cv2.GaussianBlur(z[..., k] * c, (0, 0), sigma) for k in range(2)], -1) / w[..., None]
    dev = 0.5 * np.arctan2(z[..., 1] * zs[..., 0] - z[..., 0] * zs[..., 1], (z * zs).sum(-1))
    return np.abs(dev)


def patch_grid(mask: np.ndarray):
    """Top-left corners (K, 2) (row, col) of the patches of ``mask`` that are at least
    :data:`MIN_PATCH_COVER` hair."""
    m = mask.astype(np.float32)
    N = m.shape[0]
    cover = cv2.boxFilter(m, -1, (PATCH_PX, PATCH_PX), normalize=True, anchor=(0, 0),
                          borderType=cv2.BORDER_CONSTANT)
    ys = np.arange(0, N - PATCH_PX + 1, PATCH_STRIDE)
    yy, xx = np.meshgrid(ys, ys, indexing="ij")
    ok = cover[yy, xx] >= MIN_PATCH_COVER
    return np.stack([yy[ok], xx[ok]], 1)


def highpass_luminance(lum, mask, sigma: float = 8.0) -> np.ndarray:
    """Luminance minus its mask-normalised Gaussian blur (``sigma`` px), zero off ``mask``."""
    m = mask.astype(np.float32)
    L = np.asarray(lum, np.float32) * m
    low = cv2.GaussianBlur(L, (0, 0), sigma) / np.maximum(cv2.GaussianBlur(m, (0, 0), sigma), 1e-3)
    return (L - low) * m


def patch_features(theta, conf, mask, corners, lum=None) -> np.ndarray:
    """(K, 4 len(LAGS_PX)) along/across correlations per patch of the double-angle field
    and of the high-passed luminance (zeros without ``lum``), and (K,) patch weights."""
    W = PATCH_PX
    c = (conf * mask).astype(np.float64)
    z = c * np.exp(2j * theta.astype(np.float64))
    K = len(corners)
    if K == 0:
        return np.zeros((0, 4 * len(LAGS_PX))), np.zeros(0)
    iy = corners[:, 0:1, None] + np.arange(W)[None, :, None]
    ix = corners[:, 1:2, None] + np.arange(W)[None, None, :]
    zp, cp = z[iy, ix], c[iy, ix]  # (K, W, W)
    F = np.fft.fft2(zp, s=(2 * W, 2 * W))
    Fc = np.fft.fft2(cp, s=(2 * W, 2 * W))
    R = np.fft.ifft2(np.abs(F) ** 2).real
    Nn = np.fft.ifft2(np.abs(Fc) ** 2).real
    Rn = R / np.maximum(Nn, 1e-9)
    Rn = Rn / np.maximum(Rn[:, :1, :1], 1e-9)
    th = 0.5 * np.angle(zp.sum(axis=(1, 2)))
    ux, uy = np.cos(th), -np.sin(th)  # along the hair, (col, row) with rows downward
    lags = np.asarray(LAGS_PX, np.float64)
    fields = [Rn]
    if lum is not None:
        hp = highpass_luminance(lum, mask).astype(np.float64)[iy, ix]
        m2 = mask.astype(np.float64)[iy, ix]
        Fl = np.fft.rfft2(hp, s=(2 * W, 2 * W))
        Fm = np.fft.rfft2(m2, s=(2 * W, 2 * W))
        Rl = np.fft.irfft2(np.abs(Fl) ** 2, s=(2 * W, 2 * W)) / np.maximum(
            np.fft.irfft2(np.abs(Fm) ** 2, s=(2 * W, 2 * W)), 1e-9)
        fields.append(Rl / np.maximum(Rl[:, :1, :1], 1e-12))
    out = []
    for R_ in fields:
        for vx, vy in ((ux, uy), (-uy, ux)):
            xx = np.round(lags[None] * vx[:, None]).astype(int) % (2 * W)
            yy = np.round(lags[None] * vy[:, None]).astype(int) % (2 * W)
            out.append(R_[np.arange(K)[:, None], yy, xx])
    if lum is None:
        out += [np.zeros((K, len(LAGS_PX)))] * 2
    return np.concatenate(out, 1), cp.sum(axis=(1, 2))


def shape_features(mask) -> np.ndarray:
    """(len(SHAPE_NAMES),) the whole mask's shape (:data:`SHAPE_NAMES`) in the aligned frame."""
    m = np.asarray(mask, bool)
    N = m.shape[0]
    rows, cols = np.nonzero(m.any(axis=1))[0], np.nonzero(m.any(axis=0))[0]
    if rows.size == 0:
        return np.zeros(len(SHAPE_NAMES))
    area = float(m.sum())
    return np.array([rows[0] / N, (rows[-1] + 1) / N, (cols[-1] + 1 - cols[0]) / N, area / N ** 2,
                     float(m[N // 2:].sum()) / area])


def texture_features(theta, conf, mask, rows: Optional[slice] = None, cache: Optional[dict] = None, lum=None):
    """Feature vector (len(FEATURE_NAMES),) of the patches whose centre row lies in
    ``rows`` (all when None), with the whole mask's shape -> ``(features, n_patches)``;
    ``cache`` reuses the per-patch work between calls on the same maps."""
    cache = {} if cache is None else cache
    if "corners" not in cache:
        cache["corners"] = patch_grid(mask)
        cache["pf"], cache["pw"] = patch_features(theta, conf, mask, cache["corners"], lum)
        cache["dev6"] = _deviation(theta, conf, mask, 6.0)
        cache["dev12"] = _deviation(theta, conf, mask, 12.0)
    corners, pf, pw = cache["corners"], cache["pf"], cache["pw"]
    centre = corners[:, 0] + PATCH_PX // 2 if len(corners) else np.zeros(0, int)
    sel = np.ones(len(corners), bool) if rows is None else (centre >= rows.start) & (centre < rows.stop)
    n = int(sel.sum())
    if n == 0:
        return np.full(len(FEATURE_NAMES), np.nan), 0
    w = pw[sel] / max(float(pw[sel].sum()), 1e-12)
    corr = (pf[sel] * w[:, None]).sum(0)
    m = mask.astype(bool) & (conf > 0.3)
    if rows is not None:
        rm = np.zeros_like(m)
        rm[rows] = True
        m &= rm
    if m.sum() < 20:
        m = mask.astype(bool)
    dev = [np.degrees(np.median(cache[k][m])) if m.any() else 0.0 for k in ("dev6", "dev12")]
    cm = float(np.mean(conf[m])) if m.any() else 0.0
    if "shape" not in cache:
        cache["shape"] = shape_features(mask)
    return np.concatenate([corr, dev, [cm], cache["shape"]]), n


@dataclass
class CurlModel:
    """Standardised-feature linear models (module docstring); JSON round trip."""

    mean: List[float]
    scale: List[float]
    logit_w: List[float]
    logit_b: float
    period_w: List[float]
    period_b: float
    ratio_w: List[float]
    ratio_b: float
    braid_w: Optional[List[float]] = None
    braid_b: float = 0.0
    locks_w: Optional[List[float]] = None
    locks_b: float = 0.0
    #: the curl family classifier (softmax, (F, K) weights and (K,) biases) and each
    #: family's mean log period / log(radius / period): the period is the posterior mean
    #: of the family means plus the within-family ridge (period_w / ratio_w)
    #: the curl score on the texture features alone (zero weights on the mask's shape):
    #: the photo curls only where this score of the whole mask says so too
    texture_logit_w: Optional[List[float]] = None
    texture_logit_b: float = 0.0
    family_names: Optional[List[str]] = None
    family_w: Optional[List[List[float]]] = None
    family_b: Optional[List[float]] = None
    family_log_period: Optional[List[float]] = None
    family_log_ratio: Optional[List[float]] = None
    threshold: float = 0.5
    period_range_m: List[float] = field(default_factory=lambda: [0.005, 0.15])
    ratio_range: List[float] = field(default_factory=lambda: [0.03, 0.6])
    features: List[str] = field(default_factory=lambda: list(FEATURE_NAMES))
    info: Dict = field(default_factory=dict)

    def _x(self, f):
        # a model fitted on a prefix of FEATURE_NAMES (an earlier model file) reads that prefix
        f = np.asarray(f, np.float64)[..., :len(self.mean)]
        return (f - np.asarray(self.mean)) / np.asarray(self.scale)

    def predict(self, f) -> Dict[str, float]:
        x = self._x(f)
        p = 1.0 / (1.0 + np.exp(-(x @ np.asarray(self.logit_w) + self.logit_b)))
        pt = 1.0
        if self.texture_logit_w is not None:
            pt = 1.0 / (1.0 + np.exp(-(x @ np.asarray(self.texture_logit_w) + self.texture_logit_b)))
        lp = x @ np.asarray(self.period_w) + self.period_b
        lr = x @ np.asarray(self.ratio_w) + self.ratio_b
        fam = {}
        if self.family_w is not None:
            a = x @ np.asarray(self.family_w) + np.asarray(self.family_b)
            q = np.exp(a - a.max())
            q /= q.sum()
            lp = lp + float(q @ np.asarray(self.family_log_period))
            lr = lr + float(q @ np.asarray(self.family_log_ratio))
            fam = {n: float(v) for n, v in zip(self.family_names, q)}
        per = float(np.clip(np.exp(lp), *self.period_range_m))
        ratio = float(np.clip(np.exp(lr), *self.ratio_range))
        out = {"p_curl": float(p), "p_curl_texture": float(pt), "period_m": per, "radius_m": per * ratio, "p_braid": 0.0, "p_locks": 0.0,
               "family": fam}
        for k in ("braid", "locks"):
            w = getattr(self, f"{k}_w")
            if w is not None:
                out[f"p_{k}"] = float(1.0 / (1.0 + np.exp(-(x @ np.asarray(w) + getattr(self, f"{k}_b")))))
        return out

    def save(self, path) -> None:
        Path(path).write_text(json.dumps(asdict(self), indent=1))

    @classmethod
    def load(cls, path) -> "CurlModel":
        p = Path(path)
        if not p.is_file():
            raise CurlEstimateError(f"curl model not found: {p} (fit one with scripts/fit_curl_model.py)")
        d = json.loads(p.read_text())
        names = tuple(d.get("features", ()))
        if not names or names != FEATURE_NAMES[:len(names)] or len(d.get("mean", ())) != len(names):
            raise CurlEstimateError(f"{p}: fitted on other features than this code computes; refit it")
        return cls(**d)


_MODEL: Dict[str, CurlModel] = {}


def default_model() -> CurlModel:
    from pipeline.paths import CURL_MODEL

    key = str(CURL_MODEL)
    if key not in _MODEL:
        _MODEL[key] = CurlModel.load(CURL_MODEL)
    return _MODEL[key]


@dataclass
class RegionCurl:
    """One region's estimate: image rows ``[row0, row1)`` of the 512 frame, whether it
    curls, period and radius (metres), the model's curl probability, patch count and the
    curl's ellipticity."""

    row0: int
    row1: int
    curly: bool
    period_m: float
    radius_m: float
    p_curl: float
    patches: int
    #: 1 a helix (curls), 0 a planar wave: 1 - the posterior of the wave family
    ellipticity: float = 1.0


@dataclass
class CurlEstimate:
    """The photo's curl: ``whole`` (the whole mask) and ``regions`` (top to bottom)."""

    whole: RegionCurl
    regions: List[RegionCurl]
    image_size: int
    p_braid: float = 0.0
    p_locks: float = 0.0

    @property
    def curly(self) -> bool:
        return any(r.curly for r in self.regions) or self.whole.curly

    @property
    def kind(self) -> str:
        """"locks", "braids", "curly" or "straight" (detector probabilities >= 0.5 first)."""
        if self.p_locks >= 0.5 and self.p_locks >= self.p_braid:
            return "locks"
        if self.p_braid >= 0.5:
            return "braids"
        return "curly" if self.curly else "straight"

    def region_of_rows(self, rows) -> np.ndarray:
        """Region index (K,) for image rows (K,) of the estimate's frame."""
        r = np.asarray(rows, np.float64)
        edges = np.array([g.row1 for g in self.regions[:-1]], np.float64)
        return np.searchsorted(edges, r, side="right")

    def to_dict(self) -> Dict:
        return {"kind": self.kind, "curly": bool(self.curly), "p_braid": float(self.p_braid),
                "p_locks": float(self.p_locks), "whole": asdict(self.whole),
                "regions": [asdict(r) for r in self.regions], "image_size": int(self.image_size)}


def estimate_curl(theta, confidence, mask, model: Optional[CurlModel] = None,
                  n_regions: int = N_REGIONS, luminance=None) -> CurlEstimate:
    """Curl period / radius of the hair in ``mask`` (rules in the module docstring);
    ``luminance`` (N, N) in [0, 1] the photo's luminance (``HairInputs.luminance_fine``)."""
    theta = np.asarray(theta, np.float32)
    conf = np.asarray(confidence, np.float32)
    mask = np.asarray(mask).astype(bool)
    if theta.ndim != 2 or theta.shape[0] != theta.shape[1] or conf.shape != theta.shape or mask.shape != theta.shape:
        raise CurlEstimateError(f"theta, confidence and mask must be one square (N, N) shape, got "
                                f"{theta.shape}, {conf.shape}, {mask.shape}")
    if not np.all(np.isfinite(theta)) or not np.all(np.isfinite(conf)):
        raise CurlEstimateError("theta / confidence contain NaN or inf")
    model = default_model() if model is None else model
    N = theta.shape[0]
    # the features were fitted at 512 px: resample other sizes (angles by nearest pixel)
    if N != 512:
        theta = cv2.resize(theta, (512, 512), interpolation=cv2.INTER_NEAREST)
        conf = cv2.resize(conf, (512, 512), interpolation=cv2.INTER_LINEAR)
        mask = cv2.resize(mask.astype(np.uint8), (512, 512), interpolation=cv2.INTER_NEAREST).astype(bool)
        if luminance is not None:
            luminance = cv2.resize(np.asarray(luminance, np.float32), (512, 512), interpolation=cv2.INTER_LINEAR)
    cache: dict = {}
    det = {}

    def region(rows, r0, r1, fallback=None):
        f, n = texture_features(theta, conf, mask, rows, cache, lum=luminance)
        if n < MIN_PATCHES and fallback is not None:
            return RegionCurl(r0, r1, fallback.curly, fallback.period_m, fallback.radius_m, fallback.p_curl, n,
                              fallback.ellipticity)
        if n == 0:
            return RegionCurl(r0, r1, False, 0.0, 0.0, 0.0, 0)
        pr = model.predict(f)
        if rows is None:
            det.update(p_braid=pr["p_braid"], p_locks=pr["p_locks"], p_texture=pr["p_curl_texture"])
        curly = pr["p_curl"] >= model.threshold
        ellip = 1.0 - pr["family"].get(WAVE_FAMILY, 0.0)
        return RegionCurl(r0, r1, bool(curly), pr["period_m"], pr["radius_m"], pr["p_curl"], n, float(ellip))

    rows = np.nonzero(mask.any(axis=1))[0]
    if rows.size == 0:
        z = RegionCurl(0, N, False, 0.0, 0.0, 0.0, 0)
        return CurlEstimate(z, [z], N)
    whole = region(None, 0, 512)
    lo, hi = int(rows[0]), int(rows[-1]) + 1
    edges = np.linspace(lo, hi, int(n_regions) + 1).round().astype(int)
    edges[0], edges[-1] = 0, 512
    regs = [region(slice(int(a), int(b)), int(a), int(b), whole) for a, b in zip(edges[:-1], edges[1:])]
    s = N / 512.0
    gate = det.get("p_texture", 1.0) >= model.threshold
    for g in [whole] + regs:
        g.row0, g.row1 = int(round(g.row0 * s)), int(round(g.row1 * s))
        g.curly = bool(g.curly and gate)
    return CurlEstimate(whole, regs, N, det.get("p_braid", 0.0), det.get("p_locks", 0.0))
