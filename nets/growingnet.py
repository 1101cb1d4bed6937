"""GrowingNet: neural hair growth from a 3-D orientation field with local implicit patches.

NeuralHDHair (CVPR 2022), section 3.3. All geometry inside the network is in the voxel
coordinates of :class:`kernels.HairGrid` (``v = (vx, vy, vz)``, one unit = one voxel;
fields are indexed ``[iz, iy, ix]``).

Patches and lattice (``d`` = local size, ``s = d/2``):

- ``overlap=True``: the field is zero-padded by ``s`` voxels on every side and cut into
  ``d^3`` patches at stride ``s``; patch ``(kx, ky, kz)`` covers voxels
  ``[k*s - s, k*s + s)`` per axis and its centre is ``c = k*s``. The lattice has
  ``N/s + 1`` patches along an axis of ``N`` voxels, so every point of the grid lies
  inside the 8 patches whose centres surround it.
- ``overlap=False``: ``d^3`` tiles at stride ``d``, centre ``c = k*d + d/2``; a point
  uses only the tile that contains it.

Encoder ``E``: Conv3d channels (3, 16, 32, 64, 128) with kernel = stride = the
downsampling factor of each layer (their product is ``d``), so one 128-d latent ``z_i``
per patch. The input is the world-frame orientation (unit vectors, zero where empty)
permuted to ``(N, 3, D, H, W)``. Encoding the whole field runs the same convolutions
fully convolutionally (the last downsampling layer at stride 1 when overlapping), which
equals encoding every patch on its own.

Decoders ``G`` (next point) and ``G_inv`` (previous point): MLP (131, 128, 64, 32, 3) on
``[z_i, u_i]`` with ``u_i = (2/d)(x_n - c_i)`` in ``[-1, 1]^3``. Output ``o_i``: the
displacement to the next (previous) point in patch-local units, i.e. patch ``i``
predicts the next point ``c_i + (d/2)(u_i + o_i)`` (its local coordinate is
``u_i + o_i``). The prediction at ``x_n`` is the trilinear blend of the decoded
positions over the 8 surrounding patches with the trilinear weights ``W_j`` of ``x_n``
in the lattice of centres: ``x_{n+1} = sum_j W_j (c_j + (d/2)(u_j + o_j))
= x_n + (d/2) sum_j W_j o_j``. Without overlap the single containing tile is used.

Growth precomputes, per patch, the latent part of the first decoder layer
(``W_z z_i + b - (2/d) W_u c_i``), so a step costs one 3x128 product per point plus a
gather per corner and the three small layers; only live strands are decoded.
"""
from __future__ import annotations

import math
from typing import Optional, Sequence, Tuple

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from kernels.grid import HairGrid
from kernels.strands import Strands

__all__ = [
    "LOCAL_SIZES",
    "PatchEncoder",
    "StepDecoder",
    "GrowingNet",
    "export_weights",
    "load_growingnet",
]

#: Supported local (patch) sizes and the per-layer downsampling factors of the encoder.
LOCAL_SIZES = (4, 8, 16, 32)
_FACTORS = {4: (2, 2, 1, 1), 8: (2, 2, 2, 1), 16: (2, 2, 2, 2), 32: (2, 2, 4, 2)}
ENCODER_CHANNELS = (3, 16, 32, 64, 128)
DECODER_WIDTHS = (131, 128, 64, 32, 3)
WEIGHTS_FORMAT = "hdhair.growingnet"
_MAX_GROW_BYTES = 4 << 30  # bound on the growth buffers (steps+1) x K x 3 floats
#: points per :meth:`GrowingNet._decode` chunk on CPU
DECODE_CHUNK_CPU = 2048


