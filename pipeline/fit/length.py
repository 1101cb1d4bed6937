"""Length fit: directions that keep strands inside the fitted volume to its end.

Both growers stop a strand where it leaves the volume (the field fades there). IRHairNet's
directions cross the thin hair layer at a slant, so strands used to end a few centimetres
from the root, long before the volume does (on real photos nearly every strand ended on a
faded field, not at a turn or the volume's end). Here the part of every direction that
points out of the volume is removed near its boundary
(:func:`kernels.photo_fit.contain_directions`): strands slide along the layer and end
where it ends, so hair that falls to the shoulders in the photo falls to the shoulders in
3-D. A direction pointing straight out (the end of the hair) is cleared, which ends growth
there. The front boundary's outward part is the depth component, so the projections the
direction fit set are kept.
"""
from __future__ import annotations

import torch

from kernels.photo_fit import contain_directions

#: half-width (voxels) of the window that finds the volume's boundary
RADIUS = 2
#: directions keeping less than this after the outward part is removed are cleared
MIN_LENGTH = 0.25


def fit_length(orientation: torch.Tensor, occupancy: torch.Tensor, radius: int = RADIUS,
               min_length: float = MIN_LENGTH) -> torch.Tensor:
    """(D, H, W, 3) float32 directions that stay inside ``occupancy`` (module docstring)."""
    return contain_directions(orientation, occupancy, radius * 1, min_length)
