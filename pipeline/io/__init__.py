"""Strand file formats behind :func:`load_strands` / :func:`save_strands` (by extension).

See :mod:`pipeline.io.formats` for the table of formats and their options.
"""
from .errors import MissingExtraError, StrandFileError
from .formats import FORMATS, format_for, load_strands, load_strands_file, save_strands
from .info import describe, format_description

__all__ = ["FORMATS", "MissingExtraError", "StrandFileError", "describe", "format_description",
           "format_for", "load_strands", "load_strands_file", "save_strands"]
