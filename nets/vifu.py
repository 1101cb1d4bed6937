"""Coarse module of IRHairNet: 2D encoder + 3D decoder whose skips are implicit toVoxel
modules (VIFu), or the plain channel-expanding bridge for the "w/o VIFu" ablation.

Depth convention: the normalised depth fed to theta is the voxel-centre value
``z = (iz + 0.5) / D_level`` in (0, 1) (0 = grid front face, toward the camera), the same
convention as :class:`kernels.grid.HairGrid` (voxel centres at ``i + 0.5``,
``grid_sample(align_corners=False)``). A query point's ``Z(p) = vz / D`` equals this at
voxel centres at every level and every HairGrid scale.

Shapes (full config): input ``(B, 3, 256, 256)``; encoder features
``128^2 x 32, 64^2 x 64, 32^2 x 128, 16^2 x 256, 8^2 x 256``; 3D levels
``6x8x8 (256) -> 12x16x16 (256) -> 24x32x32 (128) -> 48x64x64 (64) -> 96x128x128 (64 latent)``
with upsampling widths (256, 128, 64, 32). 3x3x3 convolutions only at the first
``conv3d_levels`` (low-resolution) levels; 1x1x1 elsewhere.
"""
from __future__ import annotations

from typing import List, Optional, Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F

from .hourglass import group_norm

__all__ = ["theta_widths", "ToVoxel", "ChannelBridge", "Encoder2D", "CoarseUNet", "LazyLatent", "depth_coords"]


