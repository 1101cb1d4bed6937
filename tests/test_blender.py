"""Blender (``bpy`` 5.0.1, extra [dcc]) is the judge of every export: each written
``.abc``, ``.usda``, ``.usdc``, ``.ply``, ``.obj`` and ``.glb`` is imported with Blender's
own importer (in a subprocess, a factory-fresh scene per file) and what Blender built is
compared with the strands written: curve or edge counts, point counts and coordinates
within 0.1 mm after the declared unit scale and axis conversion, plus widths and colours
where Blender reads them.

Blender is Z-up: its Alembic, USD, OBJ and glTF importers turn the files' +y up into +z
up, ``(x, y, z) -> (x, -z, y)``; PLY has no up axis and comes in as it is unless the
importer is told Up Axis Y, Forward Axis -Z (both are checked). Alembic files
are in centimetres and are imported with Scale 0.01 (the import setting docs/outputs.md
names); USD records metersPerUnit = 1.
"""
import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
from extras import need_interpreter, need_module
from scipy.spatial import cKDTree

from kernels.strands import Strands
from pipeline.io.formats import load_strands_file, save_strands

SCRIPT = Path(__file__).with_name("blender_import.py")
TOL = 1e-4  # metres: 0.1 mm
Z_UP = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], np.float64)  # p @ Z_UP = (x, -z, y)
#: case -> (file extension, Blender importer options, axis change, what Blender builds)
CASES = {
    "abc": (".abc", {"scale": 0.01}, Z_UP, "CURVES"),
    "usda": (".usda", {}, Z_UP, "CURVES"),
    "usdc": (".usdc", {}, Z_UP, "CURVES"),
    "ply": (".ply", {}, np.eye(3), "MESH"),  # no up axis in PLY: Blender's defaults keep it as it is
    "ply_y_up": (".ply", {"up_axis": "Y", "forward_axis": "NEGATIVE_Z"}, Z_UP, "MESH"),  # upright
    "obj": (".obj", {}, Z_UP, "MESH"),
    "glb": (".glb", {}, Z_UP, "MESH"),
}
INSTALL = ("python3.11 -m venv .venv-dcc && .venv-dcc/bin/pip install bpy==5.0.1 "
           "(bpy 5.0.1 needs numpy<2, so it gets its own environment)")


def _hair(seed=5, n=300):
    """Random-walk strands of 2..40 points around the head, with per-strand colours in
    8-bit steps and per-point widths."""
    rng = np.random.default_rng(seed)
    counts = rng.integers(2, 41, n)
    roots = rng.normal(0, 0.08, (n, 3)) + [0, 1.65, 0]
    steps = rng.normal(0, 0.004, (int(counts.sum()), 3)) + [0, -0.003, 0.001]
    sid, start = np.repeat(np.arange(n), counts), np.cumsum(counts) - counts
    walk = np.cumsum(steps, axis=0)
    pts = roots[sid] + walk - (walk[start] - steps[start])[sid]  # each strand walks from its root
    s = Strands.from_lengths(pts.astype(np.float32), counts)
    assert cKDTree(s.points).query(s.points, k=2)[0][:, 1].min() > 2 * TOL  # nearest match is unique
    attrs = {"widths": rng.uniform(4e-5, 1.2e-4, s.num_points).astype(np.float32),
             "color": (rng.integers(0, 256, (n, 3)) / 255.0).astype(np.float32),
             "guide": rng.random(n) < 0.1, "group_id": rng.integers(0, 3, n).astype(np.int32)}
    return s, attrs


def _run_blender(py, jobs, d):
    (d / "jobs.json").write_text(json.dumps(jobs))
    env = dict(os.environ, PYTHONNOUSERSITE="1")
    env.pop("PYTHONPATH", None)
    r = subprocess.run([py, str(SCRIPT), str(d / "jobs.json")], capture_output=True, text=True, timeout=900,
                       env=env)
    assert r.returncode == 0, f"Blender subprocess failed:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"


def _objects(npz_path):
    z = np.load(npz_path)
    objs = {}
    for key in z.files:
        name, field = key.rsplit("/", 1)
        objs.setdefault(name, {})[field] = z[key]
    return objs


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    """(strands, attrs, {case: {object name: {key: array}}}) from one Blender subprocess."""
    need_module("pxr", "usd")
    need_module("alembic3d", "alembic")
    py = need_interpreter("bpy", "dcc", "HDHAIR_DCC_PYTHON", INSTALL)
    d = tmp_path_factory.mktemp("blender")
    s, attrs = _hair()
    jobs = []
    for case, (ext, kwargs, _, _) in CASES.items():
        if not (d / f"hair{ext}").exists():
            save_strands(s, d / f"hair{ext}", **attrs)
        jobs.append({"file": str(d / f"hair{ext}"), "out": str(d / f"blender_{case}.npz"), "kwargs": kwargs})
    _run_blender(py, jobs, d)
    return s, attrs, {case: _objects(d / f"blender_{case}.npz") for case in CASES}


