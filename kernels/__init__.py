"""Geometry layer: the hair grid, the strand container and the Warp kernels.

``kernels`` imports neither ``nets`` nor ``pipeline``.
"""
from .grid import HairGrid
from .strands import Strands, StrandsError

__all__ = ["HairGrid", "Strands", "StrandsError"]
