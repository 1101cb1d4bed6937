"""Size bombs, bad units and non-finite attributes: each reader refuses them with a
StrandFileError naming the file and the problem, before allocating (checked with
tracemalloc, which sees numpy's buffers, and with a tiny HDHAIR_MAX_READ_BYTES)."""
import struct
import tracemalloc
import zipfile

import numpy as np
import pytest
from extras import need_module

from kernels.strands import Strands
from pipeline.io import cem_hair
from pipeline.io.errors import StrandFileError
from pipeline.io.formats import load_strands_file, save_strands

MB = 1 << 20


def _small():
    rng = np.random.default_rng(3)
    counts = np.array([5, 3, 4])
    return Strands.from_lengths(rng.random((counts.sum(), 3)).astype(np.float32), counts)


def _refused(path, match, peak_limit=8 * MB):
    """The StrandFileError of reading ``path``; asserts it names the file, says ``match``
    and that reading allocated less than ``peak_limit`` bytes."""
    tracemalloc.start()
    try:
        with pytest.raises(StrandFileError) as ei:
            load_strands_file(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert str(path) in str(ei.value)
    assert match in ei.value.problem, ei.value.problem
    assert peak < peak_limit, f"reading allocated {peak} bytes before refusing"
    return ei.value


def _hair_header(H, P, flags, d_seg=0, default_color=(0.1, 0.2, 0.3), d_thick=1e-4):
    return cem_hair.HEADER.pack(b"HAIR", H, P, flags, d_seg, d_thick, 0.0, *default_color, b"\0" * 88)


def test_hair_128_bytes_asking_for_32_gib(tmp_path):
    # no segments array: 2**32 - 1 strands of d_segments; used to fill an int64 array first
    p = tmp_path / "bomb.hair"
    p.write_bytes(_hair_header(2**32 - 1, 0, cem_hair.POINTS, d_seg=5))
    _refused(p, "point_count is 0")


def test_sparse_2gb_hair_refused_from_its_header(tmp_path):
    H = 153_000_000  # one-point strands: 2 + 12 bytes each
    p = tmp_path / "sparse.hair"
    with open(p, "wb") as f:
        f.write(_hair_header(H, H, cem_hair.POINTS | cem_hair.SEGMENTS))
        f.truncate(128 + 14 * H)  # a sparse file: nothing on disk
    err = _refused(p, "read budget")
    assert "HDHAIR_MAX_READ_BYTES" in err.problem


def test_hair_nan_default_colour_and_thickness(tmp_path):
    s = _small()
    good = cem_hair.encode_hair(s)
    for field, at in (("color", 4 * 7), ("thickness", 4 * 5)):
        bad = bytearray(good)
        bad[at:at + 4] = struct.pack("<f", float("nan"))
        p = tmp_path / f"nan_{field}.hair"
        p.write_bytes(bytes(bad))
        _refused(p, f"header default {field}")


def test_budget_env_applies_to_every_binary_reader(tmp_path, monkeypatch):
    s = Strands.from_lengths(np.zeros((40_000, 3), np.float32), np.full(1000, 40))
    for ext in (".data", ".bin", ".hair", ".ply", ".npz", ".glb"):
        save_strands(s, tmp_path / f"ok{ext}")
    monkeypatch.setenv("HDHAIR_MAX_READ_BYTES", str(100_000))
    for ext in (".data", ".bin", ".hair", ".ply", ".npz", ".glb"):
        _refused(tmp_path / f"ok{ext}", "read budget", peak_limit=2 * MB)
    monkeypatch.setenv("HDHAIR_MAX_READ_BYTES", str(64 * MB))
    for ext in (".data", ".bin", ".hair", ".ply", ".npz", ".glb"):
        assert load_strands_file(tmp_path / f"ok{ext}")[0].num_points == 40_000
    monkeypatch.setenv("HDHAIR_MAX_READ_BYTES", "lots")
    _refused(tmp_path / "ok.data", "HDHAIR_MAX_READ_BYTES='lots'")


def _npz_bomb(path, n_points):
    """A deflated .npz whose points member is ``n_points`` x 3 zeros, written in chunks
    (a few hundred KB on disk per 100 MB of array)."""
    header = {"descr": "<f4", "fortran_order": False, "shape": (n_points, 3)}
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        with zf.open("points.npy", "w", force_zip64=True) as f:
            np.lib.format.write_array_header_1_0(f, header)
            chunk = bytes(12 * 65536)
            left = 12 * n_points
            while left:
                f.write(chunk[:min(left, len(chunk))])
                left -= min(left, len(chunk))
        buf = np.zeros(2, np.int64)
        buf[1] = n_points
        with zf.open("offsets.npy", "w") as f:
            np.lib.format.write_array(f, buf)


def test_npz_deflate_bomb_refused_before_decompressing(tmp_path, monkeypatch):
    p = tmp_path / "bomb.npz"
    _npz_bomb(p, 10_000_000)  # 120 MB of points from < 1 MB of file
    assert p.stat().st_size < 1 * MB
    monkeypatch.setenv("HDHAIR_MAX_READ_BYTES", str(64 * MB))
    _refused(p, "read budget", peak_limit=4 * MB)


def test_npz_default_budget_refuses_100m_points(tmp_path):
    p = tmp_path / "bomb.npz"
    _npz_bomb(p, 100_000_000)  # 1.2 GB of points: over the 4 GiB default once read
    _refused(p, "read budget", peak_limit=4 * MB)


def test_npz_member_size_must_match_its_header(tmp_path):
    p = tmp_path / "lie.npz"
    with zipfile.ZipFile(p, "w") as zf:
        with zf.open("points.npy", "w") as f:
            np.lib.format.write_array_header_1_0(f, {"descr": "<f4", "fortran_order": False, "shape": (10, 3)})
            f.write(bytes(12 * 10 + 4096))  # more data than the header declares
        with zf.open("offsets.npy", "w") as f:
            np.lib.format.write_array(f, np.array([0, 10]))
    _refused(p, "declares shape")


def test_npz_other_compression_and_junk_headers(tmp_path):
    good = tmp_path / "good.npz"
    save_strands(_small(), good)
    with zipfile.ZipFile(good) as zf:
        members = {n: zf.read(n) for n in zf.namelist()}
    p = tmp_path / "lzma.npz"
    with zipfile.ZipFile(p, "w", zipfile.ZIP_LZMA) as zf:
        for n, b in members.items():
            zf.writestr(n, b)
    _refused(p, "compression method")
    p = tmp_path / "junkheader.npz"
    with zipfile.ZipFile(p, "w") as zf:
        zf.writestr("points.npy", b"\x93NUMPY\x01\x00\x10\x00{'descr': '<f4', 'shape': ((((((\n")
        zf.writestr("offsets.npy", members["offsets.npy"])
    _refused(p, "not a valid .npy array")


def test_ply_malformed_headers_and_nan_attributes(tmp_path):
    head = "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\n"
    cases = {
        "dup.ply": (head + "property float x\nend_header\n0 0 0 0\n1 1 1 1\n", "repeats a property"),
        "nanw.ply": (head + "property float thickness\nend_header\n0 0 0 nan\n1 1 1 1\n", "thickness"),
        "infw.ply": (head + "property float thickness\nend_header\n0 0 0 1e300\n1 1 1 1\n", "thickness"),
        "nanc.ply": (head + "property float red\nproperty float green\nproperty float blue\nend_header\n"
                     "0 0 0 nan 0 0\n1 1 1 0 0 0\n", "colour"),
        "noprops.ply": ("ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty "
                        "float y\nproperty float z\nelement junk 5\nend_header\n" + "\0" * 36, "no properties"),
    }
    for name, (text, match) in cases.items():
        (tmp_path / name).write_text(text)
        _refused(tmp_path / name, match)


def test_glb_negative_stride_refused(tmp_path):
    from pipeline.io import gltf

    s = _small()
    doc, binary = gltf._chunks(gltf.encode_glb(s), "x")
    doc["bufferViews"][doc["accessors"][0]["bufferView"]]["byteStride"] = -12
    import json

    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    total = 12 + 8 + len(js) + 8 + len(binary)
    p = tmp_path / "stride.glb"
    p.write_bytes(struct.pack("<III", gltf.MAGIC, 2, total) + struct.pack("<II", len(js), gltf.JSON_CHUNK) + js
                  + struct.pack("<II", len(binary), gltf.BIN_CHUNK) + binary)
    _refused(p, "byteStride")


# ---------------------------------------------------------------- USD and Alembic (foreign files)


def usda(meta="metersPerUnit = 1", widths="[0.0001, 0.0001]", depth=1, color=None):
    """A BasisCurves .usda another tool could write (no hdhair marker): one 2-point curve
    under ``depth`` nested Xforms."""
    dc = f' color3f[] primvars:displayColor = {color} (\n interpolation = "uniform"\n )\n' if color else ""
    curves = ('def BasisCurves "Strands"\n{\n int[] curveVertexCounts = [2]\n'
              ' point3f[] points = [(0, 0.1, 0.2), (0.3, 0.4, 0.5)]\n uniform token type = "linear"\n'
              f' float[] widths = {widths} (\n interpolation = "vertex"\n )\n{dc}}}\n')
    return ('#usda 1.0\n(\n' + meta + '\n)\n\n' + ''.join(f'def Xform "x{i}"\n{{\n' for i in range(depth))
            + curves + '}\n' * depth)


@pytest.mark.parametrize("meta, match", [
    ("metersPerUnit = 0", "metersPerUnit 0.0"),
    ("metersPerUnit = -0.01", "metersPerUnit -0.01"),
    ("metersPerUnit = nan", "metersPerUnit nan"),
    ("metersPerUnit = inf", "metersPerUnit inf"),
])
def test_usd_bad_meters_per_unit(tmp_path, meta, match):
    need_module("pxr", "usd")
    p = tmp_path / "units.usda"
    p.write_text(usda(meta=meta))
    _refused(p, match, peak_limit=64 * MB)


@pytest.mark.parametrize("kw, match", [
    ({"widths": "[nan, 0.0001]"}, "widths contains NaN"),
    ({"widths": "[0.0001, inf]"}, "widths contains NaN"),
    ({"color": "[(nan, 0.5, 0.5)]"}, "color contains NaN"),
])
def test_usd_non_finite_attributes(tmp_path, kw, match):
    need_module("pxr", "usd")
    p = tmp_path / "nan.usda"
    p.write_text(usda(**kw))
    _refused(p, match, peak_limit=64 * MB)
    p.write_text(usda())
    assert load_strands_file(p)[0].num_points == 2  # the same file with finite values reads


def test_alembic_nan_widths(tmp_path):
    need_module("alembic3d", "alembic")
    import imath
    from alembic3d import Abc
    from alembic3d import AbcGeom as G

    p = tmp_path / "nan.abc"
    archive = Abc.OArchive(str(p))
    curves = G.OCurves(archive.getTop(), "c")
    w = np.array([1.0, np.nan, 1.0], np.float32)
    pts = np.arange(9, dtype=np.float32).reshape(3, 3)
    counts = np.array([3], np.int32)
    keep = [imath.FloatArrayFromBuffer(w), imath.V3fArrayFromBuffer(pts), imath.IntArrayFromBuffer(counts)]
    wsamp = G.OFloatGeomParamSample(keep[0], G.GeometryScope.kVertexScope)
    curves.getSchema().set(G.OCurvesSchemaSample(
        keep[1], keep[2], G.CurveType.kLinear, G.CurvePeriodicity.kNonPeriodic, wsamp,
        G.OV2fGeomParamSample(), G.ON3fGeomParamSample(), G.BasisType.kNoBasis))
    del wsamp, curves, archive
    _refused(p, "widths contains NaN", peak_limit=64 * MB)


@pytest.mark.parametrize("ext", [".usda", ".usdc", ".abc"])
def test_native_truncated_and_junk(tmp_path, ext):
    need_module("pxr" if ext != ".abc" else "alembic3d", "usd" if ext != ".abc" else "alembic")
    good = tmp_path / f"good{ext}"
    save_strands(_small(), good)
    b = good.read_bytes()
    rng = np.random.default_rng(0)
    for i, data in enumerate([b[:len(b) // 2], b[:16], b[:8] + rng.bytes(4000)]):
        p = tmp_path / f"bad{i}{ext}"
        p.write_bytes(data)
        with pytest.raises(StrandFileError) as ei:
            load_strands_file(p)
        assert str(p) in str(ei.value)
