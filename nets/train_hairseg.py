"""HairSegNet training, evaluation and data packing.

Data: a folder tree of pairs ``NAME.jpg`` + ``NAME_hair.png`` (uint8 0/255, same size),
given as the root (``ROOT/*/SPLIT/``, e.g. ``../shared/data/hairseg``), a split folder
itself, or a packed ``.npz`` (:func:`pack_hairseg`: WebP/JPEG + PNG bytes in uint8 arrays, no
pickles; small enough to copy to a GPU box). :class:`HairSegData` reads all three.

Training (:func:`train_hairseg`):

1. Sample ``k`` of the run (``k = step * batch_size + j``) picks its image and its
   augmentation from a generator seeded by ``(seed, k)``, so a resumed run continues the
   exact sample stream. Images are drawn per source folder with probability
   ``n_group ** balance`` (0: every source equally often, 1: every image equally often).
2. Augmentation (:func:`augment_pair`): random scale (0.6-1.35 of the letterbox fit),
   rotation (+-25 deg), shift, horizontal flip, constant or reflected border; colour
   jitter (brightness, contrast, saturation, hue), hair recolouring inside the mask
   (blond / ginger / grey / dyed), grayscale, Gaussian blur or down-up sampling, noise,
   JPEG re-encoding (quality 25-90).
3. Loss (:func:`hairseg_loss`): BCE (+ soft Dice per image for ``loss="bce_dice"``).
4. AdamW, linear warm-up then cosine decay to ``0.02 * lr`` at ``steps`` (recomputed from
   the step, so a resumed run may change ``steps``); bfloat16 autocast on CUDA.
5. ``time_limit_s`` ends a run early (checkpoint + export still written); ``--resume``
   continues from ``OUT/checkpoints/latest.pt``. Every ``eval_every`` steps the held-out
   images (every ``val_every``-th image of the training data) are scored and the best
   model is exported to ``OUT/hairseg_best.pt``; ``OUT/hairseg.pt`` is the last.

Evaluation (:func:`evaluate_hairseg`): IoU, precision and recall of ``prob >= 0.5``
against ``mask >= 128`` in each photo's own pixels, averaged over images (and pooled
over all pixels).

Imports only torch, numpy, cv2 and ``nets.checkpoint`` / ``nets.hairseg`` (no Warp).
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from .checkpoint import atomic_file, load_checkpoint, save_checkpoint
from .hairseg import (
    MIN_PART,
    PAD_VALUE,
    HairSegConfig,
    HairSegNet,
    export_hairseg,
    hair_mask,
    letterbox,
    load_hairseg,
    segment_hair,
)

__all__ = ["HairSegData", "list_pairs", "pack_hairseg", "augment_pair", "hairseg_loss", "train_hairseg",
           "evaluate_hairseg", "LOG_COLUMNS"]

LOG_COLUMNS = ["step", "lr", "loss", "bce", "dice", "sec_per_step", "sec_data", "val_iou", "elapsed_s"]
_PACK_FORMAT = "hairseg-pack-v1"


# ----------------------------------------------------------------------------- data
def list_pairs(folder, split: str = "train") -> List[Tuple[Path, Path, str]]:
    """``(jpg, png, group)`` triples, sorted. ``folder`` is a split folder holding the
    pairs, or a root with ``ROOT/GROUP/SPLIT/`` (``GROUP`` is e.g. ``figaro1k``)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"hairseg data folder not found: {folder}")
    dirs = [folder] if any(folder.glob("*_hair.png")) else sorted(p for p in folder.glob(f"*/{split}") if p.is_dir())
    if not dirs and (folder / split).is_dir():
        dirs = [folder / split]
    out = []
    for d in dirs:
        group = d.parent.name if d != folder else folder.parent.name or folder.name
        for jpg in sorted(d.glob("*.jpg")):
            png = jpg.with_name(jpg.stem + "_hair.png")
            if png.is_file():
                out.append((jpg, png, group))
    if not out:
        raise ValueError(f"no NAME.jpg + NAME_hair.png pairs under {folder} (split {split!r})")
    return out


def _decode_rgb(buf: np.ndarray, what: str) -> np.ndarray:
    img = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"cannot decode image {what}")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _decode_mask(buf: np.ndarray, what: str) -> np.ndarray:
    m = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
    if m is None:
        raise ValueError(f"cannot decode mask {what}")
    return m


