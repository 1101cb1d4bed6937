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


def need_interpreter(module: str, extra: str, env_var: str, install: str) -> str:
    """A Python interpreter that can import ``module`` (for extras that cannot share this
    environment, such as ``bpy``, which needs numpy<2): this one, ``$env_var``, or
    ``.venv-<extra>/bin/python`` in the repository. Skips (fails under
    ``HDHAIR_REQUIRE_EXTRAS=1``) when none can; ``install`` says how to get one."""
    import importlib.util
    import subprocess
    import sys

    if importlib.util.find_spec(module) is not None:
        return sys.executable
    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    for py in (os.environ.get(env_var), os.path.join(repo, f".venv-{extra}", "bin", "python")):
        if py and os.path.exists(py):
            r = subprocess.run([py, "-c", f"import {module}"], capture_output=True, timeout=300)
            if r.returncode == 0:
                return py
    missing(f"needs the optional extra [{extra}] (module {module}) in some interpreter: {install}, "
            f"or set {env_var} to one that has it")


def shared_data(name: str):
    """The folder ``shared/data/NAME`` beside the repository (real photos, other tools'
    files), or ``$HDHAIR_SHARED_DATA/NAME``; tests that need it skip when it is absent."""
    from pathlib import Path

    base = os.environ.get("HDHAIR_SHARED_DATA")
    root = Path(base) if base else Path(__file__).resolve().parents[2] / "shared" / "data"
    return root / name
