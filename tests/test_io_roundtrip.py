"""Round trips for every strand format, plus byte-level checks of the .data and .hair
writers against independent struct-based parsers of the published layouts."""
import os
import struct

import numpy as np
import pytest
from extras import need_module

from kernels.grid import HairGrid
from kernels.strands import Strands
from pipeline.io import cem_hair, npz, polyline, usc_data
from pipeline.io.formats import FORMATS, load_strands, load_strands_file, save_strands
from pipeline.io.info import describe

ALL_EXT = [".data", ".bin", ".glb", ".hair", ".ply", ".obj", ".npz", ".usda", ".usdc", ".usd", ".abc"]
BINARY_EXACT = [".data", ".bin", ".glb", ".hair", ".ply", ".npz", ".usdc", ".usd"]


def _mixed(seed=0, n=60):
    """Varying lengths (1..120 points, several 1-point strands), world-ish coordinates."""
    rng = np.random.default_rng(seed)
    counts = rng.integers(1, 121, n)
    counts[[0, 7, n - 1]] = 1
    pts = (rng.normal(size=(int(counts.sum()), 3)) * [0.1, 0.2, 0.1] + [0, 1.6, 0]).astype(np.float32)
    return Strands.from_lengths(pts, counts)


@pytest.fixture(scope="module")
def mixed():
    return _mixed()


@pytest.fixture(scope="module")
def big():
    rng = np.random.default_rng(1)
    counts = rng.integers(90, 111, 10_000)
    counts[::997] = 1
    pts = rng.normal(size=(int(counts.sum()), 3)).astype(np.float32)
    return Strands.from_lengths(pts, counts)


@pytest.mark.parametrize("ext", ALL_EXT)
def test_roundtrip_mixed(tmp_path, mixed, ext):
    path = tmp_path / f"s{ext}"
    save_strands(mixed, path)
    back = load_strands(path)
    assert np.array_equal(back.offsets, mixed.offsets)
    if ext == ".abc":  # centimetres by default: x100 then /100 in float32, <= 1 ulp
        np.testing.assert_allclose(back.points, mixed.points, rtol=2e-7, atol=1e-7)
    else:  # binary is bit-exact; text uses %.9g, which round-trips float32 exactly
        assert np.array_equal(back.points, mixed.points)
    assert not [f for f in os.listdir(tmp_path) if f != path.name]  # no temp files left


@pytest.mark.parametrize("ext", BINARY_EXACT)
def test_roundtrip_10k_strands(tmp_path, big, ext):
    path = tmp_path / f"big{ext}"
    save_strands(big, path)
    back = load_strands(path)
    assert back.num_strands == 10_000 and back.equals(big)


def test_zero_point_strands_where_representable(tmp_path):
    s = Strands.from_list([np.ones((2, 3)), np.zeros((0, 3)), np.full((1, 3), 2.0)])
    for ext in (".data", ".npz", ".usda"):
        save_strands(s, tmp_path / f"z{ext}")
        assert load_strands(tmp_path / f"z{ext}").equals(s)
    for ext in (".hair", ".ply", ".obj"):  # cannot store zero-point strands: error or drop
        with pytest.raises(ValueError, match="zero points"):
            save_strands(s, tmp_path / f"z{ext}")
        assert not os.path.exists(tmp_path / f"z{ext}")
        save_strands(s, tmp_path / f"z{ext}", drop_empty=True)
        assert load_strands(tmp_path / f"z{ext}").equals(s.compact())


def test_ply_ascii_and_obj_text(tmp_path, mixed):
    polyline.save_ply(mixed, tmp_path / "a.ply", ascii=True)
    assert (tmp_path / "a.ply").read_bytes().startswith(b"ply\nformat ascii 1.0\n")
    assert polyline.load_ply(tmp_path / "a.ply").equals(mixed)
    polyline.save_obj(mixed, tmp_path / "s.obj")
    text = (tmp_path / "s.obj").read_text().splitlines()
    assert sum(t.startswith("v ") for t in text) == mixed.num_points
    lines = [t.split() for t in text if t.startswith("l ")]
    assert all(len(t) == 3 for t in lines)  # one two-index line per segment
    assert len(lines) == int((mixed.counts - 1).sum())
    assert sum(t.startswith("p ") for t in text) == int((mixed.counts == 1).sum())


def test_obj_from_other_tools(tmp_path):
    """Segment-per-line OBJ, negative indices, v/vt references and a 4th coordinate."""
    (tmp_path / "o.obj").write_text(
        "# other tool\nv 0 0 0\nv 1 0 0 1\nv 2 0 0\nv 5 5 5\nv 6 5 5\n"
        "l 1 2\nl 2/1 3\nl -2 -1\n")
    s = polyline.load_obj(tmp_path / "o.obj")
    assert s.counts.tolist() == [3, 2]
    np.testing.assert_array_equal(s[0][:, 0], [0, 1, 2])
    np.testing.assert_array_equal(s[1], [[5, 5, 5], [6, 5, 5]])


