"""The ``.glb`` writer against independent readers (pygltflib's container parser with
numpy decoding of the accessors, trimesh's loader), plus hostile ``.glb`` and CT2Hair
``.bin`` files."""
import json
import struct

import numpy as np
import pytest
from extras import need_module

from kernels.strands import Strands
from pipeline.io import ct2hair, gltf
from pipeline.io.errors import StrandFileError
from pipeline.io.formats import load_strands_file, save_strands


def _srgb_to_linear(c):
    """The sRGB transfer function (IEC 61966-2-1), written out here as the reference."""
    c = np.asarray(c, np.float64)
    lin = np.empty_like(c)
    low = c <= 0.04045
    lin[low] = c[low] / 12.92
    lin[~low] = ((c[~low] + 0.055) / 1.055) ** 2.4
    return lin


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    rng = np.random.default_rng(3)
    counts = rng.integers(1, 25, 80)
    pts = (rng.normal(size=(int(counts.sum()), 3)) * 0.1 + [0, 1.6, 0]).astype(np.float32)
    s = Strands.from_lengths(pts, counts)
    attrs = {"color": rng.random((80, 3)).astype(np.float32), "group_id": rng.integers(0, 3, 80),
             "guide": rng.random(80) < 0.2}
    path = tmp_path_factory.mktemp("glb") / "hair.glb"
    save_strands(s, path, **attrs)
    return path, s, attrs


def test_pygltflib_reads_the_layout(written):
    pygltflib = need_module("pygltflib", "dev")
    path, s, attrs = written
    g = pygltflib.GLTF2().load(str(path))
    assert g.asset.version == "2.0" and len(g.meshes) == 1 and g.scenes[g.scene].nodes == [0]
    blob = g.binary_blob()

    def read(i, dtype, width):
        acc = g.accessors[i]
        view = g.bufferViews[acc.bufferView]
        start = (view.byteOffset or 0) + (acc.byteOffset or 0)
        assert start + acc.count * width * np.dtype(dtype).itemsize <= (view.byteOffset or 0) + view.byteLength
        return np.frombuffer(blob, dtype, acc.count * width, start).reshape(acc.count, width)

    prims = g.meshes[0].primitives
    pos_i = prims[0].attributes.POSITION
    acc = g.accessors[pos_i]
    assert (acc.componentType, acc.type, acc.count) == (5126, "VEC3", s.num_points)
    pos = read(pos_i, "<f4", 3)
    assert np.array_equal(pos, s.points)
    np.testing.assert_array_equal(acc.min, s.points.min(axis=0))
    np.testing.assert_array_equal(acc.max, s.points.max(axis=0))
    col = read(prims[0].attributes.COLOR_0, "<f4", 3)
    np.testing.assert_allclose(col, np.repeat(_srgb_to_linear(attrs["color"]), s.counts, axis=0), atol=1e-6)
    sid = s.strand_ids()
    segs = set()
    for p in prims:
        assert p.mode == 1 and p.attributes.POSITION == pos_i
        assert g.accessors[p.indices].componentType == 5125
        pairs = read(p.indices, "<u4", 1).reshape(-1, 2).astype(np.int64)
        assert np.all(pairs[:, 1] == pairs[:, 0] + 1) and np.all(sid[pairs[:, 0]] == sid[pairs[:, 1]])
        owner = sid[pairs[:, 0]]  # every segment of this primitive belongs to its (group, guide) set
        assert np.all(attrs["group_id"][owner] == p.extras["group_id"])
        assert np.all(attrs["guide"][owner] == p.extras["guide"])
        segs |= set(pairs[:, 0].tolist())
    assert segs == set(np.nonzero(s.segment_mask())[0].tolist())


def test_trimesh_loads_it(written):
    import trimesh

    path, s, _ = written
    scene = trimesh.load(str(path))
    # trimesh turns a LINES primitive into one Path3D over its POSITION accessor
    # (it does not read the indices), so only the vertices are compared here
    geoms = list(scene.geometry.values())
    assert geoms and all(np.array_equal(np.asarray(g.vertices, np.float32), s.points) for g in geoms)


def test_extras_only_for_given_attributes(tmp_path, written):
    _, s, attrs = written
    s2 = s.filter_by_length(min_points=2)
    save_strands(s2, tmp_path / "c.glb", color=attrs["color"][s.counts >= 2])
    back, got = load_strands_file(tmp_path / "c.glb")
    assert back.equals(s2) and "guide" not in got and "group_id" not in got and "color" in got
    save_strands(s2, tmp_path / "g.glb", group_id=7)
    assert load_strands_file(tmp_path / "g.glb")[1]["group_id"].tolist() == [7] * s2.num_strands


