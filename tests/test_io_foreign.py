"""Files other tools wrote: hairutil's test files (one 100-strand model in six formats
and a head mesh), Alembic files with parent transforms and without units, cubic curves."""
import warnings

import numpy as np
import pytest
from extras import need_module, shared_data

from kernels.strands import Strands
from pipeline.cli import app as cli
from pipeline.io.errors import StrandFileError
from pipeline.io.formats import load_strands_file

#: hairutil's test files: ``../shared/data/peer-hair`` beside the repository (tests/extras.py)
PEER = shared_data("peer-hair")
BANGS = ["Bangs_100.hair", "Bangs_100.abc", "Bangs_100.bin", "Bangs_100_ascii.ply", "Bangs_100_binary.ply"]


def _peer(name):
    if not (PEER / name).is_file():
        pytest.skip(f"hairutil's test file {name} is not in {PEER} (set HDHAIR_PEER_HAIR)")
    return PEER / name


def _data_reference():
    """Bangs_100.data parsed with struct alone (int32 S; per strand int32 n, n x 3 float32)."""
    import struct

    b = _peer("Bangs_100.data").read_bytes()
    (S,), pos, strands = struct.unpack_from("<i", b, 0), 4, []
    for _ in range(S):
        (n,) = struct.unpack_from("<i", b, pos)
        strands.append(np.array(struct.unpack_from(f"<{3 * n}f", b, pos + 4), np.float32).reshape(n, 3))
        pos += 4 + 12 * n
    return Strands.from_list(strands)


@pytest.mark.parametrize("name", ["Bangs_100.data"] + BANGS)
def test_hairutil_files_hold_the_same_100_strands(name):
    if name.endswith(".abc"):
        need_module("alembic3d", "alembic")
    ref = _data_reference()
    assert ref.num_strands == 100 and ref.num_points == 1165
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        s, attrs = load_strands_file(_peer(name))
    assert np.array_equal(s.offsets, ref.offsets)
    assert np.array_equal(s.points, ref.points)  # same unit (the files record none): bit-exact
    assert attrs["units"] == "m" and attrs["units_source"] == "default"
    if name.endswith(".abc"):  # the default is said, with a hint from the hair's size (220 units tall)
        assert any("records no units" in str(w.message) and "millimetres" in str(w.message) for w in caught)
    if name.endswith(".ply"):  # hairutil writes one colour per strand
        assert attrs["color"].shape == (100, 3)


@pytest.mark.parametrize("name", ["Bangs_100.abc", "Bangs_100.bin", "Bangs_100_binary.ply"])
def test_units_option_scales_files_without_units(name):
    if name.endswith(".abc"):
        need_module("alembic3d", "alembic")
    ref = _data_reference()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "assumed" warning once the unit is given
        s, attrs = load_strands_file(_peer(name), units="mm")
    assert attrs["units"] == "mm" and attrs["units_source"] == "option"
    np.testing.assert_allclose(s.points, ref.points / 1000, rtol=1e-6)


def test_head_mesh_is_refused():
    with pytest.raises(StrandFileError, match="surface mesh .*7694 faces.*not hair strands"):
        load_strands_file(_peer("Bangs_head.ply"))


def test_info_says_which_unit_was_assumed(capsys):
    need_module("alembic3d", "alembic")
    assert cli.main(["info", str(_peer("Bangs_100.abc"))]) == 0
    out = capsys.readouterr().out
    assert "strands: 100  points: 1165" in out
    assert "units: m (default: the file records none; set it with --units)" in out
    assert "note: " in out and "millimetres" in out
    assert cli.main(["info", str(_peer("Bangs_100.abc")), "--units", "mm", "--json"]) == 0
    import json

    d = json.loads(capsys.readouterr().out)
    assert d["units"] == "mm" and d["units_source"] == "option" and d["notes"] == []
    assert 0.15 < d["bbox"]["max"][1] - d["bbox"]["min"][1] < 0.3  # the bangs are ~22 cm tall


# ---------------------------------------------------------------- Alembic written here by hand