class PatchEncoder(nn.Module):
    """Orientation patch ``(N, 3, d, d, d)`` -> latent ``(N, 128)``."""

    def __init__(self, local_size: int = 8):
        super().__init__()
        if local_size not in _FACTORS:
            raise ValueError(f"local_size must be one of {LOCAL_SIZES}, got {local_size!r}")
        self.local_size = int(local_size)
        self.factors = _FACTORS[self.local_size]
        ch = ENCODER_CHANNELS
        self.convs = nn.ModuleList(
            nn.Conv3d(ch[i], ch[i + 1], kernel_size=f, stride=f) for i, f in enumerate(self.factors))
        #: index of the last downsampling layer (run at stride 1 for overlapping patches)
        self.last_down = max(i for i, f in enumerate(self.factors) if f > 1)

    def _run(self, x: torch.Tensor, overlap: bool) -> torch.Tensor:
        n = len(self.convs)
        for i, conv in enumerate(self.convs):
            stride = 1 if (overlap and i == self.last_down) else conv.stride
            x = F.conv3d(x, conv.weight, conv.bias, stride=stride)
            if i < n - 1:
                x = F.leaky_relu(x, 0.01)
        return x

    def forward(self, patches: torch.Tensor) -> torch.Tensor:
        d = self.local_size
        if patches.ndim != 5 or tuple(patches.shape[1:]) != (3, d, d, d):
            raise ValueError(f"patches must be (N, 3, {d}, {d}, {d}), got {tuple(patches.shape)}")
        return self._run(patches, overlap=False).reshape(patches.shape[0], -1)

    def encode_volume(self, padded: torch.Tensor, overlap: bool) -> torch.Tensor:
        """Padded field ``(1, 3, Dp, Hp, Wp)`` -> latent grid ``(1, 128, nz, ny, nx)``."""
        return self._run(padded, overlap=overlap)


