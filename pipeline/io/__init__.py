"""Strand file formats behind :func:`load_strands` / :func:`save_strands` (by extension).

See :mod:`pipeline.io.formats` for the table of formats and their options. The errors are
imported at once; the readers and writers on first use (PEP 562), so importing the error
types (the CLI does, before any command runs) costs nothing.
"""
import importlib

from .errors import MissingExtraError, StrandFileError

_LAZY = {"FORMATS": ".formats", "format_for": ".formats", "load_strands": ".formats",
         "load_strands_file": ".formats", "save_strands": ".formats", "describe": ".info",
         "format_description": ".info"}

__all__ = ["FORMATS", "MissingExtraError", "StrandFileError", "describe", "format_description",
           "format_for", "load_strands", "load_strands_file", "save_strands"]


def __getattr__(name):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name], __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_LAZY))
