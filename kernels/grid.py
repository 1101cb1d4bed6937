"""HairGrid: the one object that holds the hair grid, its frames and every transform.

Conventions (USC-HairSalon / NeuralHDHair world frame, docs/CONVENTIONS.md section 1):

- World: metres, +y up, the face looks toward +z (camera on +z looking toward -z).
- Voxel coordinates ``v = (vx, vy, vz)`` are continuous; voxel ``(ix, iy, iz)`` covers
  ``[ix, ix+1) x [iy, iy+1) x [iz, iz+1)`` and its centre is at ``i + 0.5``.
  ``v = (p - o) * (1, -1, -1) * k / s + (0, H, D)``: vx grows with world x, vy grows
  downward, vz grows away from the camera. ``k`` is the resolution multiplier.
- Fields are stored ``field[iz, iy, ix]`` with shape ``(D, H, W)`` (channels last for
  vector fields: ``(D, H, W, 3)``).
- Trilinear sampling reads values at voxel centres; outside the grid the field is zero.
  In torch this is exactly ``F.grid_sample(..., align_corners=False,
  padding_mode="zeros")`` on the coordinates from :meth:`HairGrid.voxel_to_normalized`.
- Image frame: an orthographic front view (camera on +z) whose square covers the grid's
  x-y extent. Pixel ``(px, py)`` (column, row; row grows downward) relates to voxel
  coordinates by ``px = vx * N / W``, ``py = vy * N / H``; pixel ``j`` covers
  ``[j, j+1)``. Image depth is ``vz`` (voxel units, grows away from the camera).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Union

import numpy as np

try:  # torch is a hard dependency of the project, but keep the grid importable alone
    import torch
except ImportError:  # pragma: no cover
    torch = None

ArrayLike = Union[np.ndarray, "torch.Tensor"]

#: USC-HairSalon grid parameters (metres).
BASE_VOXEL_SIZE = 0.00567194
BASE_ORIGIN = (-0.3700396, 1.22352, -0.261034)
BASE_SHAPE = (96, 128, 128)  # (D, H, W) at resolution multiplier 1
IMAGE_SIZES = (256, 512, 1024)
_AXIS_SIGN = (1.0, -1.0, -1.0)


def _is_torch(x) -> bool:
    return torch is not None and isinstance(x, torch.Tensor)


def _consts(x, values):
    """Return ``values`` as an array/tensor broadcastable against ``x`` (same lib, device)."""
    if _is_torch(x):
        dtype = x.dtype if x.is_floating_point() else torch.float32
        return torch.tensor(values, dtype=dtype, device=x.device)
    dtype = x.dtype if np.issubdtype(np.asarray(x).dtype, np.floating) else np.float64
    return np.asarray(values, dtype=dtype)


def _as_float(x):
    if _is_torch(x):
        return x if x.is_floating_point() else x.float()
    x = np.asarray(x)
    return x if np.issubdtype(x.dtype, np.floating) else x.astype(np.float64)


@dataclass(frozen=True)
class HairGrid:
    """The hair grid at a resolution multiplier ``scale`` (1, 2 or 4).

    Attributes:
        scale: resolution multiplier; the voxel size is ``BASE_VOXEL_SIZE / scale``.
    """

    scale: int = 1

    def __post_init__(self):
        if self.scale not in (1, 2, 4):
            raise ValueError(f"HairGrid scale must be 1, 2 or 4, got {self.scale!r}")

    # ------------------------------------------------------------------ construction
    @classmethod
    def default(cls) -> "HairGrid":
        """The 96x128x128 USC-HairSalon grid."""
        return cls(1)

    def at_scale(self, scale: int) -> "HairGrid":
        """The same world box at another resolution multiplier."""
        return HairGrid(scale)

    # ------------------------------------------------------------------ geometry
    @property
    def voxel_size(self) -> float:
        """Edge length of one voxel in metres."""
        return BASE_VOXEL_SIZE / self.scale

    @property
    def origin(self) -> np.ndarray:
        """World position (3,) of the box corner with minimum x, y and z."""
        return np.asarray(BASE_ORIGIN, dtype=np.float64)

    @property
    def shape(self) -> tuple:
        """Field shape ``(D, H, W)``."""
        d, h, w = BASE_SHAPE
        return (d * self.scale, h * self.scale, w * self.scale)

    @property
    def D(self) -> int:
        return self.shape[0]

    @property
    def H(self) -> int:
        return self.shape[1]

    @property
    def W(self) -> int:
        return self.shape[2]

    @property
    def extent(self) -> np.ndarray:
        """World-space size (3,) of the box along x, y, z in metres."""
        d, h, w = BASE_SHAPE
        return np.array([w, h, d], dtype=np.float64) * BASE_VOXEL_SIZE

    @property
    def bounds(self) -> np.ndarray:
        """World box ``[[xmin, ymin, zmin], [xmax, ymax, zmax]]`` (2, 3)."""
        return np.stack([self.origin, self.origin + self.extent])

    # ------------------------------------------------------------------ world <-> voxel
    def world_to_voxel(self, p: ArrayLike) -> ArrayLike:
        """World points (..., 3) in metres -> continuous voxel coordinates (..., 3)."""
        p = _as_float(p)
        o = _consts(p, self.origin)
        sign = _consts(p, _AXIS_SIGN)
        off = _consts(p, (0.0, float(self.H), float(self.D)))
        return (p - o) * sign / self.voxel_size + off

    def voxel_to_world(self, v: ArrayLike) -> ArrayLike:
        """Continuous voxel coordinates (..., 3) -> world points (..., 3) in metres."""
        v = _as_float(v)
        o = _consts(v, self.origin)
        sign = _consts(v, _AXIS_SIGN)
        off = _consts(v, (0.0, float(self.H), float(self.D)))
        return (v - off) * self.voxel_size * sign + o

    def voxel_centers(self) -> np.ndarray:
        """World positions of all voxel centres, (D, H, W, 3) float32."""
        d, h, w = self.shape
        iz, iy, ix = np.meshgrid(np.arange(d), np.arange(h), np.arange(w), indexing="ij")
        v = np.stack([ix, iy, iz], axis=-1).astype(np.float64) + 0.5
        return self.voxel_to_world(v).astype(np.float32)

    def voxel_to_normalized(self, v: ArrayLike) -> ArrayLike:
        """Voxel coordinates (..., 3) -> ``[-1, 1]`` coordinates (x, y, z order) for
        ``torch.nn.functional.grid_sample(field_NCDHW, coords, align_corners=False)``."""
        v = _as_float(v)
        size = _consts(v, (float(self.W), float(self.H), float(self.D)))
        return 2.0 * v / size - 1.0

    def world_to_normalized(self, p: ArrayLike) -> ArrayLike:
        """World points (..., 3) -> grid_sample coordinates (see voxel_to_normalized)."""
        return self.voxel_to_normalized(self.world_to_voxel(p))

    def direction_world_to_voxel(self, d: ArrayLike) -> ArrayLike:
        """World direction vectors (..., 3) -> voxel-frame directions (y and z flipped).

        Unit length is preserved; the map is its own inverse."""
        return _as_float(d) * _consts(_as_float(d), _AXIS_SIGN)

    direction_voxel_to_world = direction_world_to_voxel

    # ------------------------------------------------------------------ bounds checks
    def contains_world(self, p: ArrayLike) -> ArrayLike:
        """Boolean (...,): True where world points lie inside the grid box."""
        return self.contains_voxel(self.world_to_voxel(p))

    def contains_voxel(self, v: ArrayLike) -> ArrayLike:
        """Boolean (...,): True where voxel coordinates lie in ``[0, W) x [0, H) x [0, D)``."""
        hi = (float(self.W), float(self.H), float(self.D))
        if _is_torch(v):
            hi_t = torch.tensor(hi, dtype=v.dtype, device=v.device)
            return ((v >= 0) & (v < hi_t)).all(dim=-1)
        v = np.asarray(v)
        return np.all((v >= 0) & (v < np.asarray(hi)), axis=-1)

    def voxel_index(self, p: ArrayLike) -> ArrayLike:
        """World points (..., 3) -> integer voxel indices (..., 3) as (ix, iy, iz).

        Points outside the grid give indices outside ``[0, W) x [0, H) x [0, D)``."""
        v = self.world_to_voxel(p)
        if _is_torch(v):
            return torch.floor(v).long()
        return np.floor(v).astype(np.int64)

    # ------------------------------------------------------------------ image frame
    def check_image_size(self, size: int) -> int:
        size = int(size)
        if size <= 0 or (size % self.W and self.W % size):
            raise ValueError(f"image size {size} is not commensurate with grid width {self.W}")
        return size

    def pixels_per_voxel(self, size: int) -> float:
        """Pixels per voxel edge for an image of ``size`` x ``size`` pixels."""
        return self.check_image_size(size) / float(self.W)

    def voxel_to_pixel(self, v: ArrayLike, size: int) -> ArrayLike:
        """Voxel coordinates (..., 3) -> (px, py, depth) (..., 3): pixel column, pixel row
        in an image of ``size`` pixels, and depth in voxel units (vz)."""
        v = _as_float(v)
        f = self.pixels_per_voxel(size)
        scale = _consts(v, (f, size / float(self.H), 1.0))
        return v * scale

    def pixel_to_voxel(self, q: ArrayLike, size: int) -> ArrayLike:
        """(px, py, depth) (..., 3) in an image of ``size`` pixels -> voxel coordinates."""
        q = _as_float(q)
        f = self.pixels_per_voxel(size)
        scale = _consts(q, (f, size / float(self.H), 1.0))
        return q / scale

    def world_to_pixel(self, p: ArrayLike, size: int) -> ArrayLike:
        """World points (..., 3) -> (px, py, depth_voxels) (..., 3)."""
        return self.voxel_to_pixel(self.world_to_voxel(p), size)

    def pixel_to_world(self, q: ArrayLike, size: int) -> ArrayLike:
        """(px, py, depth_voxels) (..., 3) -> world points (..., 3)."""
        return self.voxel_to_world(self.pixel_to_voxel(q, size))

    def pixel_size(self, size: int) -> float:
        """Edge length of one pixel in metres for an image of ``size`` pixels."""
        return float(self.extent[0]) / self.check_image_size(size)

    def pixel_centers_world(self, size: int) -> np.ndarray:
        """World (x, y) of every pixel centre, (size, size, 2) float64, rows downward."""
        j = np.arange(size) + 0.5
        px, py = np.meshgrid(j, j, indexing="xy")
        q = np.stack([px, py, np.zeros_like(px)], axis=-1)
        return self.pixel_to_world(q, size)[..., :2]

    def __repr__(self) -> str:
        d, h, w = self.shape
        return f"HairGrid(scale={self.scale}, shape=(D={d}, H={h}, W={w}), voxel={self.voxel_size:.6g} m)"
