"""Optional extras in the tests: skip with the reason when one is missing, fail instead when
``HDHAIR_REQUIRE_EXTRAS=1`` (CI installs every extra and sets it, so nothing is skipped
there by accident).

- :func:`need_module` for Python extras (``pxr`` from ``[usd]``, ``alembic`` from
  ``[alembic]``, ``bpy`` from ``[dcc]``);
- :func:`need_program` for programs (Debian's ``chromium``);
- tests that reach an extra through the project's own code (``MissingExtraError``) are
  skipped the same way by ``conftest.py``.
"""
from __future__ import annotations

import importlib
import os
import shutil

import pytest

REQUIRE = os.environ.get("HDHAIR_REQUIRE_EXTRAS", "") not in ("", "0")


def missing(reason: str):
    """Skip (or, under ``HDHAIR_REQUIRE_EXTRAS=1``, fail) the calling test with ``reason``."""
    if REQUIRE:
        pytest.fail(f"{reason} (HDHAIR_REQUIRE_EXTRAS=1: every extra must be installed)", pytrace=False)
    pytest.skip(reason)


def need_module(name: str, extra: str):
    """The imported module ``name``; skips when it is missing (install ``hdhair[extra]``)."""
    try:
        return importlib.import_module(name)
    except ImportError:
        missing(f"needs the optional extra [{extra}] (module {name}): pip install -e \".[{extra}]\"")


def need_program(name: str, package: str) -> str:
    """The path of program ``name``; skips when it is not on PATH (Debian package ``package``)."""
    path = shutil.which(name)
    if path is None:
        missing(f"needs the program {name}: apt-get install {package}")
    return path
