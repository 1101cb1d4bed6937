"""IRHairNet: coarse VIFu U-Net + fine hourglass module + MLP decoders; dense prediction.

Input encoding (:func:`encode_inputs`, the ONE place it is defined; the pipeline and the
dataset both call it), all in the HairGrid image frame:

- channels 0-1: ``(cos 2theta, sin 2theta) * mask`` of the undirected 2D orientation
  (computed from direction vectors ``(u, v)`` as ``((u^2 - v^2), 2 u v) / (u^2 + v^2)``, so
  the sign of a direction does not matter; zero where the vector is zero or mask is 0);
- channel 2: bust depth ``(D - depth) / D`` where the bust is hit (``depth < D``), 0 where
  not (``D`` = HairGrid x1 depth 96, depth in vz voxel units): 1 at the grid front face;
- ``luminance`` (fine module): luminance in [0, 1] as given (already masked).

Query: a world point p is normalised with ``grid.world_to_normalized`` (HairGrid is the
single source of truth), the latent is sampled trilinearly with
``grid_sample(align_corners=False)``, and ``Z(p) = vz / D = (n_z + 1) / 2`` (equal to the
voxel-centre convention ``(iz + 0.5) / D`` used inside the U-Net). The fine module samples
the hourglass features bilinearly at the point's projected pixel ``(n_x, n_y)``.
Outputs: occupancy logits and world-frame unit orientation (directed root->tip).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, Optional, Tuple

import torch
import torch.nn as nn
import torch.nn.functional as F

from kernels.grid import HairGrid

from .checkpoint import atomic_torch_save, inference_state_dict, load_float_state, read_weights_file, unwrap
from .hourglass import StackedHourglass
from .vifu import CoarseUNet

__all__ = ["IRHairNetConfig", "IRHairNet", "encode_inputs", "encode_sample", "direction_from_theta",
           "predict_fields", "mirror_inputs", "mirror_fields", "column_mask_for", "export_weights",
           "load_irhairnet", "WEIGHTS_FORMAT"]

WEIGHTS_FORMAT = "hdhair-irhairnet-v1"


@dataclass
class IRHairNetConfig:
    """Architecture of IRHairNet. ``full()`` is the paper's; ``tiny()`` is for tests."""

    image_size: int = 256
    enc_channels: Tuple[int, ...] = (32, 64, 128, 256, 256)
    up_channels: Tuple[int, ...] = (256, 128, 64, 32)
    latent_channels: int = 64
    base_depth: int = 6
    # toVoxel theta hidden-width caps per level (coarse -> fine); None = (4in, 2in, in)
    theta_caps: Tuple[Optional[int], ...] = (None, 1024, 512, 256, 128)
    conv3d_levels: int = 3
    decoder_hidden: Tuple[int, ...] = (256, 128, 64)
    fine_hidden: Tuple[int, ...] = (512, 256, 128, 64)
    local_channels: int = 32
    fine_image_size: int = 512
    hg_channels: int = 64
    hg_stacks: int = 2
    hg_depth: int = 4
    vifu: bool = True
    fine: bool = True
    slope: float = 0.01

    @classmethod
    def full(cls, **kw) -> "IRHairNetConfig":
        return cls(**kw)

    @classmethod
    def tiny(cls, **kw) -> "IRHairNetConfig":
        # 4 levels instead of 5: 64 px input -> latent 24x32x32 (same world box)
        base = dict(image_size=64, enc_channels=(8, 16, 16, 16), up_channels=(16, 16, 8),
                    latent_channels=8, base_depth=3, theta_caps=(64, 64, 32, 32), conv3d_levels=2,
                    decoder_hidden=(32, 16, 16), fine_hidden=(32, 32, 16, 16), local_channels=8,
                    fine_image_size=64, hg_channels=16, hg_stacks=1, hg_depth=2)
        base.update(kw)
        return cls(**base)

    @classmethod
    def small(cls, **kw) -> "IRHairNetConfig":
        # CPU-trainable: 128 px input -> latent 48x64x64x32 (same world box), 256 px fine input
        base = dict(image_size=128, enc_channels=(16, 32, 64, 128, 128), up_channels=(128, 64, 32, 16),
                    latent_channels=32, base_depth=3, theta_caps=(None, 256, 128, 64, 32), conv3d_levels=3,
                    decoder_hidden=(128, 64, 32), fine_hidden=(128, 64, 32, 32), local_channels=16,
                    fine_image_size=256, hg_channels=32, hg_stacks=1, hg_depth=3)
        base.update(kw)
        return cls(**base)

    @classmethod
    def preset(cls, name: str, **kw) -> "IRHairNetConfig":
        if name not in ("full", "small", "tiny"):
            raise ValueError(f"unknown IRHairNet config preset {name!r} (use 'full', 'small' or 'tiny')")
        return getattr(cls, name)(**kw)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    @classmethod
    def from_dict(cls, d: dict) -> "IRHairNetConfig":
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown IRHairNet config keys: {sorted(unknown)}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


