"""Helpers the benchmark scripts share: the machine's description and comma-list options.

Imported as ``bench.common`` once a script has put the repository root on ``sys.path``.
"""
from __future__ import annotations

import argparse
import pathlib
import platform
from typing import List, Sequence


def cpu_model() -> str:
    """The CPU's model name from ``/proc/cpuinfo`` (``platform.processor()`` elsewhere)."""
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:  # no procfs: fall back below
        pass
    return platform.processor() or "unknown"


def comma_list(text: str, allowed: Sequence[str], what: str) -> List[str]:
    """``"a,b"`` -> ``["a", "b"]``, each one of ``allowed``; else an argparse error naming
    ``what`` and the choices."""
    vals = [x.strip() for x in text.split(",") if x.strip()]
    bad = [v for v in vals if v not in allowed]
    if not vals or bad:
        raise argparse.ArgumentTypeError(f"unknown {what} {bad or text!r}; choose from {list(allowed)}")
    return vals
