"""Root fit: no root where the camera sees skin.

The roots of a run cover the reference scalp wherever the hair volume reaches it, and that
scalp runs lower than many people's hairline. A root the camera sees (it lies on the bust's
front surface at its pixel, within :data:`VISIBLE_TOL_VOXELS`) on a pixel the mask calls
not hair sits on bare skin: the forehead under the hairline, the temples, a bald crown. Its
strand starts there, so the hair shows where the photo shows skin (on real portraits a band
along the hairline; the field itself is carved there, the strands' first centimetres are
not). :class:`SkinRoots` tells those scalp points apart, and the rooting leaves them out
before it chooses the roots (:func:`pipeline.groom.scalp.covered_scalp_roots`
``exclude=``), so the run keeps its strand count.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kernels.grid import HairGrid

#: voxels (x1 grid) a root may lie behind the bust's front depth at its pixel and still
#: count as seen by the camera (roots sit on the surface the depth map was made from)
VISIBLE_TOL_VOXELS = 1.0


@dataclass
class SkinRoots:
    """The photo's skin as the rooting sees it; call it on (N, 3) world points -> (N,) bool,
    True where a point would be a root on visible skin.

    The rule is the tip trim's (:func:`kernels.photo_trim.on_skin`), with a tolerance of
    :data:`VISIBLE_TOL_VOXELS`.

    Attributes:
        mask: (S, S) bool hair mask in the grid's image frame.
        depth: (S, S) float32 bust front depth there, voxel units of the x1 grid (vz).
    """

    mask: np.ndarray
    depth: np.ndarray

    @classmethod
    def of(cls, inputs) -> "SkinRoots":
        """From preprocessed inputs (:class:`pipeline.photo.preprocess.HairInputs`)."""
        return cls(np.asarray(inputs.mask_256, bool), np.asarray(inputs.bust_depth_256, np.float32))

    def __call__(self, points) -> np.ndarray:
        from kernels.photo_trim import on_skin

        p = np.asarray(points, np.float32).reshape(-1, 3)
        return on_skin(p, ~self.mask, self.depth, HairGrid.default(), tol=VISIBLE_TOL_VOXELS).numpy()