# ---------------------------------------------------------------------- input encoding
def direction_from_theta(theta) -> torch.Tensor:
    """Undirected angle map (..., H, W) in radians -> direction vectors (..., H, W, 2)."""
    theta = torch.as_tensor(theta, dtype=torch.float32)
    return torch.stack([torch.cos(theta), torch.sin(theta)], -1)


def encode_inputs(orientation_2ch, bust_depth, mask=None, luminance=None,
                  grid: Optional[HairGrid] = None) -> Dict[str, torch.Tensor]:
    """Encode 2D maps into network inputs (see the module docstring).

    Args:
        orientation_2ch: (H, W, 2) or (B, H, W, 2) 2D directions (u = world x, v = world y)
            in the image frame; directed or undirected.
        bust_depth: (H, W) or (B, H, W), vz voxel units at HairGrid x1, ``D`` where empty.
        mask: optional (H, W) / (B, H, W) hair mask; default: nonzero orientation.
        luminance: optional (S, S) / (B, S, S) luminance in [0, 1] for the fine module.
    Returns:
        ``{"coarse": (B, 3, H, W) float32}`` plus ``"luminance": (B, 1, S, S)`` if given.
    """
    o = torch.as_tensor(orientation_2ch).float()
    if o.dim() == 3:
        o = o.unsqueeze(0)
    if o.dim() != 4 or o.shape[-1] != 2:
        raise ValueError(f"orientation_2ch must be (H, W, 2) or (B, H, W, 2), got {tuple(o.shape)}")
    b, h, w, _ = o.shape
    dev = o.device

    def _map(x, name, shape):
        x = torch.as_tensor(x).to(dev).float()
        if x.dim() == 2:
            x = x.unsqueeze(0)
        if x.dim() != 3 or tuple(x.shape[1:]) != shape or x.shape[0] not in (1, b):
            raise ValueError(f"{name} must be {shape} or (B, *{shape}), got {tuple(x.shape)}")
        return x.expand(b, *shape)

    grid = grid or HairGrid.default()
    depth_full = float(HairGrid(1).D)
    bd = _map(bust_depth, "bust_depth", (h, w))
    if not torch.isfinite(bd).all():
        raise ValueError("bust_depth contains NaN or inf")
    u, v = o[..., 0], o[..., 1]
    r2 = u * u + v * v
    valid = r2 > 1e-12
    safe = torch.where(valid, r2, torch.ones_like(r2))
    c2 = torch.where(valid, (u * u - v * v) / safe, torch.zeros_like(r2))
    s2 = torch.where(valid, 2 * u * v / safe, torch.zeros_like(r2))
    m = valid.float() if mask is None else (_map(mask, "mask", (h, w)) > 0).float()
    hit = bd < depth_full
    bust = torch.where(hit, (depth_full - bd) / depth_full, torch.zeros_like(bd)).clamp(0, 1)
    out = {"coarse": torch.stack([c2 * m, s2 * m, bust], 1).contiguous()}
    if luminance is not None:
        lum = torch.as_tensor(luminance).to(dev).float()
        if lum.dim() == 2:
            lum = lum.unsqueeze(0)
        if lum.dim() != 3 or lum.shape[-1] != lum.shape[-2] or lum.shape[0] not in (1, b):
            raise ValueError(f"luminance must be (S, S) or (B, S, S), got {tuple(lum.shape)}")
        out["luminance"] = lum.expand(b, -1, -1).unsqueeze(1).contiguous()
    return out


def encode_sample(sample: dict, source: str = "gabor", fine: bool = True) -> Dict[str, torch.Tensor]:
    """Network inputs from a training sample dict (keys of docs/ARCHITECTURE.md), batched
    or not. ``source``: "gabor" (``gabor_theta_256``, what real photos give) or "dir2d"
    (``dir2d_256``, the directed projected tangents)."""
    if source == "gabor":
        theta = torch.as_tensor(sample["gabor_theta_256"]).float()
        ori = direction_from_theta(theta)
    elif source == "dir2d":
        ori = torch.as_tensor(sample["dir2d_256"]).float()
    else:
        raise ValueError(f"unknown orientation source {source!r} (use 'gabor' or 'dir2d')")
    lum = sample.get("luminance_512") if fine else None
    return encode_inputs(ori, sample["bust_depth_256"], mask=sample["mask_256"], luminance=lum)