def test_ply_curve_element_and_big_endian(tmp_path):
    """A hand-written big-endian PLY with a list-valued 'curve' element."""
    verts = np.arange(15, dtype=">f4").reshape(5, 3)
    head = (b"ply\nformat binary_big_endian 1.0\nelement vertex 5\nproperty float x\n"
            b"property float y\nproperty float z\nelement curve 2\n"
            b"property list uchar int vertex_indices\nend_header\n")
    body = verts.tobytes() + struct.pack(">B3i", 3, 0, 1, 2) + struct.pack(">B2i", 2, 3, 4)
    (tmp_path / "c.ply").write_bytes(head + body)
    s = polyline.load_ply(tmp_path / "c.ply")
    assert s.counts.tolist() == [3, 2]
    np.testing.assert_array_equal(s.points, verts.astype(np.float32))


# ---------------------------------------------------------------- independent byte parsers

def _parse_data_struct(b):
    (S,), pos, out = struct.unpack_from("<i", b, 0), 4, []
    for _ in range(S):
        (n,) = struct.unpack_from("<i", b, pos)
        pos += 4
        out.append(np.array(struct.unpack_from(f"<{3 * n}f", b, pos), np.float32).reshape(n, 3))
        pos += 12 * n
    assert pos == len(b)
    return out


def test_data_bytes_match_layout(mixed):
    b = usc_data.encode_data(mixed)
    assert len(b) == 4 + 4 * mixed.num_strands + 12 * mixed.num_points
    parsed = _parse_data_struct(b)
    assert len(parsed) == mixed.num_strands
    for i, p in enumerate(parsed):
        assert np.array_equal(p, mixed[i])


def test_hair_bytes_match_layout(mixed):
    P = mixed.num_points
    rng = np.random.default_rng(3)
    th, tr, col = rng.random(P), rng.random(P), rng.random((P, 3))
    b = cem_hair.encode_hair(mixed, thickness=th, transparency=tr, colors=col, info="test info",
                             default_thickness=0.5)
    magic, H, Pn, flags, dseg = struct.unpack_from("<4s4I", b, 0)
    d_thick, d_transp, c0, c1, c2 = struct.unpack_from("<5f", b, 20)
    info = struct.unpack_from("<88s", b, 40)[0]
    assert (magic, H, Pn, flags) == (b"HAIR", mixed.num_strands, P, 1 | 2 | 4 | 8 | 16)
    assert d_thick == 0.5 and info.rstrip(b"\0") == b"test info"
    pos = 128
    seg = struct.unpack_from(f"<{H}H", b, pos)
    pos += 2 * H
    assert list(seg) == (mixed.counts - 1).tolist()
    pts = np.array(struct.unpack_from(f"<{3 * P}f", b, pos), np.float32).reshape(P, 3)
    pos += 12 * P
    assert np.array_equal(pts, mixed.points)
    for ref, width in ((th, 1), (tr, 1), (col, 3)):
        got = np.array(struct.unpack_from(f"<{width * P}f", b, pos), np.float32)
        pos += 4 * width * P
        assert np.array_equal(got, ref.astype(np.float32).reshape(-1))
    assert pos == len(b)


def test_hair_attrs_roundtrip_and_default_segments(tmp_path, mixed):
    P = mixed.num_points
    col = np.random.default_rng(4).random((P, 3)).astype(np.float32)
    save_strands(mixed, tmp_path / "a.hair", thickness=0.25, colors=col)
    s, a = load_strands_file(tmp_path / "a.hair")
    assert s.equals(mixed)
    assert np.array_equal(a["colors"], col) and np.all(a["thickness"] == 0.25)
    assert a["transparency"] is None
    # a file without a segments array: every strand has d_segments segments
    pts = np.arange(18, dtype="<f4")
    hdr = struct.pack("<4sIIIIff3f88s", b"HAIR", 3, 6, 2, 1, 1.0, 0.0, 1, 1, 1, b"")
    (tmp_path / "d.hair").write_bytes(hdr + pts.tobytes())
    s = load_strands(tmp_path / "d.hair")
    assert s.counts.tolist() == [2, 2, 2] and np.array_equal(s.points.reshape(-1), pts)


def test_hair_default_thickness_is_metres(mixed):
    b = cem_hair.encode_hair(mixed)
    assert struct.unpack_from("<f", b, 20)[0] == pytest.approx(1e-4)  # 0.1 mm, not 1 m


def test_hair_segment_limit():
    s = Strands.from_list([np.zeros((65536, 3)), np.zeros((65537, 3))])
    with pytest.raises(ValueError, match="65535"):
        cem_hair.encode_hair(s)
    assert cem_hair.parse_hair(cem_hair.encode_hair(s.subset([0])))[0].counts.tolist() == [65536]


def test_npz_attrs_and_sample_keys(tmp_path, mixed):
    w = np.linspace(1e-5, 1e-4, mixed.num_points)
    npz.save_npz(mixed, tmp_path / "a.npz", compressed=True, widths=w)
    s, a = npz.load_npz_file(tmp_path / "a.npz")
    assert s.equals(mixed) and np.array_equal(a["widths"], w.astype(np.float32))
    np.savez(tmp_path / "sample.npz", strands_points=mixed.points, strands_offsets=mixed.offsets,
             occupancy=np.zeros((2, 2, 2), np.uint8))
    assert npz.load_npz(tmp_path / "sample.npz").equals(mixed)