def theta_widths(cin: int, cap: Optional[int]) -> tuple:
    """Hidden widths of the toVoxel MLP theta: (4 in, 2 in, in), each capped by
    (cap, cap/2, cap/4) when ``cap`` is given (slimming at the high resolutions)."""
    w = [4 * cin, 2 * cin, cin]
    if cap is not None:
        w = [min(w[0], cap), min(w[1], max(1, cap // 2)), min(w[2], max(1, cap // 4))]
    return tuple(int(x) for x in w)


def depth_coords(depth: int, device, dtype=torch.float32) -> torch.Tensor:
    """Normalised voxel-centre depth ``(iz + 0.5) / depth`` as a (1, 1, depth, 1, 1) tensor."""
    z = (torch.arange(depth, device=device, dtype=dtype) + 0.5) / depth
    return z.view(1, 1, depth, 1, 1)


class ToVoxel(nn.Module):
    """Implicit toVoxel module ``F(v) = theta(I(x), [up3d(v)], Z(v))``.

    ``forward(f2d (B, C2, H, W), up (B, C3, D, H, W) or None, depth D) -> (B, out, D, H, W)``.
    theta is a per-voxel (1x1x1) MLP in -> h1 -> h2 -> h3 -> out (LeakyReLU), evaluated
    channels-last with ``F.linear`` (much faster on CPU than 1x1x1 Conv3d). Its first
    layer is linear in the concatenation, so it is evaluated exactly as
    ``W_2d I(x)`` (on the 2D map, broadcast along depth) ``+ W_3d up + w_z z + b``: the
    repeated 2D feature is never materialised. Without autograd the volume is processed
    in depth slabs of at most ``slab_voxels`` voxels, so peak memory stays bounded."""

    def __init__(self, c2d: int, c3d: int, cout: int, cap: Optional[int] = None, slope: float = 0.01,
                 slab_voxels: int = 1 << 18):
        super().__init__()
        self.c2d, self.c3d, self.cout, self.slope = c2d, c3d, cout, slope
        self.slab_voxels = slab_voxels
        cin = c2d + c3d + 1
        h1, h2, h3 = theta_widths(cin, cap)
        self.widths = (cin, h1, h2, h3, cout)
        self.w2d = nn.Linear(c2d, h1)  # carries the bias of the first layer
        self.w3d = nn.Linear(c3d, h1, bias=False) if c3d else None
        self.wz = nn.Parameter(torch.randn(h1) * (1.0 / cin ** 0.5))
        self.rest = nn.ModuleList([nn.Linear(h1, h2), nn.Linear(h2, h3), nn.Linear(h3, cout)])

    def _theta(self, a2d, up_cl, z):
        # a2d (B, 1, H, W, h1); up_cl (B, d, H, W, C3) or None; z (1, d, 1, 1, 1)
        x = a2d + z * self.wz.to(a2d.dtype)
        if up_cl is not None:
            x = x + F.linear(up_cl, self.w3d.weight)
        inplace = not torch.is_grad_enabled()
        x = F.leaky_relu(x, self.slope, inplace=inplace)
        for lin in self.rest:
            x = F.leaky_relu(F.linear(x, lin.weight, lin.bias), self.slope, inplace=inplace)
        return x

    def forward(self, f2d: torch.Tensor, up: Optional[torch.Tensor], depth: int) -> torch.Tensor:
        b, _, h, w = f2d.shape
        if self.w3d is not None and (up is None or tuple(up.shape[2:]) != (depth, h, w)):
            raise ValueError(f"toVoxel needs a 3D feature of spatial size {(depth, h, w)}, "
                             f"got {None if up is None else tuple(up.shape)}")
        a2d = F.linear(f2d.permute(0, 2, 3, 1), self.w2d.weight, self.w2d.bias).unsqueeze(1)
        z = depth_coords(depth, f2d.device, a2d.dtype).view(1, depth, 1, 1, 1)
        up_cl = None if self.w3d is None else up.permute(0, 2, 3, 4, 1)
        if torch.is_grad_enabled() or depth * h * w <= self.slab_voxels:
            out = self._theta(a2d, up_cl, z)
        else:
            out = a2d.new_empty(b, depth, h, w, self.cout)
            step = max(1, self.slab_voxels // (h * w))
            for s in range(0, depth, step):
                e = min(depth, s + step)
                out[:, s:e] = self._theta(a2d, None if up_cl is None else up_cl[:, s:e], z[:, s:e])
        return out.permute(0, 4, 1, 2, 3)  # (B, out, D, H, W) view of a channels-last volume

    def at_voxels(self, a2d: torch.Tensor, up_src: torch.Tensor, idx: torch.Tensor, depth: int) -> torch.Tensor:
        """The output at voxels ``idx`` (N, 3) int64 ``(iz, iy, ix)`` of batch item 0 ->
        (N, cout), equal to ``forward`` there: ``a2d`` (B, H, W, h1) is the first layer's 2-D
        term (``w2d`` on the 2-D feature), ``up_src`` (B, C3, depth/2, H/2, W/2) the coarser
        level before its trilinear x2 upsampling (sampled here at the voxel centres with
        ``grid_sample(align_corners=False, padding_mode="border")``, the same weights)."""
        h, w = a2d.shape[1], a2d.shape[2]
        iz, iy, ix = idx[:, 0], idx[:, 1], idx[:, 2]
        x = a2d[0, iy, ix]
        z = ((iz.to(x.dtype) + 0.5) / depth)[:, None]
        x = x + z * self.wz.to(x.dtype)
        if self.w3d is not None:
            n = torch.stack([(ix.to(x.dtype) + 0.5) / w, (iy.to(x.dtype) + 0.5) / h,
                             (iz.to(x.dtype) + 0.5) / depth], -1) * 2 - 1
            up = F.grid_sample(up_src[:1], n.view(1, -1, 1, 1, 3), mode="bilinear", padding_mode="border",
                               align_corners=False).view(up_src.shape[1], -1).t()
            x = x + F.linear(F.leaky_relu(up, self.slope), self.w3d.weight)
        x = F.leaky_relu(x, self.slope)
        for lin in self.rest:
            x = F.leaky_relu(F.linear(x, lin.weight, lin.bias), self.slope)
        return x


class ChannelBridge(nn.Module):
    """Ablation bridge (w/o VIFu): a 1x1 2D conv expands channels to ``cout * D`` that are
    reshaped into depth (no depth input), then mixed with the upsampled 3D feature by a
    1x1x1 conv. Same call signature as :class:`ToVoxel`."""

    def __init__(self, c2d: int, c3d: int, cout: int, depth: int, slope: float = 0.01):
        super().__init__()
        self.depth, self.cout = depth, cout
        self.expand = nn.Conv2d(c2d, cout * depth, 1)
        self.mix = nn.Conv3d(cout + c3d, cout, 1) if c3d else None
        self.slope = slope

    def forward(self, f2d, up, depth):
        if depth != self.depth:
            raise ValueError(f"ChannelBridge was built for depth {self.depth}, got {depth}")
        b, _, h, w = f2d.shape
        x = F.leaky_relu(self.expand(f2d).view(b, self.cout, depth, h, w), self.slope)
        if self.mix is not None:
            x = F.leaky_relu(self.mix(torch.cat([x, up], 1)), self.slope)
        return x


class Encoder2D(nn.Module):
    """``len(channels)`` stride-2 stages (3x3 s2 conv + 3x3 conv, GroupNorm, LeakyReLU).

    ``forward(x (B, cin, S, S)) -> list`` of features, finest first (S/2, S/4, ...)."""

    def __init__(self, cin: int, channels: Sequence[int], slope: float = 0.01):
        super().__init__()
        stages, c = [], cin
        for co in channels:
            stages.append(nn.Sequential(nn.Conv2d(c, co, 3, stride=2, padding=1), group_norm(co),
                                        nn.LeakyReLU(slope), nn.Conv2d(co, co, 3, padding=1),
                                        group_norm(co), nn.LeakyReLU(slope)))
            c = co
        self.stages = nn.ModuleList(stages)

    def forward(self, x) -> List[torch.Tensor]:
        feats = []
        for s in self.stages:
            x = s(x)
            feats.append(x)
        return feats


class CoarseUNet(nn.Module):
    """2D encoder + 3D decoder with toVoxel (or bridge) skips.

    ``forward(x (B, in_channels, S, S)) -> latent (B, latent_channels, D, S/2, S/2)`` with
    ``D = base_depth * 2 ** (levels - 1)``; level i uses the encoder feature of size
    ``S / 2 ** (levels - i)`` and depth ``base_depth * 2 ** i``."""

    def __init__(self, in_channels: int = 3, image_size: int = 256,
                 enc_channels: Sequence[int] = (32, 64, 128, 256, 256),
                 up_channels: Sequence[int] = (256, 128, 64, 32), latent_channels: int = 64,
                 base_depth: int = 6, theta_caps: Sequence[Optional[int]] = (None, 1024, 512, 256, 128),
                 conv3d_levels: int = 3, vifu: bool = True, slope: float = 0.01):
        super().__init__()
        n = len(enc_channels)
        if len(up_channels) != n - 1 or len(theta_caps) != n:
            raise ValueError("need len(up_channels) == len(enc_channels) - 1 == len(theta_caps) - 1")
        if image_size % (2 ** n):
            raise ValueError(f"image_size {image_size} must be divisible by {2 ** n}")
        self.image_size, self.base_depth, self.levels = image_size, base_depth, n
        self.conv3d_levels, self.slope, self.vifu = conv3d_levels, slope, vifu
        self.encoder = Encoder2D(in_channels, enc_channels, slope)
        outs = [enc_channels[-1]] + list(up_channels[:-1]) + [latent_channels]
        # level outputs: (256, 256, 128, 64, 64) for the full config
        self.level_channels = tuple(outs)
        self.bridges, self.ups, self.res3 = nn.ModuleList(), nn.ModuleList(), nn.ModuleList()
        for i in range(n):
            c2d = enc_channels[n - 1 - i]
            c3d = 0 if i == 0 else up_channels[i - 1]
            depth = base_depth * 2 ** i
            if vifu:
                self.bridges.append(ToVoxel(c2d, c3d, outs[i], theta_caps[i], slope))
            else:
                self.bridges.append(ChannelBridge(c2d, c3d, outs[i], depth, slope))
            low = i < conv3d_levels
            self.res3.append(nn.Sequential(nn.Conv3d(outs[i], outs[i], 3, padding=1), group_norm(outs[i]),
                                           nn.LeakyReLU(slope)) if low else nn.Identity())
            if i < n - 1:  # conv at the coarse level, then trilinear x2 (they commute)
                k = 3 if low else 1
                self.ups.append(nn.Conv3d(outs[i], up_channels[i], k, padding=k // 2))

    @property
    def latent_shape(self) -> tuple:
        s = self.image_size // 2
        return (self.base_depth * 2 ** (self.levels - 1), s, s)

    @property
    def supports_lazy(self) -> bool:
        """The last level is a per-voxel toVoxel (no 3x3x3 convolution after it), so the
        latent can be evaluated at single voxels (:meth:`forward_lazy`)."""
        return self.vifu and self.levels - 1 >= self.conv3d_levels and self.levels > 1

    def lazy_levels(self, device=None) -> int:
        """How many of the last levels :meth:`forward_lazy` evaluates per voxel on
        ``device``: on CPU every level after the last 3x3x3 convolution (the full config's
        two largest volumes, 48x64x64 and 96x128x128), on CUDA only the last (computing the
        others densely is cheaper there than finding the voxels they are needed at)."""
        every = self.levels - max(self.conv3d_levels, 1)
        return every if torch.device(device or "cpu").type == "cpu" else min(1, every)

    def forward_lazy(self, x: torch.Tensor, lazy_levels: Optional[int] = None) -> "LazyLatent":
        """The latent volume of :meth:`forward`, not materialised: the levels before the
        last ``lazy_levels`` (default :meth:`lazy_levels` for ``x``'s device) are run densely;
        the lazy ones (the largest volumes) are evaluated per voxel, each only at the voxels
        the next one reads, when :meth:`LazyLatent.at` asks."""
        if not self.supports_lazy:
            raise ValueError("this coarse module cannot evaluate its latent lazily "
                             "(no toVoxel last level, or a 3x3x3 convolution at the last level)")
        n = self.lazy_levels(x.device) if lazy_levels is None else int(lazy_levels)
        if not 1 <= n <= self.levels - max(self.conv3d_levels, 1):
            raise ValueError(f"lazy_levels must be in [1, {self.levels - max(self.conv3d_levels, 1)}], got {n}")
        return LazyLatent(self, *self._levels(x, self.levels - n))

    def _levels(self, x: torch.Tensor, stop: int):
        if x.dim() != 4 or x.shape[-1] != self.image_size or x.shape[-2] != self.image_size:
            raise ValueError(f"coarse input must be (B, C, {self.image_size}, {self.image_size}), "
                             f"got {tuple(x.shape)}")
        feats = self.encoder(x)
        v = None
        for i in range(stop):
            f2d = feats[self.levels - 1 - i]
            up = None
            if i > 0:
                up = F.interpolate(self.ups[i - 1](v), scale_factor=2, mode="trilinear", align_corners=False)
                up = F.leaky_relu(up, self.slope)
            v = self.bridges[i](f2d, up, self.base_depth * 2 ** i)
            if i < self.conv3d_levels:
                v = v + self.res3[i](v)
        return feats, v

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self._levels(x, self.levels)[1]

class LazyLatent:
    """The latent of :class:`CoarseUNet` at single voxels of its last level (shape
    :attr:`shape` ``(D, H, W)``): ``at(idx (N, 3) int64 (iz, iy, ix)) -> (N, C)``, equal to
    ``forward(x)[0, :, iz, iy, ix]`` (up to float rounding). Built from the encoder
    features and the last dense level's volume ``v``; every later level is a per-voxel
    toVoxel evaluated lazily: a level's voxels are computed the first time the next level's
    trilinear upsampling reads them (the 8 voxel centres around each query), kept, and passed
    through the next level's 1x1x1 ``ups`` convolution. Never holds a full latent."""

    def __init__(self, net: CoarseUNet, feats, v):
        first = next((i for i in range(1, net.levels) if net.base_depth * 2 ** (i - 1) == v.shape[2]), None)
        if first is None:
            raise ValueError(f"no level follows a volume of depth {v.shape[2]}")
        self._levels = []
        for i in range(first, net.levels):
            bridge = net.bridges[i]
            f2d = feats[net.levels - 1 - i]
            a2d = F.linear(f2d.permute(0, 2, 3, 1), bridge.w2d.weight, bridge.w2d.bias)
            # the first lazy level's coarser input (after ups, before the x2 upsampling) is dense
            src = net.ups[i - 1](v) if i == first else None
            self._levels.append(_LazyLevel(bridge, a2d, net.base_depth * 2 ** i, src, net.ups[i - 1].out_channels,
                                           None if i == net.levels - 1 else net.ups[i]))
        self.shape = self._levels[-1].shape
        self.channels = self._levels[-1].bridge.cout

    def at(self, idx: torch.Tensor) -> torch.Tensor:
        return self._at(len(self._levels) - 1, idx)

    def _at(self, k: int, idx: torch.Tensor) -> torch.Tensor:
        lev = self._levels[k]
        if k > 0:  # fill the coarser level's voxels this level's upsampling reads
            need = lev.missing(idx)
            if need is not None:
                lev.store(need, self._levels[k - 1].ups_out(self._at(k - 1, need)))
        return lev.bridge.at_voxels(lev.a2d, lev.src, idx, lev.depth)


class _LazyLevel:
    """One lazily evaluated level of :class:`LazyLatent`: its bridge, the 2-D term ``a2d``
    (1, H, W, h1) of its first layer, its depth, and ``src`` (1, C, depth/2, H/2, W/2), the
    coarser level after ``ups`` (before the x2 upsampling): dense for the first lazy level,
    else filled voxel by voxel (``done`` marks the filled ones). ``ups`` is the next level's
    1x1x1 convolution (None for the last level)."""

    def __init__(self, bridge: ToVoxel, a2d: torch.Tensor, depth: int, src: Optional[torch.Tensor],
                 src_channels: int, ups):
        self.bridge, self.a2d, self.depth, self.ups = bridge, a2d, depth, ups
        self.shape = (depth, a2d.shape[1], a2d.shape[2])
        self.coarse = (depth // 2, a2d.shape[1] // 2, a2d.shape[2] // 2)
        self.src, self.done = src, None
        if src is None:
            self.src = a2d.new_zeros((1, src_channels) + self.coarse)
            self.done = torch.zeros(self.coarse[0] * self.coarse[1] * self.coarse[2], dtype=torch.bool,
                                    device=a2d.device)

    def ups_out(self, vals: torch.Tensor) -> torch.Tensor:
        """The next level's ``ups`` (a 1x1x1 convolution) of this level's values (N, C) -> (N, C')."""
        w = self.ups.weight
        return F.linear(vals, w.view(w.shape[0], -1), self.ups.bias)

    def missing(self, idx: torch.Tensor) -> Optional[torch.Tensor]:
        """The coarser voxels (M, 3) that the trilinear upsampling at ``idx`` reads and that
        are not filled yet (None when all are): per axis the two coarse centres around
        ``(i + 0.5) / 2 - 0.5``, clamped to the volume (``grid_sample``'s border padding)."""
        d, h, w = self.coarse
        lo = torch.clamp(torch.div(idx - 1, 2, rounding_mode="floor"), min=0)
        hi = torch.minimum(lo + 1, torch.tensor([d - 1, h - 1, w - 1], device=idx.device))
        z = torch.stack([lo[:, 0], hi[:, 0]], 1)[:, :, None, None]
        y = torch.stack([lo[:, 1], hi[:, 1]], 1)[:, None, :, None]
        x = torch.stack([lo[:, 2], hi[:, 2]], 1)[:, None, None, :]
        need = torch.zeros_like(self.done)
        need[((z * h + y) * w + x).reshape(-1)] = True
        sel = torch.nonzero(need & ~self.done)[:, 0]
        if sel.numel() == 0:
            return None
        return torch.stack([sel // (h * w), (sel // w) % h, sel % w], -1)

    def store(self, idx: torch.Tensor, vals: torch.Tensor) -> None:
        """Fill the coarser voxels ``idx`` (M, 3) with ``vals`` (M, C)."""
        _, h, w = self.coarse
        flat = (idx[:, 0] * h + idx[:, 1]) * w + idx[:, 2]
        self.src.view(self.src.shape[1], -1)[:, flat] = vals.t().to(self.src.dtype)
        self.done[flat] = True