# ---------------------------------------------------------------------- model
def _mlp(widths, slope) -> nn.ModuleList:
    return nn.ModuleList([nn.Linear(a, b) for a, b in zip(widths[:-1], widths[1:])])


def _run_mlp(layers, x, slope, keep_first=False):
    first = None
    for i, lin in enumerate(layers):
        x = lin(x)
        if i < len(layers) - 1:
            x = F.leaky_relu(x, slope)
            if i == 0:
                first = x
    return (x, first) if keep_first else x


class IRHairNet(nn.Module):
    """Coarse VIFu U-Net + optional fine hourglass module.

    ``encode(inputs) -> dict(latent (B, C, D, H, W), local (B, Cl, S/2, S/2) or absent)``;
    ``query(features, points (B, N, 3) world, grid) -> dict`` with ``occ_logit (B, N)``,
    ``orientation (B, N, 3)`` (the stage's final prediction) and ``coarse_occ_logit``,
    ``coarse_orientation``; ``forward(inputs, points) = query(encode(inputs), points)``.
    ``set_stage("coarse"|"fine")`` freezes the other part (coarse is frozen while fine
    trains); the fine outputs are used only in the fine stage.
    """

    def __init__(self, config: Optional[IRHairNetConfig] = None):
        super().__init__()
        c = self.config = config or IRHairNetConfig()
        self.coarse = CoarseUNet(3, c.image_size, c.enc_channels, c.up_channels, c.latent_channels,
                                 c.base_depth, c.theta_caps, c.conv3d_levels, c.vifu, c.slope)
        dec = (c.latent_channels + 1,) + tuple(c.decoder_hidden)
        self.dec_ori = _mlp(dec + (3,), c.slope)
        self.dec_occ = _mlp(dec + (1,), c.slope)
        if c.fine:
            self.hourglass = StackedHourglass(1, c.hg_channels, c.local_channels, c.hg_stacks, c.hg_depth, c.slope)
            fin = (c.decoder_hidden[0] + c.local_channels + 1,) + tuple(c.fine_hidden)
            self.fine_ori = _mlp(fin + (3,), c.slope)
            self.fine_occ = _mlp(fin + (1,), c.slope)
        self.stage = "coarse"
        #: occupancy probability above which a voxel is hair (calibrated on training samples)
        self.occupancy_threshold = 0.5
        self.set_stage("coarse")

    # -------------------------------------------------------------- stages
    def coarse_parameters(self):
        for m in (self.coarse, self.dec_ori, self.dec_occ):
            yield from m.parameters()

    def fine_parameters(self):
        if self.config.fine:
            for m in (self.hourglass, self.fine_ori, self.fine_occ):
                yield from m.parameters()

    def set_stage(self, stage: str) -> "IRHairNet":
        """"coarse": train coarse (fine frozen, unused); "fine": coarse frozen, fine trains."""
        if stage not in ("coarse", "fine"):
            raise ValueError(f"stage must be 'coarse' or 'fine', got {stage!r}")
        if stage == "fine" and not self.config.fine:
            raise ValueError("stage 'fine' needs a model built with fine=True")
        self.stage = stage
        for p in self.coarse_parameters():
            p.requires_grad_(stage == "coarse")
        for p in self.fine_parameters():
            p.requires_grad_(stage == "fine")
        return self

    def train(self, mode: bool = True):
        super().train(mode)
        if mode and self.stage == "fine":  # frozen coarse part stays in eval mode
            for m in (self.coarse, self.dec_ori, self.dec_occ):
                m.eval()
        return self

    @property
    def uses_fine(self) -> bool:
        return self.config.fine and self.stage == "fine"

    # -------------------------------------------------------------- forward
    def _resize(self, x, size):
        return x if x.shape[-1] == size else F.interpolate(x, size=(size, size), mode="bilinear",
                                                            align_corners=False, antialias=True)

    def encode(self, inputs: Dict[str, torch.Tensor], fine: Optional[bool] = None,
               lazy_latent: bool = False) -> Dict[str, torch.Tensor]:
        """Inputs from :func:`encode_inputs` (maps are resized to the config sizes).
        ``lazy_latent``: ``"lazy"`` (:class:`nets.vifu.LazyLatent`, evaluated per voxel)
        instead of the dense ``"latent"`` volume (inference; see :meth:`decode_voxels`)."""
        fine = self.uses_fine if fine is None else fine
        x = self._resize(inputs["coarse"], self.config.image_size)
        with torch.set_grad_enabled(torch.is_grad_enabled() and self.stage == "coarse"):
            feats = {"lazy": self.coarse.forward_lazy(x)} if lazy_latent else {"latent": self.coarse(x)}
        if fine:
            if not self.config.fine:
                raise ValueError("this model has no fine module (fine=False)")
            if "luminance" not in inputs:
                raise ValueError("the fine module needs inputs['luminance'] (pass luminance to encode_inputs)")
            feats["local"] = self.hourglass(self._resize(inputs["luminance"], self.config.fine_image_size))
        return feats

    def query(self, feats: Dict[str, torch.Tensor], points: torch.Tensor,
              grid: Optional[HairGrid] = None) -> Dict[str, torch.Tensor]:
        latent = feats["latent"]
        b = latent.shape[0]
        if points.dim() == 2:
            points = points.unsqueeze(0).expand(b, -1, -1)
        if points.dim() != 3 or points.shape[-1] != 3 or points.shape[0] != b:
            raise ValueError(f"points must be (B, N, 3) world with B={b}, got {tuple(points.shape)}")
        grid = grid or HairGrid.default()
        n = grid.world_to_normalized(points.to(latent.dtype))  # (B, N, 3)
        z = (n[..., 2:3] + 1.0) * 0.5  # vz / D
        slope = self.config.slope
        coarse_grad = torch.is_grad_enabled() and self.stage == "coarse"
        with torch.set_grad_enabled(coarse_grad):
            lat = F.grid_sample(latent, n.view(b, -1, 1, 1, 3), mode="bilinear", padding_mode="zeros",
                                align_corners=False).view(b, latent.shape[1], -1).transpose(1, 2)
            x = torch.cat([lat, z], -1)
            ori, h_ori = _run_mlp(self.dec_ori, x, slope, keep_first=True)
            occ, h_occ = _run_mlp(self.dec_occ, x, slope, keep_first=True)
        out = {"coarse_occ_logit": occ[..., 0], "coarse_orientation": _unit(ori)}
        if "local" in feats:
            loc = F.grid_sample(feats["local"], n[..., :2].reshape(b, -1, 1, 2), mode="bilinear",
                                padding_mode="border", align_corners=False)
            loc = loc.view(b, loc.shape[1], -1).transpose(1, 2)
            f_ori = _run_mlp(self.fine_ori, torch.cat([h_ori, loc, z], -1), slope)
            f_occ = _run_mlp(self.fine_occ, torch.cat([h_occ, loc, z], -1), slope)
            out["occ_logit"], out["orientation"] = f_occ[..., 0], _unit(f_ori)
        else:
            out["occ_logit"], out["orientation"] = out["coarse_occ_logit"], out["coarse_orientation"]
        return out

    def forward(self, inputs: Dict[str, torch.Tensor], points: torch.Tensor,
                grid: Optional[HairGrid] = None) -> Dict[str, torch.Tensor]:
        return self.query(self.encode(inputs), points, grid)

    def decode_voxels(self, feats: Dict[str, torch.Tensor], idx: torch.Tensor, grid: HairGrid,
                      occupancy: bool = True, orientation: bool = True) -> Dict[str, torch.Tensor]:
        """The final prediction of :meth:`query` at voxel centres ``idx`` (N, 3) int64
        ``(iz, iy, ix)`` of ``grid``, batch item 0, computing only what is asked:
        ``occ_logit (N,)`` and/or ``orientation (N, 3)``. With ``feats["lazy"]`` (the grid
        must be the latent's, HairGrid x1) the latent is evaluated at those voxels only."""
        iz, iy, ix = idx[:, 0], idx[:, 1], idx[:, 2]
        v = torch.stack([ix, iy, iz], -1).float() + 0.5
        n = grid.world_to_normalized(grid.voxel_to_world(v))  # as query(): the same float path
        z = (n[:, 2:3] + 1.0) * 0.5
        if "lazy" in feats:
            lazy = feats["lazy"]
            if tuple(lazy.shape) != tuple(grid.shape):
                raise ValueError(f"a lazy latent of shape {lazy.shape} serves only a grid of that shape, not {grid}")
            lat = lazy.at(idx)
        else:
            latent = feats["latent"]
            lat = F.grid_sample(latent[:1], n.view(1, -1, 1, 1, 3), mode="bilinear", padding_mode="zeros",
                                align_corners=False).view(latent.shape[1], -1).t()
        x = torch.cat([lat, z], -1)
        loc = None
        if "local" in feats:
            loc = F.grid_sample(feats["local"][:1], n[:, :2].view(1, -1, 1, 2), mode="bilinear",
                                padding_mode="border", align_corners=False)
            loc = loc.view(loc.shape[1], -1).t()
        slope, out = self.config.slope, {}
        for key, want, dec, fin in (("occ_logit", occupancy, self.dec_occ, "fine_occ"),
                                    ("orientation", orientation, self.dec_ori, "fine_ori")):
            if not want:
                continue
            y, h1 = _run_mlp(dec, x, slope, keep_first=True)
            if loc is not None:
                y = _run_mlp(getattr(self, fin), torch.cat([h1, loc, z], -1), slope)
            out[key] = y[:, 0] if key == "occ_logit" else _unit(y)
        return out


