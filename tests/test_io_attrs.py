"""The groom attribute contract: every writer takes widths/guide/group_id/color, stores
what its format holds, and load_strands_file gives the same values back."""
import numpy as np
import pytest
from extras import need_module

from kernels.strands import Strands
from pipeline.io.formats import FORMATS, load_strands_file, save_strands

#: what each format holds of the four groom attributes
HOLDS = {".data": set(), ".bin": set(), ".obj": set(), ".hair": {"widths", "color"},
         ".ply": {"widths", "guide", "group_id", "color"}, ".npz": {"widths", "guide", "group_id", "color"},
         ".usda": {"widths", "guide", "group_id", "color"}, ".usdc": {"widths", "guide", "group_id", "color"},
         ".usd": {"widths", "guide", "group_id", "color"}, ".abc": {"widths", "guide", "group_id", "color"},
         ".glb": {"guide", "group_id", "color"}}
EXTRA = {".usda": ("pxr", "usd"), ".usdc": ("pxr", "usd"), ".usd": ("pxr", "usd"), ".abc": ("alembic3d", "alembic")}


def _groom(seed=0, n=40):
    rng = np.random.default_rng(seed)
    counts = rng.integers(2, 30, n)
    pts = (np.cumsum(rng.normal(0, 0.004, (int(counts.sum()), 3)), axis=0) + [0, 1.6, 0]).astype(np.float32)
    s = Strands.from_lengths(pts, counts)
    attrs = {"widths": rng.uniform(2e-5, 1.2e-4, s.num_points).astype(np.float32),
             "guide": rng.random(n) < 0.2,
             "group_id": rng.integers(0, 4, n).astype(np.int32),
             # multiples of 1/255 survive the 8-bit PLY colour exactly
             "color": (rng.integers(0, 256, (n, 3)) / 255.0).astype(np.float32)}
    return s, attrs


def test_table_covers_every_format():
    assert set(HOLDS) == set(FORMATS)


@pytest.mark.parametrize("ext", sorted(HOLDS))
def test_groom_attributes_roundtrip(tmp_path, ext):
    if ext in EXTRA:
        need_module(*EXTRA[ext])
    s, attrs = _groom()
    path = tmp_path / f"g{ext}"
    save_strands(s, path, **attrs)
    back, got = load_strands_file(path)
    assert np.array_equal(back.offsets, s.offsets)
    np.testing.assert_allclose(back.points, s.points, rtol=2e-7, atol=1e-7)
    held = {k for k in attrs if k in got}
    assert held == HOLDS[ext], f"{ext} returned {sorted(held)}"
    for k in held:
        if k == "widths":
            np.testing.assert_allclose(got[k], attrs[k], rtol=2e-7)
        elif k == "color":
            np.testing.assert_allclose(got[k], attrs[k], atol=1e-6)
            assert got[k].shape == (s.num_strands, 3) and got[k].dtype == np.float32
        else:
            assert np.array_equal(got[k], attrs[k])
        if k == "guide":
            assert got[k].dtype == bool
        if k == "group_id":
            assert got[k].dtype == np.int32


@pytest.mark.parametrize("opt, value, match", [
    ("widths", np.ones(3), "one per point"), ("widths", -1.0, ">= 0"),
    ("guide", np.ones(2, bool), "one per strand"), ("group_id", 2.0**40, "int32"),
    ("color", (1.5, 0, 0), r"\[0, 1\]"), ("color", np.full((40, 3), np.nan), "NaN"),
])
def test_bad_groom_options_name_the_option(tmp_path, opt, value, match):
    s, _ = _groom()
    for ext in (".data", ".ply", ".npz"):
        with pytest.raises(ValueError, match=match):
            save_strands(s, tmp_path / f"x{ext}", **{opt: value})
    assert list(tmp_path.iterdir()) == []


def test_scalars_broadcast_and_drop_empty_keeps_strand_attrs(tmp_path):
    s, attrs = _groom(n=5)
    z = Strands.from_list([s[0], np.zeros((0, 3)), s[1], s[2]])
    save_strands(z, tmp_path / "z.ply", widths=5e-5, guide=[True, False, False, True],
                 group_id=[1, 2, 3, 4], color=(0.2, 0.4, 0.6), drop_empty=True)
    back, got = load_strands_file(tmp_path / "z.ply")
    assert back.equals(z.compact())
    assert got["guide"].tolist() == [True, False, True] and got["group_id"].tolist() == [1, 3, 4]
    np.testing.assert_allclose(got["widths"], 5e-5)
    np.testing.assert_allclose(got["color"], np.round(np.array([[0.2, 0.4, 0.6]] * 3) * 255) / 255, atol=1e-6)


@pytest.mark.parametrize("ascii", [False, True])
def test_ply_layout_read_by_plyfile(tmp_path, ascii):
    """plyfile (an independent PLY parser) sees hairutil's layout: vertex x y z + colour +
    thickness, strand nsegs (ushort) + guide + group_id, and one edge per segment."""
    plyfile = need_module("plyfile", "dev")
    s, attrs = _groom(seed=4)
    path = tmp_path / "a.ply"
    save_strands(s, path, ascii=ascii, **attrs)
    ply = plyfile.PlyData.read(str(path))
    assert [e.name for e in ply.elements] == ["vertex", "strand", "edge"]
    v, st, e = ply["vertex"].data, ply["strand"].data, ply["edge"].data
    assert st.dtype["nsegs"] == np.dtype("<u2") if not ascii else st.dtype["nsegs"].kind == "u"
    assert np.array_equal(np.stack([v["x"], v["y"], v["z"]], axis=1), s.points)
    assert np.array_equal(st["nsegs"], s.counts - 1)
    assert np.array_equal(st["guide"] != 0, attrs["guide"]) and np.array_equal(st["group_id"], attrs["group_id"])
    rgb = np.stack([v["red"], v["green"], v["blue"]], axis=1)
    assert np.array_equal(rgb, np.repeat(np.rint(attrs["color"] * 255), s.counts, axis=0))
    assert np.array_equal(v["thickness"], attrs["widths"])
    seg = np.nonzero(s.segment_mask())[0]
    assert np.array_equal(e["vertex1"], seg) and np.array_equal(e["vertex2"], seg + 1)
