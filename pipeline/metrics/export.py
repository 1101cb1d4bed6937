"""Export success (HairBench-3D): the strand files a run writes read back as the same strands.

:func:`export_check` writes ``strands`` in each format with
:func:`pipeline.io.formats.save_strands`, reads every file back with
:func:`pipeline.io.formats.load_strands` and calls a format a success when the file reads,
holds the same number of strands with the same point counts, and every point lies within
``atol_m`` metres of the written one (the formats store float32; ``.abc`` stores
centimetres). Formats whose optional extra is missing are reported as skipped, not failed.
Blender import is not checked here (no Blender import helper exists in :mod:`pipeline.io`).
"""
from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Dict, Optional, Sequence

import numpy as np

from kernels.strands import Strands

#: the main job's default formats plus the optional ones
EXPORT_FORMATS = ("data", "hair", "ply", "obj", "npz", "usda", "usdc", "abc")
#: largest point error accepted after a round trip, metres
ATOL_M = 1e-5


def _compare(written: Strands, read: Strands, atol_m: float) -> Optional[str]:
    """None when equal within ``atol_m``, else what differs."""
    if read.num_strands != written.num_strands:
        return f"{read.num_strands} strands read back, {written.num_strands} written"
    if not np.array_equal(read.counts, written.counts):
        bad = int(np.flatnonzero(read.counts != written.counts)[0])
        return f"strand {bad} has {read.counts[bad]} points read back, {written.counts[bad]} written"
    if written.num_points:
        err = float(np.abs(read.points.astype(np.float64) - written.points.astype(np.float64)).max())
        if not err <= atol_m:
            return f"points differ by up to {err:.3g} m (tolerance {atol_m:g} m)"
    return None


def export_check(strands: Strands, formats: Sequence[str] = EXPORT_FORMATS, out_dir=None,
                 atol_m: float = ATOL_M) -> Dict:
    """Write, read back and compare ``strands`` in every format.

    Returns ``{"formats": {fmt: {"ok": bool, "error": str or None, "bytes": int} or
    {"skipped": reason}}, "checked": n, "succeeded": n, "success": share in [0, 1] of the
    checked formats, "blender": str}``. ``out_dir`` (default a temporary folder, removed)
    receives the files ``strands.<fmt>``."""
    from pipeline.io.errors import MissingExtraError
    from pipeline.io.formats import load_strands, save_strands

    res: Dict[str, Dict] = {}
    with tempfile.TemporaryDirectory(prefix="hdhair-export-") as tmp:
        base = Path(out_dir) if out_dir is not None else Path(tmp)
        base.mkdir(parents=True, exist_ok=True)
        for f in formats:
            p = base / f"strands.{f}"
            try:
                save_strands(strands, p)
            except MissingExtraError as e:
                res[f] = {"skipped": str(e)}
                continue
            except Exception as e:  # a writer failing is an export failure, recorded
                res[f] = {"ok": False, "error": f"write: {type(e).__name__}: {e}", "bytes": 0}
                continue
            try:
                err = _compare(strands, load_strands(p), atol_m)
            except Exception as e:
                err = f"read back: {type(e).__name__}: {e}"
            res[f] = {"ok": err is None, "error": err, "bytes": p.stat().st_size}
    checked = [v for v in res.values() if "ok" in v]
    ok = sum(v["ok"] for v in checked)
    return {"formats": res, "checked": len(checked), "succeeded": int(ok),
            "success": ok / len(checked) if checked else 0.0,
            "blender": "not checked: pipeline.io has no Blender import helper"}
