"""User-facing flows, one subpackage per room:

- ``photo/``: photo preprocessing (face, hair mask, orientation, luminance, debug sheet);
- ``data/``: training data (reference bust, procedural styles, samples, dataset);
- ``job/``: the main job, previews and report;
- ``metrics/``: strand and photo quality metrics;
- ``io/``: strand file formats;
- ``cli/``: the ``hdhair`` command line.

The public face: ``pipeline.run(image, ...)`` (the main job), ``pipeline.preprocess`` and
``pipeline.orientation_map`` (photo -> network inputs), ``pipeline.io.load_strands`` /
``save_strands``.
"""
from .job.run import RunError, RunResult, run
from .photo.orientation import orientation_map
from .photo.preprocess import HairInputs, preprocess

__all__ = ["HairInputs", "RunError", "RunResult", "orientation_map", "preprocess", "run"]