class StepDecoder(nn.Module):
    """MLP (131, 128, 64, 32, 3): ``[z (128), u (3)]`` -> displacement ``o`` (3) in
    patch-local units (see the module docstring)."""

    def __init__(self):
        super().__init__()
        w = DECODER_WIDTHS
        self.layers = nn.ModuleList(nn.Linear(w[i], w[i + 1]) for i in range(len(w) - 1))

    def forward(self, z: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """``z (..., 128)``, ``u (..., 3)`` -> ``(..., 3)``."""
        return self.tail(self.layers[0](torch.cat([z, u], dim=-1)))

    def tail(self, h: torch.Tensor) -> torch.Tensor:
        """The layers after the first linear layer (``h`` is its pre-activation)."""
        for layer in self.layers[1:]:
            h = layer(F.leaky_relu(h, 0.01))
        return h

    def split_first(self) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """First layer as ``(W_z (128, 128), W_u (128, 3), b (128,))``."""
        first = self.layers[0]
        nz = DECODER_WIDTHS[0] - 3
        return first.weight[:, :nz], first.weight[:, nz:], first.bias


def _as_float_tensor(x, device, name: str) -> torch.Tensor:
    if isinstance(x, np.ndarray):
        x = torch.from_numpy(np.ascontiguousarray(x))
    if not isinstance(x, torch.Tensor):
        raise ValueError(f"{name} must be a torch tensor or numpy array, got {type(x).__name__}")
    return x.to(device=device, dtype=torch.float32)


class GrowingNet(nn.Module):
    """Patch encoder + decoders ``G`` / ``G_inv`` and batched strand growth.

    Args:
        local_size: patch edge ``d`` in voxels (4, 8, 16 or 32).
        overlap: overlapping latent patches with the 8-patch trilinear blend.
        step_size: growth step in voxels the model is trained for.
    """

    def __init__(self, local_size: int = 8, overlap: bool = True, step_size: float = 1.0):
        super().__init__()
        if local_size not in LOCAL_SIZES:
            raise ValueError(f"local_size must be one of {LOCAL_SIZES}, got {local_size!r}")
        step_size = float(step_size)
        if not (math.isfinite(step_size) and 0 < step_size <= local_size / 2):
            raise ValueError(f"step_size must be in (0, local_size/2] voxels, got {step_size}")
        self.local_size = int(local_size)
        self.overlap = bool(overlap)
        self.step_size = step_size
        self.encoder = PatchEncoder(self.local_size)
        self.G = StepDecoder()
        self.G_inv = StepDecoder()

    # ------------------------------------------------------------------ configuration
    @property
    def config(self) -> dict:
        """Plain dict that rebuilds the model: ``GrowingNet(**config)``."""
        return {"local_size": self.local_size, "overlap": self.overlap, "step_size": self.step_size}

    @property
    def stride(self) -> int:
        """Distance between neighbouring patch centres in voxels."""
        return self.local_size // 2 if self.overlap else self.local_size

    @property
    def pad(self) -> int:
        """Zero padding of the field on every side in voxels."""
        return self.local_size // 2 if self.overlap else 0

    @property
    def centre0(self) -> float:
        """Voxel coordinate of the first patch centre along each axis."""
        return 0.0 if self.overlap else self.local_size / 2.0

    @property
    def corners(self) -> int:
        """Patches blended per point (8 with overlap, else 1)."""
        return 8 if self.overlap else 1

    def check_shape(self, shape: Sequence[int]) -> Tuple[int, int, int]:
        shape = tuple(int(s) for s in shape)
        if len(shape) != 3 or any(s % self.local_size or s <= 0 for s in shape):
            raise ValueError(f"field shape {shape} must be (D, H, W) with every size a positive "
                             f"multiple of local_size {self.local_size}")
        return shape

    def lattice_shape(self, shape: Sequence[int]) -> Tuple[int, int, int]:
        """Patch lattice ``(nz, ny, nx)`` for a field of shape ``(D, H, W)``."""
        shape = self.check_shape(shape)
        if self.overlap:
            return tuple(n // self.stride + 1 for n in shape)
        return tuple(n // self.local_size for n in shape)

    # ------------------------------------------------------------------ field / patches
    def prepare_field(self, orientation) -> torch.Tensor:
        """Orientation ``(D, H, W, 3)`` -> zero-padded network input ``(3, Dp, Hp, Wp)``."""
        dev = self.encoder.convs[0].weight.device
        o = _as_float_tensor(orientation, dev, "orientation")
        if o.ndim != 4 or o.shape[-1] != 3:
            raise ValueError(f"orientation must be (D, H, W, 3), got {tuple(o.shape)}")
        self.check_shape(o.shape[:3])
        o = torch.nan_to_num(o, nan=0.0, posinf=0.0, neginf=0.0)
        x = o.permute(3, 0, 1, 2)  # (3, D, H, W) at the network boundary
        p = self.pad
        if p:
            x = F.pad(x, (p, p, p, p, p, p))
        return x.contiguous()

    def extract_patches(self, padded: torch.Tensor, lattice: Tuple[int, int, int],
                        index: torch.Tensor) -> torch.Tensor:
        """Patches ``(N, 3, d, d, d)`` of flat lattice indices ``index (N,)`` cut from the
        padded field ``(3, Dp, Hp, Wp)``."""
        d, st = self.local_size, self.stride
        _, Dp, Hp, Wp = padded.shape
        nz, ny, nx = lattice
        kz, rem = index // (ny * nx), index % (ny * nx)
        ky, kx = rem // nx, rem % nx
        start = ((kz * st) * Hp + ky * st) * Wp + kx * st
        r = torch.arange(d, device=padded.device)
        block = ((r[:, None, None] * Hp + r[None, :, None]) * Wp + r[None, None, :]).reshape(-1)
        flat = padded.reshape(3, -1)
        g = flat[:, start[:, None] + block[None, :]]  # (3, N, d^3)
        return g.permute(1, 0, 2).reshape(-1, 3, d, d, d)

    def encode_field(self, orientation, max_voxels: int = 1 << 23) -> Tuple[torch.Tensor, Tuple[int, int, int]]:
        """Orientation ``(D, H, W, 3)`` -> ``(latents (nz*ny*nx, 128), lattice (nz, ny, nx))``,
        latents in flat lattice order ``(kz*ny + ky)*nx + kx``. Encodes slabs of lattice
        rows so no convolution input exceeds about ``max_voxels`` voxels."""
        padded = self.prepare_field(orientation)
        lat = self.lattice_shape(tuple(n - 2 * self.pad for n in padded.shape[1:]))
        nz, ny, nx = lat
        d, st = self.local_size, self.stride
        _, _, Hp, Wp = padded.shape
        rows = max(1, int(max_voxels // max(1, Hp * Wp * st)))
        out = []
        for k0 in range(0, nz, rows):
            k1 = min(nz, k0 + rows)
            z0, z1 = k0 * st, (k1 - 1) * st + d
            z = self.encoder.encode_volume(padded[None, :, z0:z1], self.overlap)
            out.append(z[0].permute(1, 2, 3, 0).reshape(-1, z.shape[1]))
        return torch.cat(out, 0), lat

    # ------------------------------------------------------------------ lattice lookups
    def corners3(self, x: torch.Tensor, lattice: Tuple[int, int, int]):
        """Points ``x (M, 3)`` (voxel coords) -> ``(idx3 (M, J, 3) int64 lattice indices in
        (kx, ky, kz) order, weights (M, J), u (M, J, 3) = (2/d)(x - c_j))``, J = 8 or 1."""
        nz, ny, nx = lattice
        n = torch.tensor([nx, ny, nz], device=x.device)
        st = float(self.stride)
        if self.overlap:
            g = (x - self.centre0) / st
            i0 = torch.minimum(torch.clamp(torch.floor(g), min=0).long(), n - 2)
            t = (g - i0).clamp(0.0, 1.0)
            off = torch.tensor([[(c >> 0) & 1, (c >> 1) & 1, (c >> 2) & 1] for c in range(8)],
                               device=x.device)  # (8, 3) corner offsets in (x, y, z)
            idx3 = i0[:, None, :] + off[None]  # (M, 8, 3)
            w = torch.where(off[None].bool(), t[:, None, :], 1.0 - t[:, None, :]).prod(-1)
        else:
            idx3 = torch.minimum(torch.clamp(torch.floor(x / self.local_size), min=0).long(), n - 1)[:, None]
            w = torch.ones(x.shape[0], 1, device=x.device, dtype=x.dtype)
        centre = idx3.to(x.dtype) * st + self.centre0
        u = (2.0 / self.local_size) * (x[:, None, :] - centre)
        return idx3, w, u

    def neighbours(self, x: torch.Tensor, lattice: Tuple[int, int, int]):
        """Like :meth:`corners3` with flat lattice indices ``(kz*ny + ky)*nx + kx`` (M, J)."""
        idx3, w, u = self.corners3(x, lattice)
        _, ny, nx = lattice
        return (idx3[..., 2] * ny + idx3[..., 1]) * nx + idx3[..., 0], w, u

    def crop_for(self, padded: torch.Tensor, idx3: torch.Tensor):
        """The smallest sub-volume of the padded field ``(3, Dp, Hp, Wp)`` whose patches
        include every lattice index in ``idx3 (..., 3)``. Returns ``(crop (1, 3, dz, dy, dx),
        local flat indices (...), crop lattice (nz, ny, nx))``."""
        flat3 = idx3.reshape(-1, 3)
        lo, hi = flat3.min(0).values, flat3.max(0).values
        lo_l, hi_l = lo.tolist(), hi.tolist()  # one host sync per training step
        st, d = self.stride, self.local_size
        kx0, ky0, kz0 = lo_l
        kx1, ky1, kz1 = hi_l
        crop = padded[None, :, kz0 * st:kz1 * st + d, ky0 * st:ky1 * st + d, kx0 * st:kx1 * st + d]
        lat = (kz1 - kz0 + 1, ky1 - ky0 + 1, kx1 - kx0 + 1)
        rel = idx3 - lo
        local = (rel[..., 2] * lat[1] + rel[..., 1]) * lat[2] + rel[..., 0]
        return crop, local, lat

    # ------------------------------------------------------------------ training forward
    def forward(self, volume: torch.Tensor, index: torch.Tensor, weights: torch.Tensor,
                u: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """Training pass. ``volume (1, 3, Dc, Hc, Wc)``: a padded field crop from
        :meth:`crop_for`; ``index (B, J)`` flat indices into the crop's patch lattice;
        ``weights (B, J)``; ``u (B, J, 3)``. Returns the blended displacements
        ``(next (B, 3), prev (B, 3))`` in voxels."""
        zv = self.encoder.encode_volume(volume, self.overlap)  # (1, 128, nz, ny, nx)
        z = zv[0].permute(1, 2, 3, 0).reshape(-1, zv.shape[1])[index]  # (B, J, 128)
        half = self.local_size / 2.0
        nxt = half * (weights[..., None] * self.G(z, u)).sum(1)
        prv = half * (weights[..., None] * self.G_inv(z, u)).sum(1)
        return nxt, prv

    # ------------------------------------------------------------------ inference
    def _tables(self, latents: torch.Tensor, lattice) -> Tuple[torch.Tensor, ...]:
        """Per-patch first-layer tables ``A_i = W_z z_i + b - (2/d) W_u c_i`` for G and
        G_inv, and the coordinate weights ``(2/d) W_u``."""
        nz, ny, nx = lattice
        dev = latents.device
        kz, ky, kx = torch.meshgrid(torch.arange(nz, device=dev), torch.arange(ny, device=dev),
                                    torch.arange(nx, device=dev), indexing="ij")
        c = torch.stack([kx, ky, kz], -1).reshape(-1, 3).float() * self.stride + self.centre0
        out = []
        for dec in (self.G, self.G_inv):
            Wz, Wu, b = dec.split_first()
            Wu2 = (2.0 / self.local_size) * Wu
            out.append((latents @ Wz.T + b - c @ Wu2.T).contiguous())
            out.append(Wu2.T.contiguous())  # (3, 128)
        return tuple(out)

    def _decode(self, x: torch.Tensor, table: torch.Tensor, wu: torch.Tensor,
                dec: StepDecoder, lattice) -> torch.Tensor:
        """Blended displacement ``(M, 3)`` in voxels at points ``x (M, 3)``. On CPU in
        chunks of :data:`DECODE_CHUNK_CPU` points, so the (chunk, 8, 128) first-layer
        activations stay in cache between the gather and the layers (1.6x faster on one
        core; every row is computed as in one call, bit for bit)."""
        c = DECODE_CHUNK_CPU
        if x.device.type != "cpu" or x.shape[0] <= c:
            return self._decode_rows(x, table, wu, dec, lattice)
        out = x.new_empty(x.shape)
        for s in range(0, x.shape[0], c):
            out[s:s + c] = self._decode_rows(x[s:s + c], table, wu, dec, lattice)
        return out

    def _decode_rows(self, x: torch.Tensor, table: torch.Tensor, wu: torch.Tensor,
                     dec: StepDecoder, lattice) -> torch.Tensor:
        idx, w, _ = self.neighbours(x, lattice)
        M, J = idx.shape
        h = table.index_select(0, idx.reshape(-1)).view(M, J, -1)
        h += (x @ wu)[:, None, :]  # (M, J, 128) first-layer pre-activation
        for layer in dec.layers[1:]:
            h = layer(F.leaky_relu(h, 0.01, inplace=True))
        o = h
        return (self.local_size / 2.0) * (w[..., None] * o).sum(1)

    def step_points(self, orientation, x: torch.Tensor, backward: bool = False) -> torch.Tensor:
        """One growth step from voxel points ``x (M, 3)``: the next (or previous) points."""
        with torch.no_grad():
            lat_z, lat = self.encode_field(orientation)
            tf, wf, tb, wb = self._tables(lat_z, lat)
            x = x.to(lat_z.device, torch.float32)
            if backward:
                return x + self._decode(x, tb, wb, self.G_inv, lat)
            return x + self._decode(x, tf, wf, self.G, lat)

    def grow(self, orientation, occupancy, seeds, grid: HairGrid, *, steps: int = 100,
             step_size: Optional[float] = None, both_ways: bool = True, min_points: int = 2,
             check_every: int = 8, prune: bool = True) -> Strands:
        """Grow one strand per seed.

        Args:
            orientation: ``(D, H, W, 3)`` world-frame field (tensor or array), ``grid.shape``.
            occupancy: ``(D, H, W)``; growth stops when the nearest voxel of the new point
                is empty or outside the grid (that point is not kept).
            seeds: ``(K, 3)`` world points (metres).
            steps: maximum steps per direction.
            step_size: voxels per step; None = the trained ``self.step_size`` (other values
                rescale the predicted displacement).
            both_ways: also grow backward with ``G_inv``; the strand is the reversed
                backward branch, the seed, then the forward branch (root first).
            min_points: strands with fewer points are dropped (after occupancy pruning).
            check_every: live strands are compacted every this many steps (the only host
                syncs of the loop).
            prune: run ``kernels.prune.prune_strands`` on the result.
        Returns:
            :class:`kernels.Strands` in world metres.
        """
        dev = self.encoder.convs[0].weight.device
        o, occ, s, steps, step = self._check_grow_inputs(orientation, occupancy, seeds, grid, steps, step_size,
                                                         both_ways, dev)
        if s.shape[0] == 0:
            return Strands.empty()
        check_every = max(1, int(check_every))
        inside = _occupied_test(occ, grid)
        scale = step / self.step_size
        with torch.no_grad():
            lat_z, lat = self.encode_field(o)
            tf, wf, tb, wb = self._tables(lat_z, lat)
            x0 = grid.world_to_voxel(s).float()
            branches = [(tf, wf, self.G)] + ([(tb, wb, self.G_inv)] if both_ways else [])
            bufs, counts = [], []
            for table, wu, dec in branches:
                buf, n = self._grow_branch(x0, table, wu, dec, lat, inside, steps, scale, check_every)
                bufs.append(buf)
                counts.append(n)
            strands = _assemble(bufs, counts, grid)
        if prune:
            strands = _prune(strands, occupancy, grid, min_points)
        elif min_points > 1:
            strands = strands.filter_by_length(min_points=min_points)
        return strands

    def _check_grow_inputs(self, orientation, occupancy, seeds, grid, steps, step_size, both_ways, dev):
        """:meth:`grow`'s arguments checked -> ``(orientation (D,H,W,3), occupancy (D,H,W),
        seeds (K,3))`` float tensors on ``dev``, ``steps`` and the step in voxels."""
        if not isinstance(grid, HairGrid):
            raise ValueError(f"grid must be a HairGrid, got {type(grid).__name__}")
        steps = int(steps)
        if steps < 0:
            raise ValueError(f"steps must be >= 0, got {steps}")
        step = self.step_size if step_size is None else float(step_size)
        if not (math.isfinite(step) and step > 0):
            raise ValueError(f"step_size must be a positive number of voxels, got {step_size}")
        o = _as_float_tensor(orientation, dev, "orientation")
        if tuple(o.shape) != tuple(grid.shape) + (3,):
            raise ValueError(f"orientation must be {tuple(grid.shape) + (3,)} for {grid}, got {tuple(o.shape)}")
        occ = _as_float_tensor(occupancy, dev, "occupancy")
        if tuple(occ.shape) != tuple(grid.shape):
            raise ValueError(f"occupancy must be {tuple(grid.shape)} for {grid}, got {tuple(occ.shape)}")
        s = _as_float_tensor(seeds, dev, "seeds")
        if s.ndim != 2 or s.shape[1] != 3:
            raise ValueError(f"seeds must be (K, 3) world points, got {tuple(s.shape)}")
        if not bool(torch.isfinite(s).all()):
            raise ValueError("seeds contain NaN or infinite coordinates")
        K = s.shape[0]
        if (steps + 1) * K * 3 * 4 * (2 if both_ways else 1) > _MAX_GROW_BYTES:
            raise ValueError(f"{K} seeds x {steps} steps exceed the growth buffer bound; grow in chunks")
        return o, occ, s, steps, step

    def _grow_branch(self, x0, table, wu, dec, lat, inside, steps: int, scale: float, check_every: int):
        """One growth direction from the seeds ``x0`` (K, 3) (voxel coords) with decoder
        ``dec`` -> ``(buffer (steps+1, K, 3), valid steps (K,))``; a strand stops at its
        first point outside the occupancy, and live strands are compacted every
        ``check_every`` steps (the loop's only host syncs)."""
        K, dev = x0.shape[0], x0.device
        buf = torch.empty(steps + 1, K, 3, device=dev)
        buf[0] = x0
        pos = x0.clone()
        alive = torch.ones(K, dtype=torch.bool, device=dev)
        n = torch.zeros(K, dtype=torch.long, device=dev)
        live = torch.arange(K, device=dev)
        for t in range(1, steps + 1):
            xl = pos[live]
            xn = xl + scale * self._decode(xl, table, wu, dec, lat)
            ok = alive[live] & inside(xn)
            alive[live] = ok
            n[live] += ok.long()
            pos[live] = xn
            buf[t, live] = xn
            if t % check_every == 0 or t == steps:
                live = live[alive[live]]
                if live.numel() == 0:
                    break
        return buf, n


def _occupied_test(occ: torch.Tensor, grid: HairGrid):
    """``inside(x)``: (N,) bool, voxel coords ``x`` (N, 3) whose nearest voxel is in the
    grid and occupied (``occ > 0.5``)."""
    occ_flat = (occ > 0.5).reshape(-1)
    D, H, W = grid.shape
    dims = torch.tensor([W, H, D], device=occ.device)

    def inside(x):
        i = torch.floor(x).long()
        ok = ((i >= 0) & (i < dims)).all(-1)
        i = torch.minimum(torch.clamp(i, min=0), dims - 1)
        return ok & occ_flat[(i[:, 2] * H + i[:, 1]) * W + i[:, 0]]

    return inside


def _assemble(bufs, counts, grid: HairGrid) -> Strands:
    """Growth buffers ``(steps+1, K, 3)`` (voxel coords, row 0 = seeds) and valid step
    counts ``(K,)`` -> root-first world Strands (reversed backward branch + forward)."""
    fwd, nf = bufs[0], counts[0]
    K = fwd.shape[1]
    dev = fwd.device
    if len(bufs) > 1:
        bwd, nb = bufs[1], counts[1]
    else:
        bwd, nb = fwd, torch.zeros_like(nf)
    total_per = nb + 1 + nf
    offsets = torch.cat([torch.zeros(1, dtype=torch.long, device=dev), torch.cumsum(total_per, 0)])
    sid = torch.repeat_interleave(torch.arange(K, device=dev), total_per)
    j = torch.arange(sid.numel(), device=dev) - offsets[sid]
    nbs = nb[sid]
    back = j <= nbs
    pb = bwd[(nbs - j).clamp(min=0), sid]
    pf = fwd[(j - nbs).clamp(min=0), sid]
    pts = torch.where(back[:, None], pb, pf)
    world = grid.voxel_to_world(pts.double()).float()
    return Strands.from_torch(world, offsets)


def _prune(strands: Strands, occupancy, grid: HairGrid, min_points: int) -> Strands:
    from kernels.prune import prune_strands

    occ = occupancy
    if isinstance(occ, np.ndarray):
        occ = torch.from_numpy(np.ascontiguousarray(occ))
    return prune_strands(strands, occ, grid, min_points=min_points)


# ---------------------------------------------------------------------- weights files
def export_weights(model: GrowingNet, path, fp16: bool = True):
    """Write inference weights ``{"format", "version", "config", "state_dict"}`` atomically
    (floating tensors as float16 when ``fp16``); returns the path."""
    from nets.checkpoint import atomic_torch_save, inference_state_dict, unwrap

    model = unwrap(model)
    if not isinstance(model, GrowingNet):
        raise ValueError(f"export_weights needs a GrowingNet, got {type(model).__name__}")
    return atomic_torch_save({"format": WEIGHTS_FORMAT, "version": 1, "config": dict(model.config),
                              "state_dict": inference_state_dict(model, fp16)}, path)


def load_growingnet(path, device=None) -> GrowingNet:
    """Load :func:`export_weights` output or a training checkpoint (``weights_only=True``)."""
    from nets.checkpoint import load_float_state, read_weights_file

    obj = read_weights_file(path, "GrowingNet")
    sd = obj.get("state_dict", obj.get("model"))
    cfg = obj.get("config")
    if not isinstance(sd, dict) or not isinstance(cfg, dict):
        raise ValueError(f"{path}: missing 'state_dict'/'model' or 'config'")
    try:
        model = GrowingNet(local_size=int(cfg["local_size"]), overlap=bool(cfg["overlap"]),
                           step_size=float(cfg["step_size"]))
    except KeyError as exc:
        raise ValueError(f"{path}: config lacks {exc}") from exc
    load_float_state(model, sd, path)
    model.eval()
    return model.to(device if device is not None else "cpu")