def _write_abc(path, xforms, pts, counts, ctype="kLinear", basis="kNoBasis", units=None):
    """An archive /x0/x1/.../curves with the given 4x4 row-vector matrices."""
    import imath
    from alembic3d import Abc
    from alembic3d import AbcGeom as G

    arch = Abc.OArchive(str(path))
    parent, keep = arch.getTop(), []
    for i, m in enumerate(xforms):
        x = G.OXform(parent, f"x{i}")
        smp = G.XformSample()
        smp.setMatrix(imath.M44d(*[float(v) for v in np.asarray(m, np.float64).reshape(-1)]))
        x.getSchema().set(smp)
        keep.append(x)
        parent = x
    c = G.OCurves(parent, "curves")
    c.getSchema().set(G.OCurvesSchemaSample(
        imath.V3fArrayFromBuffer(np.ascontiguousarray(pts, np.float32)),
        imath.IntArrayFromBuffer(np.ascontiguousarray(counts, np.int32)),
        getattr(G.CurveType, ctype), G.CurvePeriodicity.kNonPeriodic, G.OFloatGeomParamSample(),
        G.OV2fGeomParamSample(), G.ON3fGeomParamSample(), getattr(G.BasisType, basis)))
    if units:
        Abc.OStringProperty(c.getSchema().getUserProperties(), "hdhair_units").setValue(units)
    del c, keep, parent, arch


def _trs(scale, angle, axis, t):
    """Row-vector 4x4: scale, then rotate by ``angle`` about ``axis``, then translate."""
    axis = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    R = np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K  # column-vector rotation
    m = np.eye(4)
    m[:3, :3] = (R * scale).T
    m[3, :3] = t
    return m


def test_alembic_parent_transforms_and_units(tmp_path):
    need_module("alembic3d", "alembic")
    rng = np.random.default_rng(2)
    counts = np.array([3, 5, 2])
    pts = rng.normal(size=(10, 3))
    A, B = _trs(2.0, 0.7, (1, 2, 3), (1, -2, 0.5)), _trs(0.5, -1.2, (0, 1, 0), (0, 3, 0))
    _write_abc(tmp_path / "t.abc", [A, B], pts, counts, units="cm")
    s, attrs = load_strands_file(tmp_path / "t.abc")
    # reference: child first, then parent, column-vector form, then centimetres -> metres
    ref = []
    for p in pts:
        q = p.copy()
        for m in (B, A):
            q = m[:3, :3].T @ q + m[3, :3]
        ref.append(q / 100)
    assert s.counts.tolist() == counts.tolist()
    np.testing.assert_allclose(s.points, np.array(ref), rtol=1e-5, atol=1e-6)
    assert attrs["units"] == "cm" and attrs["units_source"] == "file"


def test_alembic_cubic_curves_are_refused(tmp_path):
    need_module("alembic3d", "alembic")
    pts = np.arange(24, dtype=np.float32).reshape(8, 3)
    _write_abc(tmp_path / "b.abc", [], pts, [4, 4], ctype="kCubic", basis="kBsplineBasis")
    with pytest.raises(StrandFileError, match="cubic curves with basis Bspline"):
        load_strands_file(tmp_path / "b.abc", units="m")
    # a linear curve that carries a Bezier basis (the old writer's files) is read, with a warning
    _write_abc(tmp_path / "l.abc", [], pts, [4, 4], ctype="kLinear", basis="kBezierBasis", units="m")
    with pytest.warns(UserWarning, match="Bezier basis"):
        s, _ = load_strands_file(tmp_path / "l.abc")
    assert np.array_equal(s.points, pts)


def test_usd_cubic_curves_and_missing_units(tmp_path):
    need_module("pxr", "usd")
    from pxr import Usd, UsdGeom, Vt

    def stage(path, ctype, basis, wrap, mpu=None):
        st = Usd.Stage.CreateNew(str(path))
        if mpu is not None:
            UsdGeom.SetStageMetersPerUnit(st, mpu)
        c = UsdGeom.BasisCurves.Define(st, "/c")
        c.CreateTypeAttr(ctype)
        c.CreateBasisAttr(basis)
        c.CreateWrapAttr(wrap)
        c.CreateCurveVertexCountsAttr(Vt.IntArray([4]))
        c.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.arange(12, dtype=np.float32).reshape(4, 3)))
        st.Save()

    stage(tmp_path / "b.usda", "cubic", "bspline", "nonperiodic", 1.0)
    with pytest.raises(StrandFileError, match="cubic nonperiodic curves with basis bspline"):
        load_strands_file(tmp_path / "b.usda")
    stage(tmp_path / "u.usda", "linear", "bezier", "nonperiodic")  # no metersPerUnit: USD's cm
    s, attrs = load_strands_file(tmp_path / "u.usda")
    assert attrs["units_source"] == "default" and attrs["units"] == "cm"
    np.testing.assert_allclose(s.points, np.arange(12).reshape(4, 3) / 100, rtol=1e-6)
    s, attrs = load_strands_file(tmp_path / "u.usda", units="m")
    assert attrs["units_source"] == "option" and np.array_equal(s.points, np.arange(12).reshape(4, 3))
