"""Errors raised by the strand file readers and writers."""
from __future__ import annotations

import os


class StrandFileError(ValueError):
    """A strand file cannot be read or written.

    ``str(err)`` is ``"<path>: <problem>"``; ``err.path`` and ``err.problem`` hold the
    parts.
    """

    def __init__(self, path, problem: str):
        self.path = os.fspath(path) if path is not None else "<unknown>"
        self.problem = str(problem)
        super().__init__(f"{self.path}: {self.problem}")


class MissingExtraError(ImportError):
    """An optional dependency (a ``pip install hdhair[extra]``) is not installed."""

    def __init__(self, what: str, extra: str, module: str):
        self.extra = extra
        self.module = module
        super().__init__(f"{what} needs the optional '{extra}' extra (Python module "
                         f"'{module}'): pip install hdhair[{extra}]")


def require_module(name: str, what: str, extra: str):
    """Import and return module ``name`` or raise :class:`MissingExtraError`."""
    import importlib

    try:
        return importlib.import_module(name)
    except ImportError as exc:
        raise MissingExtraError(what, extra, name) from exc


def require_spec(name: str, what: str, extra: str) -> None:
    """MissingExtraError when module ``name`` is not installed (without importing it)."""
    import importlib.util

    try:
        found = importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):
        found = False
    if not found:
        raise MissingExtraError(what, extra, name)