def test_own_reader_roundtrip(written):
    path, s, attrs = written
    back, got = load_strands_file(path)
    assert back.equals(s)  # 1-point strands come back from the vertices no line uses
    # 1-point strands belong to no line primitive, so their group and guide flag are lost
    assert "group_id" not in got and "guide" not in got
    np.testing.assert_allclose(got["color"], attrs["color"], atol=1e-6)


def _glb(doc, binary=b""):
    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    binary += b"\0" * (-len(binary) % 4)
    body = struct.pack("<II", len(js), gltf.JSON_CHUNK) + js
    if binary:
        body += struct.pack("<II", len(binary), gltf.BIN_CHUNK) + binary
    return struct.pack("<III", gltf.MAGIC, 2, 12 + len(body)) + body


def _tri_doc(mode=4, count=3, index_count=3, idx=(0, 1, 2)):
    pts = np.zeros((3, 3), "<f4").tobytes()
    ind = np.array(idx, "<u4").tobytes()
    doc = {"asset": {"version": "2.0"}, "meshes": [{"primitives": [{"mode": mode, "attributes": {"POSITION": 0},
                                                                     "indices": 1}]}],
           "accessors": [{"bufferView": 0, "componentType": 5126, "count": count, "type": "VEC3"},
                         {"bufferView": 1, "componentType": 5125, "count": index_count, "type": "SCALAR"}],
           "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": 36},
                           {"buffer": 0, "byteOffset": 36, "byteLength": len(ind)}],
           "buffers": [{"byteLength": 36 + len(ind)}]}
    return doc, pts + ind


@pytest.mark.parametrize("make, match", [
    (lambda: b"", "truncated"),
    (lambda: b"glTX" + b"\0" * 20, "wrong magic"),
    (lambda: _glb(*_tri_doc()), "not lines"),
    (lambda: _glb(*_tri_doc(mode=1, idx=(0, 1, 7, 1), index_count=4)), "index out of range"),
    (lambda: _glb(*_tri_doc(mode=1, count=1000)), "runs past"),
    (lambda: _glb(*_tri_doc(mode=1))[:-5], "header says"),
    (lambda: _glb({"asset": {"version": "2.0"}, "nodes": [{"mesh": 0, "scale": [2, 2, 2]}]}), "transform"),
])
def test_glb_hostile(tmp_path, make, match):
    p = tmp_path / "bad.glb"
    p.write_bytes(make())
    with pytest.raises(StrandFileError, match=match):
        load_strands_file(p)


def test_glb_random_truncations_and_flips(written):
    """Damaged files give a StrandFileError or read; never another exception."""
    path, _, _ = written
    data = path.read_bytes()
    rng = np.random.default_rng(0)
    for _ in range(60):
        b = bytearray(data[:rng.integers(0, len(data))] if rng.random() < 0.5 else data)
        if b and rng.random() < 0.7:
            b[rng.integers(0, len(b))] ^= 0xFF
        try:
            p = path.with_name("fuzz.glb")
            p.write_bytes(bytes(b))
            load_strands_file(p)
        except StrandFileError:
            pass


@pytest.mark.parametrize("data, match", [
    (struct.pack("<ii", 2, 1) + b"\0" * 28, "ends before the point count of strand 1"),
    (struct.pack("<ii", 1, 5) + b"\0" * 28, "claims 5 points"),
    (struct.pack("<i", 10**9), "larger than a file"),
    (struct.pack("<ii", 1, 1) + b"\0" * 32, "trailing bytes"),
    (struct.pack("<ii", 1, -3), "negative point count"),
])
def test_bin_hostile(data, match):
    with pytest.raises(StrandFileError, match=match):
        ct2hair.parse_bin(data, "bad.bin")


def test_bin_bytes_match_layout():
    s = Strands.from_list([np.arange(6, dtype=np.float32).reshape(2, 3), np.ones((1, 3))])
    b = ct2hair.encode_bin(s)
    assert b == (struct.pack("<ii", 2, 2) + struct.pack("<7f", 0, 1, 2, 0, 0, 0, 0)
                 + struct.pack("<7f", 3, 4, 5, 0, 0, 0, 0) + struct.pack("<i", 1) + struct.pack("<7f", 1, 1, 1, 0, 0, 0, 0))