def _unit(v: torch.Tensor) -> torch.Tensor:
    return v / v.norm(dim=-1, keepdim=True).clamp_min(1e-8)


# ---------------------------------------------------------------------- dense prediction
#: query points per :func:`predict_fields` chunk on CUDA / on CPU
CHUNK_CUDA = 262144
CHUNK_CPU = 16384

@torch.no_grad()
def column_mask_for(mask_2d, grid: HairGrid, dilate_voxels: int = 2, occluder_depth=None) -> torch.Tensor:
    """(H, W) bool voxel columns of ``grid`` whose pixel footprint touches the 2-D hair
    ``mask_2d`` (S, S) of the grid image frame, dilated by ``dilate_voxels`` columns.

    ``occluder_depth`` (S', S'): the bust depth map (vz, ``>= grid.D`` where empty). Hair
    behind the head, neck or shoulders is hidden from the front and so missing from the
    mask; the columns the bust covers are added (on held-out samples the mask alone
    dropped ~14 % of the hair voxels)."""
    m = torch.as_tensor(mask_2d).float()
    if m.dim() != 2 or m.shape[0] != m.shape[1]:
        raise ValueError(f"mask_2d must be a square (S, S) map, got {tuple(m.shape)}")
    c = F.adaptive_max_pool2d(m[None, None], (grid.H, grid.W))
    if dilate_voxels > 0:
        k = 2 * int(dilate_voxels) + 1
        c = F.max_pool2d(c, k, stride=1, padding=int(dilate_voxels))
    cols = c[0, 0] > 0
    if occluder_depth is not None:
        d = torch.as_tensor(occluder_depth).float().to(cols.device)
        if d.dim() != 2 or d.shape[0] != d.shape[1]:
            raise ValueError(f"occluder_depth must be a square (S, S) map, got {tuple(d.shape)}")
        covered = (d < grid.at_scale(1).D).float()  # depth maps are in x1 voxel units
        cols = cols | (F.adaptive_max_pool2d(covered[None, None], (grid.H, grid.W))[0, 0] > 0)
    return cols


