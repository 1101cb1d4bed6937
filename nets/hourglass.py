"""Stacked hourglass (PIFu-style) for the fine module: luminance map -> local 2D features.

Shapes: input ``(B, C_in, S, S)`` (luminance, S = 512 by default) -> features
``(B, out_channels, S/2, S/2)`` (the stem has stride 2; no further pooling, so the 512
luminance map gives a 256 feature map: 2 feature pixels per voxel at HairGrid x1).
Every convolution block is the PIFu/FAN "ConvBlock" (three 3x3 convs of widths
out/2, out/4, out/4 concatenated, plus a residual). GroupNorm everywhere (batch-size
independent, so tiny batches and DDP behave like large ones).
"""
from __future__ import annotations

import math

import torch
import torch.nn as nn
import torch.nn.functional as F

__all__ = ["ConvBlock", "Hourglass", "StackedHourglass", "group_norm"]


def group_norm(c: int) -> nn.GroupNorm:
    """GroupNorm with up to 8 groups that divide ``c``."""
    return nn.GroupNorm(math.gcd(c, 8), c)


class ConvBlock(nn.Module):
    """Residual block: 3x3 convs in->out/2->out/4->out/4, outputs concatenated (out)."""

    def __init__(self, cin: int, cout: int, slope: float = 0.01):
        super().__init__()
        if cout % 4:
            raise ValueError(f"ConvBlock output channels must be a multiple of 4, got {cout}")
        c2, c4 = cout // 2, cout // 4
        self.n1, self.c1 = group_norm(cin), nn.Conv2d(cin, c2, 3, padding=1, bias=False)
        self.n2, self.c2 = group_norm(c2), nn.Conv2d(c2, c4, 3, padding=1, bias=False)
        self.n3, self.c3 = group_norm(c4), nn.Conv2d(c4, c4, 3, padding=1, bias=False)
        self.skip = None if cin == cout else nn.Sequential(group_norm(cin), nn.LeakyReLU(slope),
                                                          nn.Conv2d(cin, cout, 1, bias=False))
        self.slope = slope

    def forward(self, x):
        a = self.c1(F.leaky_relu(self.n1(x), self.slope))
        b = self.c2(F.leaky_relu(self.n2(a), self.slope))
        c = self.c3(F.leaky_relu(self.n3(b), self.slope))
        res = x if self.skip is None else self.skip(x)
        return torch.cat([a, b, c], 1) + res


class Hourglass(nn.Module):
    """One recursive hourglass of ``depth`` levels (average-pool down, upsample back)."""

    def __init__(self, channels: int, depth: int):
        super().__init__()
        self.depth = depth
        self.up1 = ConvBlock(channels, channels)
        self.low1 = ConvBlock(channels, channels)
        self.low2 = Hourglass(channels, depth - 1) if depth > 1 else ConvBlock(channels, channels)
        self.low3 = ConvBlock(channels, channels)

    def forward(self, x):
        up1 = self.up1(x)
        low = self.low3(self.low2(self.low1(F.avg_pool2d(x, 2))))
        return up1 + F.interpolate(low, size=up1.shape[-2:], mode="nearest")


class StackedHourglass(nn.Module):
    """Stem (7x7 stride 2) + ``stacks`` hourglasses; returns the last stack's features.

    ``forward(x (B, in_channels, S, S)) -> (B, out_channels, S/2, S/2)``; S must be
    divisible by ``2 ** (depth + 1)``."""

    def __init__(self, in_channels: int = 1, channels: int = 128, out_channels: int = 32,
                 stacks: int = 2, depth: int = 4, slope: float = 0.01):
        super().__init__()
        if stacks < 1 or depth < 1:
            raise ValueError(f"need stacks >= 1 and depth >= 1, got {stacks}, {depth}")
        self.depth, self.slope = depth, slope
        stem = max(16, channels // 2)
        self.stem = nn.Sequential(nn.Conv2d(in_channels, stem, 7, stride=2, padding=3, bias=False),
                                  group_norm(stem), nn.LeakyReLU(slope), ConvBlock(stem, channels))
        self.hgs = nn.ModuleList([Hourglass(channels, depth) for _ in range(stacks)])
        self.tails = nn.ModuleList([nn.Sequential(ConvBlock(channels, channels),
                                                  nn.Conv2d(channels, channels, 1), group_norm(channels),
                                                  nn.LeakyReLU(slope)) for _ in range(stacks)])
        self.heads = nn.ModuleList([nn.Conv2d(channels, out_channels, 1) for _ in range(stacks)])
        self.merge_feat = nn.ModuleList([nn.Conv2d(channels, channels, 1) for _ in range(stacks - 1)])
        self.merge_out = nn.ModuleList([nn.Conv2d(out_channels, channels, 1) for _ in range(stacks - 1)])

    def forward(self, x):
        s = x.shape[-1]
        if x.dim() != 4 or x.shape[-2] != s or s % (2 ** (self.depth + 1)):
            raise ValueError(f"hourglass input must be (B, C, S, S) with S divisible by "
                             f"{2 ** (self.depth + 1)}, got {tuple(x.shape)}")
        x = self.stem(x)
        out = None
        for i, (hg, tail, head) in enumerate(zip(self.hgs, self.tails, self.heads)):
            feat = tail(hg(x))
            out = head(feat)
            if i < len(self.hgs) - 1:
                x = x + self.merge_feat[i](feat) + self.merge_out[i](out)
        return out
