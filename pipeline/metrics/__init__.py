"""Quality metrics on strands and on the photo's orientation map."""
from .image import angle_between_maps, image_angle_error, image_orientation_l1
from .strands import STRAND_THRESHOLDS, strand_fidelity

__all__ = ["STRAND_THRESHOLDS", "angle_between_maps", "image_angle_error", "image_orientation_l1",
           "strand_fidelity"]
