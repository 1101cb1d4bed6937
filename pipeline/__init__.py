"""User-facing flows: photo preprocessing, training data, the main job, CLI.

``pipeline.run(image, ...)`` is the Python API of the main job; ``pipeline.preprocess``
and ``pipeline.orientation_map`` expose the photo -> network-input stage.
(The functions deliberately shadow their submodules' names: import submodules with
``from pipeline.run import ...``.)
"""
from .orientation import orientation_map
from .preprocess import HairInputs, preprocess
from .run import RunError, RunResult, run

__all__ = ["HairInputs", "RunError", "RunResult", "orientation_map", "preprocess", "run"]
