"""Geometry layer: the hair grid, the strand container and the Warp kernels.

``kernels`` imports neither ``nets`` nor ``pipeline``. Kernel families live in their own
modules (``voxelize``, ``fill``, ``sampling``, ``trace``, ``prune``, ``raster``, ``field``,
``match``); import them directly, e.g. ``from kernels.trace import trace_strands``.
"""
try:  # the grid and strand types work without Warp (e.g. a training-only machine)
    import warp as _wp
except ImportError:  # pragma: no cover
    _wp = None
else:
    # Quiet Warp before anything initialises it (module-load and init banners).
    _wp.config.quiet = True
    if hasattr(_wp, "LOG_WARNING"):
        _wp.config.log_level = _wp.LOG_WARNING

from .grid import HairGrid  # noqa: E402
from .strands import Strands, StrandsError  # noqa: E402

__all__ = ["HairGrid", "Strands", "StrandsError"]