class HairSegData:
    """Photos + hair masks from a folder tree or a packed ``.npz``.

    ``data[i]`` -> ``(rgb (H, W, 3) uint8, mask (H, W) uint8 0..255)``; ``names[i]``,
    ``groups[i]`` (int index into ``group_names``). Encoded bytes are held in memory and
    decoded per access (cheap to fork into loader workers)."""

    def __init__(self, source, split: str = "train"):
        source = Path(source)
        self.source = source
        if source.is_file():
            with np.load(source, allow_pickle=False) as z:
                if "format" not in z or bytes(z["format"]).decode() != _PACK_FORMAT:
                    raise ValueError(f"{source} is not a packed hairseg file")
                self._jpg = z["jpeg"]
                self._jpg_off = z["jpeg_off"].astype(np.int64)
                self._png = z["mask"]
                self._png_off = z["mask_off"].astype(np.int64)
                self.names = bytes(z["names"]).decode().split("\n")
                self.group_names = bytes(z["group_names"]).decode().split("\n")
                self.groups = z["groups"].astype(np.int64)
            self._files = None
        else:
            pairs = list_pairs(source, split)
            self._files = [(j, p) for j, p, _ in pairs]
            self.names = [j.stem for j, _, _ in pairs]
            self.group_names = sorted({g for _, _, g in pairs})
            self.groups = np.array([self.group_names.index(g) for _, _, g in pairs], dtype=np.int64)

    def __len__(self) -> int:
        return len(self.names)

    def encoded(self, i: int) -> Tuple[np.ndarray, np.ndarray]:
        """The JPEG and PNG bytes of item ``i`` (uint8 arrays)."""
        if self._files is not None:
            j, p = self._files[i]
            return np.fromfile(j, dtype=np.uint8), np.fromfile(p, dtype=np.uint8)
        return (self._jpg[self._jpg_off[i]:self._jpg_off[i + 1]],
                self._png[self._png_off[i]:self._png_off[i + 1]])

    def __getitem__(self, i: int) -> Tuple[np.ndarray, np.ndarray]:
        jb, pb = self.encoded(int(i))
        img, mask = _decode_rgb(jb, self.names[i]), _decode_mask(pb, self.names[i])
        if img.shape[:2] != mask.shape:
            raise ValueError(f"{self.names[i]}: image {img.shape[:2]} and mask {mask.shape} differ in size")
        return img, mask


def pack_hairseg(data, out, *, split: str = "train", max_side: int = 320, quality: int = 75,
                 codec: str = "webp") -> dict:
    """Pack a folder tree's pairs into one ``.npz`` of uint8 arrays (no pickles): photos
    scaled to at most ``max_side`` px (INTER_AREA) and encoded as ``codec`` (``"webp"``:
    about 0.6x the bytes of ``"jpeg"`` at a like look) at ``quality``, masks scaled alike,
    thresholded at 128 and PNG-encoded. Written atomically. Returns ``{"n", "bytes", "path"}``."""
    if codec not in ("webp", "jpeg"):
        raise ValueError(f"codec must be 'webp' or 'jpeg', got {codec!r}")
    ext, flag = (".webp", cv2.IMWRITE_WEBP_QUALITY) if codec == "webp" else (".jpg", cv2.IMWRITE_JPEG_QUALITY)
    ds = HairSegData(data, split)
    jpgs, pngs = [], []
    for i in range(len(ds)):
        img, mask = ds[i]
        h, w = mask.shape
        s = max_side / max(h, w)
        if s < 1:
            size = (max(1, round(w * s)), max(1, round(h * s)))
            img = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
            mask = cv2.resize(mask, size, interpolation=cv2.INTER_AREA)
        mask = np.where(mask >= 128, 255, 0).astype(np.uint8)
        ok1, jb = cv2.imencode(ext, cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [flag, int(quality)])
        ok2, pb = cv2.imencode(".png", mask, [cv2.IMWRITE_PNG_COMPRESSION, 9])
        if not (ok1 and ok2):
            raise ValueError(f"cannot encode {ds.names[i]}")
        jpgs.append(jb.ravel())
        pngs.append(pb.ravel())
    off = lambda parts: np.concatenate([[0], np.cumsum([len(p) for p in parts])]).astype(np.int64)
    arrays = dict(
        format=np.frombuffer(_PACK_FORMAT.encode(), np.uint8),
        jpeg=np.concatenate(jpgs), jpeg_off=off(jpgs), mask=np.concatenate(pngs), mask_off=off(pngs),
        names=np.frombuffer("\n".join(ds.names).encode(), np.uint8),
        group_names=np.frombuffer("\n".join(ds.group_names).encode(), np.uint8),
        groups=ds.groups.astype(np.int64))
    out = Path(out)
    with atomic_file(out) as f:
        np.savez(f, **arrays)
    return {"n": len(ds), "bytes": out.stat().st_size, "path": str(out)}


