"""HairSegNet: a compact learned hair segmenter (photo -> per-pixel hair probability).

Replaces the GrabCut hair mask of ``pipeline/hairmask.py`` where weights are available.
Trained from scratch (no pretrained backbone) on Figaro1k + LFW Part Labels; see
``docs/hairseg.md`` for data, licence terms and measured numbers.

Architecture (a U-Net of depthwise-separable residual blocks):

1. Input ``(B, 3, S, S)`` RGB in ``[0, 1]``, normalised inside the net; ``S`` a multiple of 32.
2. Stem: 3x3 conv, stride 2 -> ``widths[0]`` channels at ``S/2``.
3. Encoder: four stages, each a stride-2 separable block then ``depth - 1`` separable
   residual blocks, to ``S/4 .. S/32`` with ``widths[1:]`` channels.
4. Context: at ``S/32`` two dilated separable blocks (dilation 2 and 4) plus a
   global-average-pool branch (the face/head layout matters for what is hair).
5. Decoder: bilinear x2 upsampling, concatenation with the encoder skip, a 1x1 fusion conv
   and a separable residual block, back to ``S/2``; then a 1x1 head and a bilinear x2
   upsample to ``S``: logits ``(B, 1, S, S)``.

A separable block is depthwise 3x3 conv -> BatchNorm -> ReLU -> pointwise 1x1 conv ->
BatchNorm (-> + input when the shape is kept) -> ReLU.

Public API: :class:`HairSegConfig`, :class:`HairSegNet`, :func:`segment_hair`,
:func:`load_hairseg`, :func:`export_hairseg`. Imports only torch, numpy, cv2 and
``nets.checkpoint`` (no Warp).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Optional, Tuple

import cv2
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from .checkpoint import atomic_torch_save, inference_state_dict, load_float_state, read_weights_file

__all__ = ["HairSegConfig", "HairSegNet", "segment_hair", "hair_mask", "load_hairseg", "export_hairseg",
           "letterbox", "PAD_VALUE", "MIN_PART"]

#: uint8 grey used for the letterbox padding (training pads with the same value)
PAD_VALUE = 128
#: connected hair parts smaller than this fraction of the photo's area are dropped (specks on
#: lips, collars, background); chosen on the held-out training photos (docs/hairseg.md)
MIN_PART = 0.005
_FORMAT = "hairseg-v1"

_MEAN = (0.485, 0.456, 0.406)
_STD = (0.229, 0.224, 0.225)


@dataclass(frozen=True)
class HairSegConfig:
    """Network shape. ``size``: the square network input in px (multiple of 32);
    ``widths``: channels at strides 2, 4, 8, 16, 32; ``depth``: separable blocks per
    encoder stage. """
    size: int = 320
    widths: Tuple[int, ...] = (32, 64, 128, 192, 256)
    depth: int = 2
    context: bool = True

    def __post_init__(self):
        if int(self.size) % 32 or int(self.size) < 32:
            raise ValueError(f"size must be a positive multiple of 32, got {self.size}")
        if len(tuple(self.widths)) != 5 or min(self.widths) < 1:
            raise ValueError(f"widths needs 5 positive channel counts, got {self.widths}")
        if int(self.depth) < 1:
            raise ValueError(f"depth must be >= 1, got {self.depth}")
        object.__setattr__(self, "widths", tuple(int(w) for w in self.widths))

    @classmethod
    def full(cls) -> "HairSegConfig":
        """320 px input, 0.76 M parameters (the CPU-trained files used it)."""
        return cls()

    @classmethod
    def wide(cls) -> "HairSegConfig":
        """The shipped model: wider deep stages (160, 256, 384 ch at strides 8-32), 320 px,
        1.51 M parameters."""
        return cls(widths=(32, 64, 160, 256, 384))

    @classmethod
    def preset(cls, name: str) -> "HairSegConfig":
        """``"full"``, ``"wide"`` or ``"tiny"``."""
        if name not in ("full", "wide", "tiny"):
            raise ValueError(f"unknown HairSegConfig preset {name!r} (full, wide, tiny)")
        return getattr(cls, name)()

    @classmethod
    def tiny(cls) -> "HairSegConfig":
        """For tests: 64 px input, a few thousand parameters."""
        return cls(size=64, widths=(8, 12, 16, 24, 32), depth=1, context=True)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["widths"] = list(self.widths)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "HairSegConfig":
        names = {f.name for f in fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown HairSegConfig keys: {sorted(unknown)}")
        kw = dict(d)
        if "widths" in kw:
            kw["widths"] = tuple(int(w) for w in kw["widths"])
        return cls(**kw)


class _SepBlock(nn.Module):
    """Depthwise 3x3 (stride, dilation) + BN + ReLU, pointwise 1x1 + BN, residual when
    the shape is kept, ReLU. ``(B, cin, H, W) -> (B, cout, H/stride, W/stride)``."""

    def __init__(self, cin: int, cout: int, stride: int = 1, dilation: int = 1):
        super().__init__()
        self.dw = nn.Conv2d(cin, cin, 3, stride, padding=dilation, dilation=dilation, groups=cin, bias=False)
        self.bn1 = nn.BatchNorm2d(cin)
        self.pw = nn.Conv2d(cin, cout, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.residual = stride == 1 and cin == cout

    def forward(self, x):
        y = self.bn2(self.pw(F.relu(self.bn1(self.dw(x)), inplace=True)))
        return F.relu(y + x if self.residual else y, inplace=True)


def _conv_bn_relu(cin, cout, k=1, stride=1):
    return nn.Sequential(nn.Conv2d(cin, cout, k, stride, padding=k // 2, bias=False),
                         nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class HairSegNet(nn.Module):
    """Hair segmentation U-Net. ``forward(x)``: ``x`` ``(B, 3, H, W)`` float RGB in
    ``[0, 1]`` (H, W multiples of 32; normally ``config.size``) -> hair logits
    ``(B, 1, H, W)`` (apply ``sigmoid`` for probabilities)."""

    def __init__(self, config: Optional[HairSegConfig] = None):
        super().__init__()
        self.config = config = config or HairSegConfig.wide()
        w = config.widths
        self.register_buffer("mean", torch.tensor(_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(_STD).view(1, 3, 1, 1), persistent=False)
        self.stem = _conv_bn_relu(3, w[0], 3, 2)
        self.enc = nn.ModuleList()
        for i in range(1, 5):
            blocks = [_SepBlock(w[i - 1], w[i], stride=2)]
            blocks += [_SepBlock(w[i], w[i]) for _ in range(config.depth - 1)]
            self.enc.append(nn.Sequential(*blocks))
        if config.context:
            self.ctx = nn.Sequential(_SepBlock(w[4], w[4], dilation=2), _SepBlock(w[4], w[4], dilation=4))
            self.gpool = _conv_bn_relu(w[4], w[4], 1)
            self.ctx_fuse = _conv_bn_relu(2 * w[4], w[4], 1)
        self.fuse = nn.ModuleList()
        self.dec = nn.ModuleList()
        for i in range(3, -1, -1):  # decode to strides 16, 8, 4, 2
            self.fuse.append(_conv_bn_relu(w[i + 1] + w[i], w[i], 1))
            self.dec.append(_SepBlock(w[i], w[i]))
        self.head = nn.Conv2d(w[0], 1, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() != 4 or x.shape[1] != 3:
            raise ValueError(f"expected (B, 3, H, W), got {tuple(x.shape)}")
        if x.shape[-1] % 32 or x.shape[-2] % 32:
            raise ValueError(f"H and W must be multiples of 32, got {tuple(x.shape[-2:])}")
        x = (x - self.mean) / self.std
        skips = [self.stem(x)]
        for stage in self.enc:
            skips.append(stage(skips[-1]))
        y = skips[-1]
        if self.config.context:
            y = self.ctx(y)
            g = self.gpool(F.adaptive_avg_pool2d(y, 1)).expand_as(y)
            y = self.ctx_fuse(torch.cat([y, g], 1))
        for i, (fuse, dec) in enumerate(zip(self.fuse, self.dec)):
            skip = skips[3 - i]
            y = F.interpolate(y, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            y = dec(fuse(torch.cat([y, skip], 1)))
        y = self.head(y)
        return F.interpolate(y, size=x.shape[-2:], mode="bilinear", align_corners=False)

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())


def letterbox(image: np.ndarray, size: int, pad_value: int = PAD_VALUE):
    """Scale ``image`` (H, W, C) so its longest side is ``size`` and centre it on a
    ``size x size`` canvas of ``pad_value``. Returns ``(canvas, (y0, x0, h, w))``: the
    scaled photo occupies ``canvas[y0:y0+h, x0:x0+w]``."""
    h0, w0 = image.shape[:2]
    s = size / max(h0, w0)
    h, w = max(1, min(size, round(h0 * s))), max(1, min(size, round(w0 * s)))
    interp = cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR
    scaled = cv2.resize(image, (w, h), interpolation=interp)
    if scaled.ndim == 2 and image.ndim == 3:
        scaled = scaled[..., None]
    canvas = np.full((size, size) + image.shape[2:], pad_value, dtype=image.dtype)
    y0, x0 = (size - h) // 2, (size - w) // 2
    canvas[y0:y0 + h, x0:x0 + w] = scaled
    return canvas, (y0, x0, h, w)


@torch.no_grad()
def segment_hair(model: HairSegNet, image_rgb: np.ndarray, device=None, flip: bool = False) -> np.ndarray:
    """Hair probability of a photo.

    Args:
        model: a :class:`HairSegNet` (switched to eval mode here).
        image_rgb: ``(H, W, 3)`` uint8 RGB photo, any size.
        device: torch device to run on (default: the model's).
        flip: also run the mirrored photo and average (about twice the time).
    Returns:
        ``(H, W)`` float32 hair probability in ``[0, 1]``, in the photo's own pixels (the
        photo is letterboxed to ``config.size`` for the net and the output mapped back)."""
    img = np.asarray(image_rgb)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"image_rgb must be (H, W, 3) uint8, got {img.shape} {img.dtype}")
    H, W = img.shape[:2]
    size = model.config.size
    canvas, (y0, x0, h, w) = letterbox(img, size)
    dev = torch.device(device) if device is not None else next(model.parameters()).device
    model.eval()
    x = torch.from_numpy(canvas).to(dev).permute(2, 0, 1)[None].float().div_(255.0)
    if flip:
        x = torch.cat([x, x.flip(-1)], 0)
    logits = model(x)
    prob = torch.sigmoid(logits.float())
    if flip:
        prob = 0.5 * (prob[:1] + prob[1:].flip(-1))
    crop = prob[0, 0, y0:y0 + h, x0:x0 + w].cpu().numpy()
    out = cv2.resize(crop, (W, H), interpolation=cv2.INTER_LINEAR)
    return np.clip(out, 0.0, 1.0).astype(np.float32)


def hair_mask(prob: np.ndarray, threshold: float = 0.5, min_part: float = MIN_PART) -> np.ndarray:
    """Binary hair mask of a probability map: ``prob >= threshold``, without the 8-connected
    parts smaller than ``min_part`` x the map's area (0 keeps every part).
    ``prob``: ``(H, W)`` float in [0, 1] -> ``(H, W)`` bool."""
    prob = np.asarray(prob)
    if prob.ndim != 2:
        raise ValueError(f"prob must be (H, W), got {prob.shape}")
    raw = prob >= threshold
    if min_part <= 0 or not raw.any():
        return raw
    _, lbl, stats, _ = cv2.connectedComponentsWithStats(raw.view(np.uint8), connectivity=8)
    big = np.nonzero(stats[1:, cv2.CC_STAT_AREA] >= float(min_part) * raw.size)[0] + 1
    return np.isin(lbl, big)


def export_hairseg(model: HairSegNet, path) -> Path:
    """Write ``{"format", "config", "state"}`` (state in float16) to ``path`` atomically
    (``nets.checkpoint.atomic_torch_save``); return the path."""
    from .checkpoint import unwrap

    net = unwrap(model)
    obj = {"format": _FORMAT, "config": net.config.to_dict(),
           "state": inference_state_dict(net, fp16=True)}
    return atomic_torch_save(obj, path)


def load_hairseg(path, device="cpu") -> HairSegNet:
    """Load exported weights (the shipped file is ``pipeline.paths.HAIRSEG_WEIGHTS``) with
    ``torch.load(..., weights_only=True)``; the model is float32, in eval mode, on
    ``device``. A missing file is a FileNotFoundError, a corrupt or foreign one a
    ValueError; both name the file."""
    path = Path(path)
    obj = read_weights_file(path, "hairseg")
    if obj.get("format") != _FORMAT or "config" not in obj or "state" not in obj:
        raise ValueError(f"{path} is not a hairseg weights file (format {obj.get('format')!r})")
    try:
        config = HairSegConfig.from_dict(obj["config"])
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{path}: bad hairseg config: {exc}") from exc
    model = HairSegNet(config)
    load_float_state(model, obj["state"], path)
    return model.to(device).eval()