def mirror_inputs(inputs: Dict[str, torch.Tensor]) -> Dict[str, torch.Tensor]:
    """Encoded inputs (:func:`encode_inputs`) of the left-right mirrored photo.

    The image frame's column ``i`` becomes ``S - 1 - i`` (mirror about the grid's mid-plane
    ``x = grid centre``, which is the bust's: training flips strands about it). A mirror
    turns a direction ``(u, v)`` into ``(-u, v)``, so ``sin 2theta`` (channel 1) changes sign
    and ``cos 2theta`` and the bust depth keep theirs. The luminance is mirrored as it is
    (the renders' light is not: the model sees it from the other side). Its own inverse."""
    out = {}
    for k, v in inputs.items():
        if k == "coarse":
            m = v.flip(-1).clone()
            m[:, 1] = -m[:, 1]
            out[k] = m
        elif k == "luminance":
            out[k] = v.flip(-1).contiguous()
        else:
            raise ValueError(f"mirror_inputs: unknown input {k!r} (expected 'coarse', 'luminance')")
    return out


def mirror_fields(occ: torch.Tensor, ori: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
    """Fields (D, H, W) and (D, H, W, 3) mirrored about the grid's mid-plane in x: voxel
    column ``ix`` becomes ``W - 1 - ix`` and the x component of every vector changes sign."""
    o = ori.flip(2).clone()
    o[..., 0] = -o[..., 0]
    return occ.flip(2).contiguous(), o.contiguous()


@torch.no_grad()
def _query_voxels(model: IRHairNet, ins: Dict[str, torch.Tensor], grid: HairGrid, chunk: int, dev,
                  fine: bool, sel: Optional[torch.Tensor]) -> Tuple[torch.Tensor, torch.Tensor]:
    """Occupancy probability (D, H, W) and raw unit orientation (D, H, W, 3) at the voxel
    centres selected by ``sel`` (D, H, W) bool (all when None); zero elsewhere."""
    feats = model.encode(ins, fine=fine)
    d, h, w = grid.shape
    total = d * h * w
    occ = torch.zeros(total, dtype=torch.float32, device=dev)
    ori = torch.zeros(total, 3, dtype=torch.float32, device=dev)
    all_idx = None if sel is None else torch.nonzero(sel.reshape(-1))[:, 0]
    n_query = total if all_idx is None else all_idx.numel()
    for s in range(0, n_query, chunk):
        idx = torch.arange(s, min(s + chunk, n_query), device=dev)
        if all_idx is not None:
            idx = all_idx[idx]
        iz, rem = idx // (h * w), idx % (h * w)
        iy, ix = rem // w, rem % w
        v = torch.stack([ix, iy, iz], -1).float() + 0.5
        p = grid.voxel_to_world(v).unsqueeze(0)
        out = model.query(feats, p, grid)
        occ[idx] = torch.sigmoid(out["occ_logit"][0].float())
        ori[idx] = out["orientation"][0].float()
    return occ.view(d, h, w), ori.view(d, h, w, 3)


#: Occupancy pruning of :func:`predict_fields` (``method="pruned"``): blocks of
#: ``PRUNE_STRIDE^3`` voxels are probed at one voxel each; the voxels within
#: ``PRUNE_RADIUS`` blocks of a probe whose probability is >= ``PRUNE_BAND_THRESHOLD`` are
#: decoded at full resolution, the rest of the hull is empty (:mod:`kernels.query_prune`).
PRUNE_STRIDE = 3
PRUNE_RADIUS = 1
PRUNE_BAND_THRESHOLD = 0.05


def _chunked(fn, idx: torch.Tensor, chunk: int, width: int, dev) -> torch.Tensor:
    """``fn(idx[a:b])`` over chunks of ``chunk`` rows, concatenated into (N, width) / (N,)."""
    out = torch.empty((idx.shape[0], width) if width > 1 else (idx.shape[0],), dtype=torch.float32, device=dev)
    for s in range(0, idx.shape[0], chunk):
        out[s:s + chunk] = fn(idx[s:s + chunk]).float()
    return out


def _query_pruned(model: IRHairNet, passes, grid: HairGrid, chunk: int, dev, fine: bool,
                  sel: Optional[torch.Tensor], threshold: float, mask_orientation: bool):
    """:func:`predict_fields` with occupancy pruning: ``passes`` are the encoded inputs of
    the plain photo and (flip averaging) of the mirrored one, whose voxel ``ix`` is read
    at ``W - 1 - ix`` and whose orientation x component changes sign (:func:`mirror_fields`).
    Returns the averaged occupancy probability (D, H, W) (zero outside the band) and the
    orientation (D, H, W, 3), combined as the dense path does."""
    from kernels.query_prune import active_blocks, block_samples, blocks_shape, refine_band

    d, h, w = grid.shape
    lazy = grid.scale == 1 and model.coarse.supports_lazy and tuple(model.coarse.latent_shape) == (d, h, w)
    feats = [model.encode(ins, fine=fine, lazy_latent=lazy) for ins in passes]

    def flip(idx, k):
        if k == 0:
            return idx
        return torch.stack([idx[:, 0], idx[:, 1], w - 1 - idx[:, 2]], -1)

    def occ_at(idx):
        p = [_chunked(lambda q: torch.sigmoid(model.decode_voxels(f, flip(q, k), grid, orientation=False)["occ_logit"]),
                      idx, chunk, 1, dev) for k, f in enumerate(feats)]
        return p[0] if len(p) == 1 else 0.5 * (p[0] + p[1])

    hull = (sel.to(torch.uint8).contiguous() if sel is not None
            else torch.ones((d, h, w), dtype=torch.uint8, device=dev))
    blocks = active_blocks(hull, PRUNE_STRIDE)
    probe = block_samples(blocks, PRUNE_STRIDE, (d, h, w))
    block_prob = torch.zeros(blocks_shape((d, h, w), PRUNE_STRIDE), dtype=torch.float32, device=dev)
    probe_prob = occ_at(probe)
    block_prob[blocks != 0] = probe_prob
    band = refine_band(block_prob, hull, PRUNE_STRIDE, PRUNE_BAND_THRESHOLD, PRUNE_RADIUS)
    idx = torch.nonzero(band)
    occ = torch.full((d, h, w), -1.0, dtype=torch.float32, device=dev)
    occ[probe[:, 0], probe[:, 1], probe[:, 2]] = probe_prob  # band voxels that were probes: decoded already
    occ_v = occ[idx[:, 0], idx[:, 1], idx[:, 2]]
    todo = torch.nonzero(occ_v < 0)[:, 0]
    occ_v[todo] = occ_at(idx[todo])
    occ.zero_()
    ori = torch.zeros((d, h, w, 3), dtype=torch.float32, device=dev)
    occ[idx[:, 0], idx[:, 1], idx[:, 2]] = occ_v
    if mask_orientation:
        idx = idx[occ_v >= threshold]
    o = []
    for k, f in enumerate(feats):
        ok = _chunked(lambda q: model.decode_voxels(f, flip(q, k), grid, occupancy=False)["orientation"],
                      idx, chunk, 3, dev)
        if k == 1:
            ok[:, 0] = -ok[:, 0]
        o.append(ok)
    if len(o) == 2:
        both = o[0] + o[1]
        n = both.norm(dim=-1, keepdim=True)
        o[0] = torch.where(n > 1e-6, both / n.clamp_min(1e-6), o[0])
    ori[idx[:, 0], idx[:, 1], idx[:, 2]] = o[0]
    return occ, ori


@torch.no_grad()
def predict_fields(model: IRHairNet, inputs: Dict[str, torch.Tensor], grid: HairGrid, chunk: Optional[int] = None,
                   device=None, fine: Optional[bool] = None, mask_orientation: bool = True,
                   threshold: Optional[float] = None, column_mask=None,
                   voxel_mask=None, flip_average: bool = False,
                   method: str = "dense") -> Tuple[torch.Tensor, torch.Tensor]:
    """Fields at the voxel centres of ``grid`` (any HairGrid scale: x1, x2, x4).

    ``method="dense"`` decodes every selected voxel. ``method="pruned"`` (the main job's)
    decodes coarse to fine: one voxel per block of :data:`PRUNE_STRIDE`^3 first, then at
    full resolution only the voxels near blocks that may hold hair (:data:`PRUNE_RADIUS`,
    :data:`PRUNE_BAND_THRESHOLD`), the occupancy decoders everywhere there and the
    orientation decoders only where the voxel is occupied; at HairGrid x1 the latent's
    last (largest) level is evaluated at those voxels only, on CPU also the level before it
    at the voxels the last one's upsampling reads (:class:`nets.vifu.LazyLatent`).
    Voxels outside the band are empty (probability 0); every decoded voxel has the dense
    path's values. With ``mask_orientation=False`` the orientation is decoded at the band.

    Queries run in chunks of ``chunk`` points, so memory is bounded by the features plus
    one chunk (default :data:`CHUNK_CUDA` on CUDA, :data:`CHUNK_CPU` on CPU, where
    per-chunk buffers under glibc's 32 MB mmap limit are reused instead of page-faulted
    in afresh: 1.6x faster). ``fine``: use the fine module (default: when the model has one).
    With ``mask_orientation`` the orientation is decoded only where the occupancy
    probability is >= ``threshold`` (default: the model's calibrated
    ``occupancy_threshold``) and is zero elsewhere (the field convention).
    Returns ``occupancy_prob (D, H, W) float32`` and ``orientation (D, H, W, 3) float32``
    (world-frame unit vectors), contiguous, on ``device`` (default: the model's).
    ``column_mask`` (H, W) bool (see :func:`column_mask_for`): only voxels in those columns
    are queried; the others are empty (hair projects inside its 2-D mask), which makes
    CPU prediction an order of magnitude cheaper. ``voxel_mask`` (D, H, W) bool restricts
    the queries further to those voxels (e.g. a prior shell around the bust); with both,
    a voxel is queried when it is in both.
    ``flip_average``: also predict from the mirrored photo (:func:`mirror_inputs`), mirror
    that prediction back (:func:`mirror_fields`) and average: the mean of the two occupancy
    probabilities and the renormalised sum of the two orientations (the plain pass's where
    they cancel). Twice the cost. Off by default: it helped a little on held-out synthetic
    samples and not on the example photo (``docs/training-history.md``, "Mirror test-time averaging")."""
    model = unwrap(model)
    dev = torch.device(device) if device is not None else next(model.parameters()).device
    if chunk is None:
        chunk = CHUNK_CUDA if dev.type == "cuda" else CHUNK_CPU
    if chunk <= 0:
        raise ValueError(f"chunk must be positive, got {chunk}")
    if method not in ("dense", "pruned"):
        raise ValueError(f"method must be 'dense' or 'pruned', got {method!r}")
    fine = model.uses_fine if fine is None else bool(fine)
    threshold = float(getattr(model, "occupancy_threshold", 0.5) if threshold is None else threshold)
    was_training = model.training
    model.eval()
    try:
        ins = {k: v.to(dev) for k, v in inputs.items()}
        if ins["coarse"].shape[0] != 1:
            raise ValueError("predict_fields takes one sample (batch size 1)")
        d, h, w = grid.shape
        sel = None
        if column_mask is not None:
            cm = torch.as_tensor(column_mask, device=dev).bool()
            if tuple(cm.shape) != (h, w):
                raise ValueError(f"column_mask must be {(h, w)} for {grid}, got {tuple(cm.shape)}")
            sel = cm.unsqueeze(0).expand(d, h, w)
        if voxel_mask is not None:
            vm = torch.as_tensor(voxel_mask, device=dev).bool()
            if tuple(vm.shape) != (d, h, w):
                raise ValueError(f"voxel_mask must be {(d, h, w)} for {grid}, got {tuple(vm.shape)}")
            sel = vm if sel is None else sel & vm
        if method == "pruned":
            if column_mask is not None:  # the mask's visual hull (Warp), within voxel_mask
                from kernels.query_prune import visual_hull

                sel = visual_hull(cm, d, vm if voxel_mask is not None else None)
            passes = [ins, mirror_inputs(ins)] if flip_average else [ins]
            return tuple(t.contiguous() for t in _query_pruned(model, passes, grid, chunk, dev, fine, sel,
                                                                threshold, mask_orientation))
        occ, ori = _query_voxels(model, ins, grid, chunk, dev, fine, sel)
        if flip_average:
            occ_m, ori_m = _query_voxels(model, mirror_inputs(ins), grid, chunk, dev, fine,
                                         None if sel is None else sel.flip(2))
            occ_m, ori_m = mirror_fields(occ_m, ori_m)
            occ = 0.5 * (occ + occ_m)
            both = ori + ori_m
            n = both.norm(dim=-1, keepdim=True)
            ori = torch.where(n > 1e-6, both / n.clamp_min(1e-6), ori)
        if mask_orientation:
            ori = torch.where((occ >= threshold)[..., None], ori, torch.zeros_like(ori))
    finally:
        model.train(was_training)
    return occ.contiguous(), ori.contiguous()


# ---------------------------------------------------------------------- export / load
def export_weights(model: IRHairNet, path, fp16: bool = True, occupancy_threshold: Optional[float] = None) -> Path:
    """Write ``{"format", "config" (plain dict), "state_dict", "fp16", "stage",
    "occupancy_threshold"}`` atomically (threshold default: the model's)."""
    m = unwrap(model)
    t = float(getattr(m, "occupancy_threshold", 0.5) if occupancy_threshold is None else occupancy_threshold)
    if not 0.0 < t < 1.0:
        raise ValueError(f"occupancy_threshold must be in (0, 1), got {t}")
    sd = inference_state_dict(m, fp16)
    return atomic_torch_save({"format": WEIGHTS_FORMAT, "config": m.config.to_dict(), "state_dict": sd,
                              "fp16": bool(fp16), "stage": m.stage, "occupancy_threshold": t}, path)


def load_irhairnet(path, device=None) -> IRHairNet:
    """Load exported weights (or a training checkpoint) with ``weights_only=True``; eval mode."""
    blob = read_weights_file(path, "IRHairNet")
    if blob.get("format") == WEIGHTS_FORMAT:
        sd = blob["state_dict"]
    elif "model" in blob:  # a training checkpoint from nets.checkpoint
        sd = blob["model"]
    else:
        raise ValueError(f"{path} is not an IRHairNet weights file (format {blob.get('format')!r})")
    if not blob.get("config"):
        raise ValueError(f"{path} has no model config")
    model = IRHairNet(IRHairNetConfig.from_dict(blob["config"]))
    load_float_state(model, sd, path)
    if model.config.fine and blob.get("stage", "fine") == "fine":
        model.set_stage("fine")
    t = blob.get("occupancy_threshold", 0.5)
    if not (isinstance(t, float) and 0.0 < t < 1.0):
        raise ValueError(f"{path}: bad occupancy_threshold {t!r}")
    model.occupancy_threshold = t
    return model.to(device or "cpu").eval()