# ----------------------------------------------------------------------------- augmentation
def _recolour_hair(img: np.ndarray, m: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Recolour the hair (soft mask ``m`` in [0, 1]) blond, ginger, grey or a dyed hue."""
    hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV_FULL).astype(np.float32) / 255.0
    h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    kind = rng.integers(4)
    if kind == 0:    # blond
        h2, s2, gamma = rng.uniform(0.08, 0.14), rng.uniform(0.25, 0.6), rng.uniform(0.3, 0.6)
    elif kind == 1:  # ginger / auburn
        h2, s2, gamma = rng.uniform(0.02, 0.08), rng.uniform(0.5, 0.9), rng.uniform(0.5, 0.9)
    elif kind == 2:  # grey / white
        h2, s2, gamma = rng.uniform(0, 1), rng.uniform(0.0, 0.1), rng.uniform(0.25, 0.6)
    else:            # dyed
        h2, s2, gamma = rng.uniform(0, 1), rng.uniform(0.4, 0.9), rng.uniform(0.5, 1.0)
    new = np.stack([np.full_like(h, h2), np.clip(s * 0.3 + s2, 0, 1), np.power(v, gamma)], -1)
    rgb = cv2.cvtColor((new * 255).astype(np.uint8), cv2.COLOR_HSV2RGB_FULL).astype(np.float32)
    a = cv2.GaussianBlur(m, (0, 0), 2.0)[..., None]
    return np.clip(img * (1 - a) + rgb * a, 0, 255).astype(np.uint8)


#: per-strength augmentation ranges and probabilities (``augment_pair``); "light" keeps the
#: photo near the letterbox fit (for a last fine-tuning phase on well-framed portraits)
AUGMENT = {
    "full": dict(scale=(0.6, 1.35), p_rot=0.7, rot=25.0, shift=0.2, p_recolour=0.25, p_colour=0.8,
                 sat=0.6, contrast=0.35, bright=0.35, p_grey=0.1, p_blur=0.2, p_down=0.1, p_noise=0.15,
                 p_jpeg=0.35),
    "light": dict(scale=(0.85, 1.15), p_rot=0.5, rot=8.0, shift=0.06, p_recolour=0.1, p_colour=0.5,
                  sat=0.3, contrast=0.15, bright=0.15, p_grey=0.03, p_blur=0.08, p_down=0.04, p_noise=0.05,
                  p_jpeg=0.2),
}


def augment_pair(img: np.ndarray, mask: np.ndarray, size: int, rng: np.random.Generator,
                 strength: str = "full") -> Tuple[np.ndarray, np.ndarray]:
    """One training sample: ``(img (H, W, 3) uint8, mask (H, W) uint8)`` ->
    ``(img (size, size, 3) uint8, target (size, size) float32 in [0, 1])``.
    ``strength``: ``"full"``, ``"light"`` (ranges in :data:`AUGMENT`) or ``"none"`` (the
    plain letterbox that :func:`segment_hair` uses)."""
    if strength == "none":
        a, _ = letterbox(img, size)
        b, _ = letterbox(mask, size, pad_value=0)
        return a, b.astype(np.float32) / 255.0
    if strength not in AUGMENT:
        raise ValueError(f"strength must be one of {sorted(AUGMENT) + ['none']}, got {strength!r}")
    A = AUGMENT[strength]
    h, w = mask.shape
    # geometry: rotate + scale about the photo centre, move it to the canvas centre + shift
    s = size / max(h, w) * math.exp(rng.uniform(math.log(A["scale"][0]), math.log(A["scale"][1])))
    ang = rng.uniform(-A["rot"], A["rot"]) if rng.random() < A["p_rot"] else 0.0
    M = cv2.getRotationMatrix2D((w / 2, h / 2), ang, s)
    M[:, 2] += np.array([size / 2 - w / 2, size / 2 - h / 2]) + rng.uniform(-A["shift"], A["shift"], 2) * size
    if rng.random() < 0.5:
        M = np.array([[-1.0, 0, size], [0, 1, 0]]) @ np.vstack([M, [0, 0, 1]])
    if rng.random() < 0.75:
        kw = dict(borderMode=cv2.BORDER_CONSTANT)
        pad_img, pad_mask = (PAD_VALUE,) * 3, 0
    else:
        kw = dict(borderMode=cv2.BORDER_REFLECT_101)
        pad_img, pad_mask = None, None
    img = cv2.warpAffine(img, M, (size, size), flags=cv2.INTER_LINEAR,
                         **kw, **({"borderValue": pad_img} if pad_img is not None else {}))
    m = cv2.warpAffine(mask, M, (size, size), flags=cv2.INTER_LINEAR,
                       **kw, **({"borderValue": pad_mask} if pad_mask is not None else {}))
    m = m.astype(np.float32) / 255.0
    # colour
    if rng.random() < A["p_recolour"] and m.max() > 0.5:
        img = _recolour_hair(img, m, rng)
    if rng.random() < A["p_colour"]:
        f = img.astype(np.float32)
        if rng.random() < 0.5:  # hue shift (hue is circular)
            hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV_FULL)
            hsv[..., 0] = (hsv[..., 0].astype(np.int32) + int(rng.integers(-25, 26))) % 256
            f = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB_FULL).astype(np.float32)
        grey = f.mean(-1, keepdims=True)
        f = grey + (f - grey) * rng.uniform(1 - A["sat"], 1 + A["sat"])                # saturation
        f = (f - f.mean()) * rng.uniform(1 - A["contrast"], 1 + A["contrast"]) + f.mean()  # contrast
        f = f * rng.uniform(1 - A["bright"], 1 + A["bright"]) + rng.uniform(-20, 20)    # brightness
        f = f * rng.uniform(0.9, 1.1, 3)                                                # white balance
        img = np.clip(f, 0, 255).astype(np.uint8)
    if rng.random() < A["p_grey"]:
        g = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
        img = np.repeat(g[..., None], 3, -1)
    r = rng.random()
    if r < A["p_blur"]:
        img = cv2.GaussianBlur(img, (0, 0), rng.uniform(0.4, 1.8))
    elif r < A["p_blur"] + A["p_down"]:
        k = rng.uniform(0.3, 0.7)
        small = cv2.resize(img, (max(8, int(size * k)),) * 2, interpolation=cv2.INTER_AREA)
        img = cv2.resize(small, (size, size), interpolation=cv2.INTER_LINEAR)
    if rng.random() < A["p_noise"]:
        img = np.clip(img + rng.normal(0, rng.uniform(2, 8), img.shape), 0, 255).astype(np.uint8)
    if rng.random() < A["p_jpeg"]:
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(25, 91))])
        img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    return np.ascontiguousarray(img), m


class _SampleStream(torch.utils.data.Dataset):
    """Item ``k`` = augmented sample ``k`` of the run (deterministic in ``(seed, k)``)."""

    def __init__(self, data: HairSegData, indices: Sequence[int], size: int, seed: int, balance: float,
                 strength: str):
        self.data, self.size, self.seed, self.strength = data, size, int(seed), strength
        self.indices = np.asarray(indices, dtype=np.int64)
        groups = data.groups[self.indices]
        counts = np.bincount(groups, minlength=len(data.group_names)).astype(np.float64)
        w = np.where(counts > 0, counts ** float(balance), 0.0)
        p_group = w / w.sum()
        self.p = p_group[groups] / counts[groups]  # per-index probability
        self.cdf = np.cumsum(self.p)
        self.cdf[-1] = 1.0

    def __len__(self):
        return 2 ** 62

    def __getitem__(self, k):
        rng = np.random.default_rng([self.seed, int(k)])
        i = int(self.indices[int(np.searchsorted(self.cdf, rng.random(), side="right"))])
        img, mask = self.data[i]
        a, m = augment_pair(img, mask, self.size, rng, self.strength)
        return torch.from_numpy(a).permute(2, 0, 1), torch.from_numpy(m)[None]


def _worker_init(_):
    cv2.setNumThreads(1)
    torch.set_num_threads(1)


def split_indices(n: int, val_every: int) -> Tuple[List[int], List[int]]:
    """``(train, val)``: every ``val_every``-th item (from item ``val_every - 1``) is held
    out; ``val_every <= 1`` holds out none."""
    if val_every <= 1:
        return list(range(n)), []
    val = list(range(val_every - 1, n, val_every))
    vs = set(val)
    return [i for i in range(n) if i not in vs], val


# ----------------------------------------------------------------------------- loss
def hairseg_loss(logits: torch.Tensor, target: torch.Tensor, loss: str = "bce_dice") -> Dict[str, torch.Tensor]:
    """``logits``, ``target`` ``(B, 1, H, W)`` (target in [0, 1]) -> ``{"loss", "bce",
    "dice"}``: BCE over pixels; soft Dice loss ``1 - 2|PT| / (|P| + |T|)`` per image,
    averaged; ``loss`` = ``"bce"`` or ``"bce_dice"`` (their sum)."""
    if logits.shape != target.shape:
        raise ValueError(f"logits {tuple(logits.shape)} and target {tuple(target.shape)} differ")
    logits, target = logits.float(), target.float()
    bce = F.binary_cross_entropy_with_logits(logits, target)
    p = torch.sigmoid(logits).flatten(1)
    t = target.flatten(1)
    dice = 1 - (2 * (p * t).sum(1) + 1) / (p.sum(1) + t.sum(1) + 1)
    dice = dice.mean()
    if loss == "bce":
        total = bce
    elif loss == "bce_dice":
        total = bce + dice
    else:
        raise ValueError(f"loss must be 'bce' or 'bce_dice', got {loss!r}")
    return {"loss": total, "bce": bce.detach(), "dice": dice.detach()}


# ----------------------------------------------------------------------------- evaluation
def _scores(pred: np.ndarray, gt: np.ndarray) -> Tuple[int, int, int]:
    tp = int(np.count_nonzero(pred & gt))
    return tp, int(np.count_nonzero(pred)), int(np.count_nonzero(gt))


def _ratio(a: int, b: int, empty: float) -> float:
    return a / b if b else empty


@torch.no_grad()
def evaluate_hairseg(model: HairSegNet, folder, *, split: str = "test", device=None, flip: bool = False,
                     indices: Optional[Sequence[int]] = None, threshold: float = 0.5,
                     min_part: float = MIN_PART) -> dict:
    """Score ``model`` on photos + masks (folder tree / split folder / ``.npz`` /
    :class:`HairSegData`), each in its own pixels: prediction ``hair_mask(segment_hair,
    threshold, min_part)``, truth ``mask >= 128``. Returns ``{"iou", "precision", "recall"}`` (means over images;
    an image with no truth and no prediction scores 1), ``"iou_pooled"``, ``"precision_pooled"``,
    ``"recall_pooled"`` (over all pixels), ``"n"``, ``"per_group"`` (the same means per
    source folder) and ``"sec_per_image"`` (mean ``segment_hair`` time)."""
    data = folder if isinstance(folder, HairSegData) else HairSegData(folder, split)
    idx = range(len(data)) if indices is None else indices
    rows, t_total = [], 0.0
    for i in idx:
        img, mask = data[i]
        t0 = time.perf_counter()
        prob = segment_hair(model, img, device=device, flip=flip)
        t_total += time.perf_counter() - t0
        tp, npred, ngt = _scores(hair_mask(prob, threshold, min_part), mask >= 128)
        rows.append((int(data.groups[i]), tp, npred, ngt))
    if not rows:
        raise ValueError("nothing to evaluate")

    def summary(rs):
        ious = [_ratio(tp, p + g - tp, 1.0) for _, tp, p, g in rs]
        prec = [_ratio(tp, p, 1.0 if g == 0 else 0.0) for _, tp, p, g in rs]
        rec = [_ratio(tp, g, 1.0 if p == 0 else 0.0) for _, tp, p, g in rs]
        TP, P, G = (sum(r[k] for r in rs) for k in (1, 2, 3))
        return {"n": len(rs), "iou": float(np.mean(ious)), "precision": float(np.mean(prec)),
                "recall": float(np.mean(rec)), "iou_pooled": _ratio(TP, P + G - TP, 1.0),
                "precision_pooled": _ratio(TP, P, 1.0), "recall_pooled": _ratio(TP, G, 1.0)}

    out = summary(rows)
    out["per_group"] = {data.group_names[g]: summary([r for r in rows if r[0] == g])
                        for g in sorted({r[0] for r in rows})}
    out["sec_per_image"] = t_total / len(rows)
    out["threshold"], out["min_part"], out["flip"] = float(threshold), float(min_part), bool(flip)
    return out


# ----------------------------------------------------------------------------- training
def _lr_at(step: int, steps: int, lr: float, warmup: int, progress: Optional[float] = None) -> float:
    """Warm-up over ``warmup`` steps, then cosine from ``lr`` to ``0.02 * lr`` over the
    remaining steps (or over ``progress`` in [0, 1] when given: the time schedule)."""
    if step < warmup:
        return lr * (step + 1) / warmup
    t = min(1.0, (step - warmup) / max(1, steps - warmup)) if progress is None else min(1.0, max(0.0, progress))
    return lr * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * t)))


def train_hairseg(data, out, *, steps: Optional[int] = None, time_limit_s: Optional[float] = None,
                  batch_size: int = 32, lr: float = 2e-3, weight_decay: float = 1e-4, device=None,
                  resume: bool = True, size: Optional[int] = None, config: Optional[HairSegConfig] = None,
                  log_every: int = 50, ckpt_every: int = 1000, eval_every: int = 1000, val_every: int = 20,
                  loss: str = "bce_dice", balance: float = 0.0, augment: str = "full", num_workers: int = 0,
                  seed: int = 0, split: str = "train", warmup: Optional[int] = None, amp: bool = True,
                  indices: Optional[Sequence[int]] = None, progress: bool = False,
                  schedule: str = "steps", init=None) -> dict:
    """Train a :class:`HairSegNet` until ``steps`` optimizer steps in total (resume
    continues to it) or ``time_limit_s`` seconds of this call, whichever comes first.

    Args:
        data: folder tree / split folder / packed ``.npz`` (:class:`HairSegData`).
        out: output folder: ``checkpoints/latest.pt``, ``log.csv``, ``hairseg.pt`` (last,
            fp16), ``hairseg_best.pt`` (best held-out IoU), ``val.json``.
        steps: total steps (default 20000; with only ``time_limit_s``, the schedule still
            assumes ``steps``).
        size: network input px (overrides ``config.size``); config: default ``wide()`` (the shipped preset).
        val_every: hold out every n-th image for validation (0: none); ``indices``: train
            on these items only (then nothing is held out).
        loss: ``"bce"`` or ``"bce_dice"``; balance: source weighting (see module doc);
        augment: ``"full"``, ``"light"`` or ``"none"`` (:func:`augment_pair`).
        schedule: ``"steps"`` (cosine over ``steps``, exact on resume) or ``"time"``
            (cosine over this call's ``time_limit_s``: for a single time-boxed run of
            unknown speed; not reproducible).
        init: exported weights (``hairseg.pt``) to start a fresh run from (fine-tuning);
            their config replaces ``config`` (``size`` still overrides); ignored on resume.
    Returns ``{"model", "step", "history", "weights", "best_val_iou", "stopped"}``."""
    steps = int(steps) if steps is not None else 20000
    if schedule not in ("steps", "time"):
        raise ValueError(f"schedule must be 'steps' or 'time', got {schedule!r}")
    if schedule == "time" and not time_limit_s:
        raise ValueError("schedule='time' needs time_limit_s")
    for name, v in (("steps", steps), ("batch_size", batch_size), ("log_every", log_every),
                    ("ckpt_every", ckpt_every), ("eval_every", eval_every)):
        if int(v) < 1:
            raise ValueError(f"{name} must be >= 1, got {v}")
    dev = torch.device(device if device is not None else ("cuda" if torch.cuda.is_available() else "cpu"))
    ds = data if isinstance(data, HairSegData) else HairSegData(data, split)
    if indices is not None:
        train_idx, val_idx = list(indices), []
    else:
        train_idx, val_idx = split_indices(len(ds), val_every)
    if not train_idx:
        raise ValueError("no training images")
    out = Path(out)
    ckpt_dir = out / "checkpoints"
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    latest = ckpt_dir / "latest.pt"
    ck = load_checkpoint(latest) if (resume and latest.is_file()) else None
    init_model = load_hairseg(init) if (init is not None and ck is None) else None
    config = init_model.config if init_model is not None else (config or HairSegConfig.wide())
    if size is not None:
        config = HairSegConfig.from_dict({**config.to_dict(), "size": int(size)})
    if ck is not None:
        ck_cfg = HairSegConfig.from_dict(ck["config"])
        if ck_cfg != config:
            raise ValueError(f"config {config} differs from the checkpoint's {ck_cfg} in {ckpt_dir}; "
                             "pass resume=False or a fresh out folder")
    torch.manual_seed(seed)
    model = HairSegNet(config).to(dev)
    if dev.type == "cuda":
        model = model.to(memory_format=torch.channels_last)
    decay, no_decay = [], []
    for n_, p in model.named_parameters():
        (no_decay if p.ndim <= 1 else decay).append(p)
    opt = torch.optim.AdamW([{"params": decay, "weight_decay": weight_decay},
                             {"params": no_decay, "weight_decay": 0.0}], lr=lr)
    step, best = 0, -1.0
    if init_model is not None:
        model.load_state_dict(init_model.state_dict())
    if ck is not None:
        model.load_state_dict(ck["model"])
        if "optimizer" in ck:
            opt.load_state_dict(ck["optimizer"])
        step = int(ck["step"])
        best = float(ck.get("extra", {}).get("best_val_iou", -1.0))
    warmup = int(warmup) if warmup is not None else min(500, max(1, steps // 10))
    use_amp = bool(amp) and dev.type == "cuda"

    log_path = out / "log.csv"
    new_log = step == 0 or not log_path.exists()
    log_file = open(log_path, "w" if new_log else "a", newline="")
    writer = csv.writer(log_file)
    if new_log:
        writer.writerow(LOG_COLUMNS)
    stream = _SampleStream(ds, train_idx, config.size, seed, balance, augment)
    sampler = range(step * batch_size, steps * batch_size)
    loader = torch.utils.data.DataLoader(
        stream, batch_size=batch_size, sampler=sampler, num_workers=num_workers,
        pin_memory=dev.type == "cuda", worker_init_fn=_worker_init if num_workers else None,
        prefetch_factor=4 if num_workers else None, persistent_workers=False)
    history: List[dict] = []
    t_start = time.perf_counter()
    t_warm = t_start if step >= warmup else None  # the time schedule starts after warm-up
    stopped = "steps"
    weights = out / "hairseg.pt"

    def checkpoint():
        save_checkpoint(latest, model, opt, step=step, config=config.to_dict(),
                        extra={"best_val_iou": best, "loss": loss}, also_latest=False)

    def validate():
        nonlocal best
        if not val_idx:
            return float("nan")
        r = evaluate_hairseg(model, ds, indices=val_idx, device=dev)
        model.train()
        if r["iou"] > best:
            best = r["iou"]
            export_hairseg(model, out / "hairseg_best.pt")
        with atomic_file(out / "val.json", "w") as f:
            json.dump({"step": step, "best_val_iou": best, **r}, f, indent=1)
        return r["iou"]

    model.train()
    try:
        t_ready = time.perf_counter()
        for x, y in loader:
            t0 = time.perf_counter()
            frac = (time.perf_counter() - t_warm) / max(1e-6, float(time_limit_s) - (t_warm - t_start)) \
                if schedule == "time" and step >= warmup else None
            cur = _lr_at(step, steps, lr, warmup, frac)
            for g in opt.param_groups:
                g["lr"] = cur
            x = x.to(dev, non_blocking=True).float().div_(255.0)
            y = y.to(dev, non_blocking=True)
            if dev.type == "cuda":
                x = x.contiguous(memory_format=torch.channels_last)
            with torch.autocast("cuda", dtype=torch.bfloat16, enabled=use_amp):
                logits = model(x)
            losses = hairseg_loss(logits, y, loss)
            opt.zero_grad(set_to_none=True)
            losses["loss"].backward()
            opt.step()
            step += 1
            if step == warmup:
                t_warm = time.perf_counter()
            val_iou = float("nan")
            if step % eval_every == 0:
                val_iou = validate()
            rec = {"step": step, "lr": cur, "loss": float(losses["loss"].detach()), "bce": float(losses["bce"]),
                   "dice": float(losses["dice"]), "sec_per_step": time.perf_counter() - t0,
                   "sec_data": t0 - t_ready, "val_iou": val_iou, "elapsed_s": time.perf_counter() - t_start}
            history.append(rec)
            if step % log_every == 0 or step == steps or not math.isnan(val_iou):
                writer.writerow([rec[k] for k in LOG_COLUMNS])
                log_file.flush()
                if progress:
                    print(" ".join(f"{k}={rec[k]:.4g}" for k in LOG_COLUMNS), flush=True)
            if step % ckpt_every == 0:
                checkpoint()
            if time_limit_s is not None and time.perf_counter() - t_start >= float(time_limit_s):
                stopped = "time"
                break
            t_ready = time.perf_counter()
        if step % eval_every != 0:
            validate()
        checkpoint()
        export_hairseg(model, weights)
        if not val_idx:
            export_hairseg(model, out / "hairseg_best.pt")
    finally:
        log_file.close()
    model.eval()
    return {"model": model, "step": step, "history": history, "weights": weights,
            "best_val_iou": best, "stopped": stopped}


# ----------------------------------------------------------------------------- timing + CLI
def time_segment_hair(model: HairSegNet, image_rgb: np.ndarray, repeats: int = 11, threads: Optional[int] = 2) -> dict:
    """Median / min wall time of :func:`segment_hair` on ``image_rgb`` (CPU, after one
    warm-up call) with ``torch.set_num_threads(threads)``."""
    if threads:
        torch.set_num_threads(int(threads))
    segment_hair(model, image_rgb)
    ts = []
    for _ in range(int(repeats)):
        t0 = time.perf_counter()
        segment_hair(model, image_rgb)
        ts.append(time.perf_counter() - t0)
    return {"median_s": float(np.median(ts)), "min_s": float(np.min(ts)), "repeats": int(repeats),
            "threads": torch.get_num_threads(), "image_hw": list(image_rgb.shape[:2])}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m nets.train_hairseg", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("train", help="train (resumable, time-boxed)")
    t.add_argument("--data", required=True, help="folder tree, split folder or packed .npz")
    t.add_argument("--out", required=True)
    t.add_argument("--steps", type=int, default=20000)
    t.add_argument("--time-limit-s", type=float, default=None)
    t.add_argument("--batch-size", type=int, default=32)
    t.add_argument("--lr", type=float, default=2e-3)
    t.add_argument("--size", type=int, default=None)
    t.add_argument("--config", choices=["full", "wide", "tiny"], default="wide")
    t.add_argument("--loss", choices=["bce", "bce_dice"], default="bce_dice")
    t.add_argument("--balance", type=float, default=0.0)
    t.add_argument("--augment", choices=["full", "light", "none"], default="full")
    t.add_argument("--val-every", type=int, default=20)
    t.add_argument("--eval-every", type=int, default=1000)
    t.add_argument("--log-every", type=int, default=50)
    t.add_argument("--ckpt-every", type=int, default=1000)
    t.add_argument("--workers", type=int, default=0)
    t.add_argument("--device", default=None)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--resume", action="store_true", help="continue from OUT/checkpoints/latest.pt")
    t.add_argument("--schedule", choices=["steps", "time"], default="steps")
    t.add_argument("--warmup", type=int, default=None, help="warm-up steps (default min(500, steps/10))")
    t.add_argument("--init", default=None, help="exported weights to fine-tune from (fresh runs only)")
    e = sub.add_parser("eval", help="IoU / precision / recall on a split")
    e.add_argument("--data", required=True)
    e.add_argument("--split", default="test")
    e.add_argument("--weights", required=True, help="exported hairseg weights (the shipped: weights/hairseg.pt)")
    e.add_argument("--device", default="cpu")
    e.add_argument("--threads", type=int, default=2)
    e.add_argument("--flip", action="store_true")
    e.add_argument("--min-part", type=float, default=MIN_PART,
                   help=f"drop hair parts below this fraction of the photo (default {MIN_PART}; 0 keeps all)")
    e.add_argument("--json", default=None, help="also write the result here")
    p = sub.add_parser("pack", help="pack a split into one .npz")
    p.add_argument("--data", required=True)
    p.add_argument("--split", default="train")
    p.add_argument("--out", required=True)
    p.add_argument("--max-side", type=int, default=320)
    p.add_argument("--quality", type=int, default=75)
    p.add_argument("--codec", choices=["webp", "jpeg"], default="webp")
    tm = sub.add_parser("time", help="CPU time of segment_hair on one photo")
    tm.add_argument("--weights", required=True, help="exported hairseg weights (the shipped: weights/hairseg.pt)")
    tm.add_argument("--image", default=None, help="photo (default: skimage astronaut at 512 px)")
    tm.add_argument("--threads", type=int, default=2)
    tm.add_argument("--repeats", type=int, default=11)
    a = ap.parse_args(argv)
    if a.cmd == "train":
        cfg = HairSegConfig.preset(a.config)
        r = train_hairseg(a.data, a.out, steps=a.steps, time_limit_s=a.time_limit_s, batch_size=a.batch_size,
                          lr=a.lr, device=a.device, resume=a.resume, size=a.size, config=cfg,
                          log_every=a.log_every, ckpt_every=a.ckpt_every, eval_every=a.eval_every,
                          val_every=a.val_every, loss=a.loss, balance=a.balance, augment=a.augment, num_workers=a.workers,
                          seed=a.seed, progress=True, schedule=a.schedule, warmup=a.warmup, init=a.init)
        print(json.dumps({"step": r["step"], "best_val_iou": r["best_val_iou"], "stopped": r["stopped"],
                          "weights": str(r["weights"])}))
    elif a.cmd == "eval":
        torch.set_num_threads(a.threads)
        r = evaluate_hairseg(load_hairseg(a.weights, a.device), a.data, split=a.split, device=a.device, flip=a.flip,
                             min_part=a.min_part)
        r["weights"] = str(a.weights)
        r["data"], r["split"] = str(a.data), a.split
        print(json.dumps(r, indent=1))
        if a.json:
            with atomic_file(a.json, "w") as f:
                json.dump(r, f, indent=1)
    elif a.cmd == "pack":
        print(json.dumps(pack_hairseg(a.data, a.out, split=a.split, max_side=a.max_side, quality=a.quality,
                                      codec=a.codec)))
    elif a.cmd == "time":
        if a.image:
            img = cv2.cvtColor(cv2.imread(a.image, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        else:
            from skimage import data as skdata

            img = skdata.astronaut()
        print(json.dumps(time_segment_hair(load_hairseg(a.weights), img, a.repeats, a.threads)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