def _only(objs, kind):
    found = [o for o in objs.values() if str(o["type"]) == kind]
    assert len(found) == 1, f"expected one {kind} object, Blender built {[str(o['type']) for o in objs.values()]}"
    return found[0]


@pytest.mark.parametrize("case", sorted(CASES))
def test_blender_reads_the_strands(imported, case):
    s, attrs, out = imported
    ext, _, axes, kind = CASES[case]
    obj = _only(out[case], kind)
    want = s.points.astype(np.float64) @ axes
    got = obj["points"]
    assert len(got) == s.num_points
    if kind == "CURVES":
        assert np.array_equal(obj["offsets"], s.offsets), "curve count or points per curve differ"
        err = np.abs(got - want).max()
        assert err < TOL, f"max coordinate error {err * 1e3:.4f} mm"
        # Blender's radius is half the width, in object space (scaled by the object's matrix)
        np.testing.assert_allclose(obj["radius"] * 2 * obj["scale"], attrs["widths"], rtol=1e-5, atol=1e-9)
        return
    assert int(obj["faces"]) == 0
    dist, idx = cKDTree(got).query(want)
    assert dist.max() < TOL, f"max coordinate error {dist.max() * 1e3:.4f} mm"
    assert len(np.unique(idx)) == s.num_points  # one Blender vertex per point written
    seg = np.nonzero(s.segment_mask())[0]
    ours = {tuple(sorted(p)) for p in np.stack([idx[seg], idx[seg + 1]], axis=1).tolist()}
    theirs = {tuple(sorted(p)) for p in obj["edges"].tolist()}
    assert len(obj["edges"]) == len(seg) and theirs == ours, "edges are not the strands' segments"
    if ext in (".ply", ".glb"):  # vertex colours: PLY 8-bit sRGB, glTF linear float
        rgb = obj["color_srgb"][idx, :3]
        np.testing.assert_allclose(rgb, np.repeat(attrs["color"], s.counts, axis=0), atol=1.5e-3)


# ---------------------------------------------------------------- files Blender writes

@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """Hair curves built in Blender under a rotated, scaled, moved object and written by
    Blender's Alembic and USD exporters (polylines, and Catmull-Rom curves)."""
    need_module("pxr", "usd")
    need_module("alembic3d", "alembic")
    py = need_interpreter("bpy", "dcc", "HDHAIR_DCC_PYTHON", INSTALL)
    d = tmp_path_factory.mktemp("blender_export")
    s, _ = _hair(seed=8, n=60)
    np.savez(d / "local.npz", points=(s.points - [0, 1.65, 0]).astype(np.float32), offsets=s.offsets)
    xf = {"location": [0.05, -0.2, 1.4], "rotation": [0.3, -0.5, 1.1], "scale": [1.5, 1.5, 1.5]}
    jobs = [dict(xf, export=[str(d / "poly.abc"), str(d / "poly.usda"), str(d / "poly.usdc")],
                 strands=str(d / "local.npz"), curve_type="POLY", out=str(d / "poly.npz")),
            dict(xf, export=[str(d / "cr.abc"), str(d / "cr.usda")], strands=str(d / "local.npz"),
                 curve_type="CATMULL_ROM", out=str(d / "cr.npz"))]
    _run_blender(py, jobs, d)
    return d, s, _only(_objects(d / "poly.npz"), "CURVES")


@pytest.mark.parametrize("name", ["poly.abc", "poly.usda", "poly.usdc"])
def test_blender_written_files_read_with_their_transforms(exported, name):
    """Blender's world (Z up, metres) is our world turned to +y up: (x, y, z) -> (x, z, -y)."""
    d, s, blender = exported
    with pytest.warns(UserWarning, match="records no units") if name.endswith(".abc") else _no_warning():
        back, attrs = load_strands_file(d / name)
    assert np.array_equal(back.offsets, s.offsets)
    want = blender["points"] @ Z_UP.T  # Z_UP maps y-up -> z-up; its transpose maps back
    err = np.abs(back.points - want).max()
    assert err < TOL, f"max coordinate error {err * 1e3:.4f} mm"
    assert attrs["units"] == "m" and attrs["units_source"] == ("default" if name.endswith(".abc") else "file")


@pytest.mark.filterwarnings("ignore:.*records no units")
@pytest.mark.parametrize("name", ["cr.abc", "cr.usda"])
def test_blender_catmull_rom_curves_read_at_their_control_points(exported, name):
    """Blender writes Catmull-Rom hair as linear (Alembic) or pinned cubic (USD) curves
    with a Catmull-Rom basis; they pass through their control points, which are read as
    the polyline, and a warning says so."""
    d, s, blender = exported
    with pytest.warns(UserWarning, match="Catmull-Rom"):
        back, _ = load_strands_file(d / name)
    assert np.array_equal(back.offsets, s.offsets)
    assert np.abs(back.points - blender["points"] @ Z_UP.T).max() < TOL


class _no_warning:
    def __enter__(self):
        import warnings

        self._w = warnings.catch_warnings()
        self._w.__enter__()
        warnings.simplefilter("error")

    def __exit__(self, *exc):
        return self._w.__exit__(*exc)