def test_usd_layout_and_widths(tmp_path, mixed):
    need_module("pxr", "usd")
    from pxr import Usd, UsdGeom

    w = np.linspace(1e-5, 1e-4, mixed.num_points).astype(np.float32)
    save_strands(mixed, tmp_path / "a.usda", widths=w)
    stage = Usd.Stage.Open(str(tmp_path / "a.usda"))
    assert UsdGeom.GetStageUpAxis(stage) == "Y" and UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    c = UsdGeom.BasisCurves(stage.GetPrimAtPath("/Hair/Strands"))
    assert c.GetTypeAttr().Get() == "linear" and c.GetWrapAttr().Get() == "nonperiodic"
    assert c.GetWidthsInterpolation() == "vertex"
    ext = np.array(c.GetExtentAttr().Get())  # the points' box grown by half the widest hair
    np.testing.assert_allclose(ext, mixed.bbox() + np.array([[-1], [1]]) * w.max() / 2, rtol=1e-6)
    assert list(c.GetCurveVertexCountsAttr().Get()) == mixed.counts.tolist()
    del stage
    s, a = load_strands_file(tmp_path / "a.usda")
    assert s.equals(mixed) and np.array_equal(a["widths"], w)


def test_alembic_groom_attributes(tmp_path, mixed):
    need_module("alembic3d", "alembic")
    from alembic3d import Abc
    from alembic3d import AbcGeom as G

    guide = np.zeros(mixed.num_strands, bool)
    guide[::5] = True
    save_strands(mixed, tmp_path / "g.abc", widths=7e-5, guide=guide, group_id=2)
    arch = Abc.IArchive(str(tmp_path / "g.abc"))
    schema = G.ICurves(G.IXform(arch.getTop(), "hair"), "strands").getSchema()
    arb = schema.getArbGeomParams()
    names = {arb.getPropertyHeader(i).getName() for i in range(arb.getNumProperties())}
    assert {"groom_width", "groom_guide", "groom_group_id", "groom_version_major"} <= names
    gw = np.array(G.IFloatGeomParam(arb, "groom_width").getExpandedValue().getVals())
    np.testing.assert_allclose(gw, 7e-3, rtol=1e-6)  # centimetres
    assert gw.size == mixed.num_points
    major = G.IInt16GeomParam(arb, "groom_version_major").getExpandedValue().getVals()
    assert list(major) == [1]
    pos = np.array(schema.getValue().getPositions())
    np.testing.assert_allclose(pos, mixed.points * 100, rtol=1e-6)
    del schema, arb, arch
    s, a = load_strands_file(tmp_path / "g.abc")
    assert np.array_equal(a["guide"], guide.astype(np.int64)) and np.all(a["group_id"] == 2)
    np.testing.assert_allclose(a["widths"], 7e-5, rtol=1e-6)
    assert a["units"] == "cm"
    save_strands(mixed, tmp_path / "m.abc", units="m")
    assert load_strands(tmp_path / "m.abc").equals(mixed)  # metres: exact


def test_every_extension_registered():
    assert sorted(FORMATS) == sorted(ALL_EXT)


def test_describe_against_numpy():
    grid = HairGrid.default()
    a = np.array([[0.0, 1.5, 0.0], [0.0, 1.6, 0.0], [0.0, 1.6, 0.1]])
    b = np.array([[0.0, 1.5, 0.0], [1.0, 1.5, 0.0]])  # second point outside the grid (x > 0.356)
    s = Strands.from_list([a, b, np.array([[0.1, 1.3, 0.0]])])
    d = describe(s, grid)
    assert (d["strands"], d["points"], d["single_point_strands"]) == (3, 6, 1)
    assert d["points_per_strand"] == {"min": 1.0, "mean": 2.0, "max": 3.0}
    L = [0.1 + 0.1, 1.0, 0.0]
    np.testing.assert_allclose([d["length_m"][k] for k in ("min", "mean", "max")],
                               [min(L), np.mean(L), max(L)], rtol=1e-6)
    np.testing.assert_allclose(d["bbox"]["min"], [0.0, 1.3, 0.0], atol=1e-7)
    np.testing.assert_allclose(d["bbox"]["max"], [1.0, 1.6, 0.1], atol=1e-7)
    assert d["inside_fraction"] == pytest.approx(5 / 6) and d["fits_grid"] is False
    assert describe(s.subset([0, 2]), grid)["fits_grid"] is True
    e = describe(Strands.empty(), grid)
    assert e["bbox"] is None and e["inside_fraction"] == 0.0 and not e["fits_grid"]


def test_unknown_writer_option_is_an_error(tmp_path, mixed):
    with pytest.raises(ValueError, match="unexpected keyword"):
        save_strands(mixed, tmp_path / "x.data", thickness=1.0)
    assert os.listdir(tmp_path) == []
