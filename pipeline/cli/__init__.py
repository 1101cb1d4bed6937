"""The ``hdhair`` command line: ``main`` parses, one module per command group registers."""
from .app import build_parser, main

__all__ = ["build_parser", "main"]
