"""Photo fit: the predicted hair field made to follow the photo before strands grow.

IRHairNet's fields are a guess from the photo; this room looks at the photo again:

- :mod:`.columns`: the photo's mask, occluder depth and 2-D direction per voxel column;
- :mod:`.outline`: volume added where the mask shows hair and the field has none (in front of
  the bust, at the depth of the neighbouring hair) and carved where the field shows hair
  outside the mask (never behind the head or body);
- :mod:`.direction`: the visible hair turned to the photo's 2-D direction, the correction
  diffused into the hidden parts;
- :mod:`.length`: directions kept inside the volume, so strands grow to its end;
- :mod:`.roots`: no root on the scalp where the camera sees skin;
- :mod:`.cover` (after growth): branch strands into visible hair no scalp strand reached;
- :mod:`.report`: the measures before and after (the run's ``report.json`` ``fit`` section).

Growth then runs in the fitted volume (strands reach its end: hair that falls to the
shoulders in the photo falls to the shoulders in 3-D). The per-voxel work is in
:mod:`kernels.photo_fit`.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Dict, Optional

import torch

from kernels.grid import HairGrid

from .columns import PhotoColumns, photo_columns
from .direction import fit_direction
from .length import fit_length
from .outline import fit_outline, growth_block
from .roots import SkinRoots


@dataclass
class FitResult:
    """The fitted fields and what the fit did.

    Attributes:
        occupancy: (D, H, W) uint8 fitted occupancy.
        orientation: (D, H, W, 3) float32 fitted world-frame directions (zero where empty).
        added: (D, H, W) bool voxels the outline fit added.
        columns: the :class:`PhotoColumns` used.
        counts: voxels added / carved / set from the photo, columns that needed hair.
        seconds: wall time of the fit.
        growth_block: (D, H, W) bool voxels growth's one-voxel margin must not enter
            (:func:`pipeline.fit.outline.growth_block`), or None without the outline stage.
        skin_roots: :class:`pipeline.fit.roots.SkinRoots`, the scalp points the rooting
            leaves out, or None without the outline stage.
    """

    occupancy: torch.Tensor
    orientation: torch.Tensor
    added: torch.Tensor
    columns: PhotoColumns
    counts: Dict[str, int] = field(default_factory=dict)
    seconds: float = 0.0
    growth_block: Optional[torch.Tensor] = None
    skin_roots: Optional[SkinRoots] = None


def body_voxels(grid: HairGrid, device) -> torch.Tensor:
    """(D, H, W) bool: voxel centres inside the reference bust (never hair)."""
    from pipeline.data.bust import voxel_sdf

    key = (grid.scale, str(device))
    if key not in _body_cache:
        _body_cache[key] = torch.from_numpy(voxel_sdf(grid) < 0).to(device)
    return _body_cache[key]


_body_cache: Dict = {}


def fit_fields(occupancy: torch.Tensor, orientation: torch.Tensor, inputs, grid: HairGrid, *,
               outline: bool = True, direction: bool = True, length: bool = True) -> FitResult:
    """Fit predicted fields to the photo of ``inputs``
    (:class:`pipeline.photo.preprocess.HairInputs`).

    Args:
        occupancy: (D, H, W) uint8 occupancy on the CPU or a CUDA device.
        orientation: (D, H, W, 3) float32 world-frame unit directions, same device.
        grid: the fields' :class:`HairGrid`.
        outline / direction / length: the three stages (all on by default).
    Returns:
        :class:`FitResult` on the fields' device.
    """
    t0 = time.perf_counter()
    if tuple(occupancy.shape) != tuple(grid.shape) or tuple(orientation.shape) != tuple(grid.shape) + (3,):
        raise ValueError(f"fields must be {grid.shape} and {grid.shape + (3,)}, got "
                         f"{tuple(occupancy.shape)} and {tuple(orientation.shape)}")
    cols = photo_columns(inputs, grid)
    occ = (occupancy != 0).to(torch.uint8).contiguous()
    ori = orientation.to(torch.float32).contiguous()
    counts: Dict[str, int] = {}
    added = torch.zeros(occ.shape, dtype=torch.bool, device=occ.device)
    block, skin = None, None
    if outline:
        occ, ori, added, c = fit_outline(occ, ori, cols, body_voxels(grid, occ.device), grid)
        counts.update(c)
        block = torch.from_numpy(growth_block(cols, grid)).to(occ.device)
        skin = SkinRoots.of(inputs)
    if direction:
        ori, c = fit_direction(ori, occ, cols)
        counts.update(c)
    if length:
        ori = fit_length(ori, occ)
    return FitResult(occ, ori, added, cols, counts, time.perf_counter() - t0, block, skin)


__all__ = ["FitResult", "PhotoColumns", "SkinRoots", "fit_fields", "photo_columns", "body_voxels"]
