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
import importlib
import os

#: OpenMP worker threads (torch's intra-op pool, MKL) sleep when a parallel region ends
#: instead of spinning for the next one. A job runs thousands of small regions (the growth
#: loop's per-step ops); with spinning workers, every other process on the machine (and
#: this one's own Warp and numpy work) loses the cores they spin on, and a region waits for
#: a worker the scheduler took away: on a 2-core machine with two other busy processes the
#: whole job took 3x longer. Only a default (an ``OMP_WAIT_POLICY`` of the caller wins) and
#: only when ``pipeline`` is imported before torch (``hdhair``, ``python -m pipeline.cli``).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

#: public name -> the module that defines it, imported on first use (PEP 562), so that
#: ``import pipeline.cli.app`` (``hdhair --help``) does not pull in torch and Warp
_PUBLIC = {"RunError": ".job.run", "RunResult": ".job.run", "run": ".job.run",
           "orientation_map": ".photo.orientation", "HairInputs": ".photo.preprocess",
           "preprocess": ".photo.preprocess"}

__all__ = sorted(_PUBLIC)


def __getattr__(name):
    if name in _PUBLIC:
        return getattr(importlib.import_module(_PUBLIC[name], __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_PUBLIC))
