"""Hostile inputs: every reader raises StrandFileError (naming the file and the problem)
in bounded time and memory; atomic writes leave nothing behind on failure; missing
extras say which extra to install."""
import os
import struct
import sys
import zipfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from kernels.strands import Strands
from pipeline.io import atomic, cem_hair, npz, usc_data
from pipeline.io.errors import MissingExtraError, StrandFileError
from pipeline.io.formats import load_strands, save_strands

READABLE = [".data", ".bin", ".hair", ".ply", ".obj", ".npz", ".usda", ".usdc", ".abc", ".glb"]
FAST = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _small(seed=0):
    rng = np.random.default_rng(seed)
    counts = np.array([4, 1, 7, 2, 1, 3])
    return Strands.from_lengths(rng.random((counts.sum(), 3)).astype(np.float32), counts)


DATA_OK = usc_data.encode_data(_small())
HAIR_OK = cem_hair.encode_hair(_small(), thickness=np.linspace(0, 1, 18), colors=(0.2, 0.3, 0.4))


def _npz_bytes(tmp_path_factory):
    p = tmp_path_factory.mktemp("npz") / "ok.npz"
    npz.save_npz(_small(), p, thickness=0.5)
    return p.read_bytes()


@pytest.fixture(scope="module")
def npz_ok(tmp_path_factory):
    return _npz_bytes(tmp_path_factory)


def _expect_error(fn, data, name, match=None):
    with pytest.raises(StrandFileError) as ei:
        fn(data, name)
    assert name in str(ei.value)
    if match:
        assert match in ei.value.problem, ei.value.problem
    return ei.value


# ---------------------------------------------------------------- .data
@pytest.mark.parametrize("data, match", [
    (b"", "empty"),
    (b"\x01\x00", "truncated"),
    (struct.pack("<i", -5), "negative strand count"),
    (struct.pack("<i", 2**31 - 1), "larger than"),
    (struct.pack("<ii", 1, -3), "negative point count"),
    (struct.pack("<ii", 1, 2**30) + b"\0" * 24, "truncated"),
    (struct.pack("<ii3f", 2, 1, 0, 0, 0), "truncated"),
    (struct.pack("<ii3f", 1, 1, 0, float("nan"), 0), "non-finite"),
    (struct.pack("<ii3f", 1, 1, float("inf"), 0, 0), "non-finite"),
    (struct.pack("<ii3fi", 1, 1, 0, 0, 0, 7), "trailing"),
])
def test_data_hostile(data, match):
    _expect_error(usc_data.parse_data, data, "bad.data", match)


# ---------------------------------------------------------------- .hair
def _hair_header(magic=b"HAIR", H=1, P=2, flags=3, dseg=0):
    return struct.pack("<4sIIIIff3f88s", magic, H, P, flags, dseg, 1.0, 0.0, 1, 1, 1, b"")


@pytest.mark.parametrize("data, match", [
    (b"", "empty"),
    (b"HAIR" + b"\0" * 20, "truncated"),
    (_hair_header(magic=b"HAIX") + b"\0" * 26, "wrong magic"),
    (_hair_header(H=2**32 - 1, P=2**32 - 1), "truncated"),
    (_hair_header(flags=1), "no points"),
    (_hair_header(flags=3 | 64), "unknown array flags"),
    (_hair_header() + struct.pack("<H6f", 5, 0, 0, 0, 1, 1, 1), "add up"),
    (_hair_header() + struct.pack("<H6f", 1, 0, 0, 0, 1, 1, 1) + b"xx", "trailing"),
    (_hair_header() + struct.pack("<H6f", 1, 0, float("nan"), 0, 1, 1, 1), "non-finite"),
    (_hair_header(H=1, P=70000, flags=2, dseg=69999) + b"\0" * (12 * 70000), "exceeds"),
    (HAIR_OK[:-1], "truncated"),
])
def test_hair_hostile(data, match):
    _expect_error(cem_hair.parse_hair, data, "bad.hair", match)


# ---------------------------------------------------------------- .npz
def test_npz_hostile(tmp_path, npz_ok):
    _expect_error(npz.parse_npz, b"", "bad.npz", "empty")
    _expect_error(npz.parse_npz, b"PK\x03\x04garbage", "bad.npz", "not a valid")
    _expect_error(npz.parse_npz, npz_ok[:len(npz_ok) // 2], "bad.npz")

    def mk(**arrays):
        p = tmp_path / "x.npz"
        np.savez(p, **arrays)
        return p.read_bytes()

    pts = np.zeros((4, 3), np.float32)
    _expect_error(npz.parse_npz, mk(points=pts), "bad.npz", "no 'points' and 'offsets'")
    _expect_error(npz.parse_npz, mk(points=pts, offsets=np.array([0, 5])), "bad.npz", "offsets must")
    _expect_error(npz.parse_npz, mk(points=pts, offsets=np.array([0, 3, 2, 4])), "bad.npz", "offsets must")
    _expect_error(npz.parse_npz, mk(points=pts[:, :2], offsets=np.array([0, 4])), "bad.npz", "(P, 3)")
    bad = pts.copy()
    bad[2, 1] = np.nan
    _expect_error(npz.parse_npz, mk(points=bad, offsets=np.array([0, 4])), "bad.npz", "non-finite")
    _expect_error(npz.parse_npz, mk(points=pts, offsets=np.array([0, 4]), thickness=np.ones(3)),
                  "bad.npz", "thickness")
    obj = np.empty(1, object)
    p = tmp_path / "o.npz"
    np.savez(p, points=obj, offsets=np.array([0]))
    _expect_error(npz.parse_npz, p.read_bytes(), "bad.npz", "objects")


def test_npz_absurd_declared_shape(tmp_path):
    """A member whose .npy header claims 10^12 points: refused before allocating."""
    header = {"descr": "<f4", "fortran_order": False, "shape": (10**12, 3)}
    p = tmp_path / "huge.npz"
    with zipfile.ZipFile(p, "w") as zf:
        with zf.open("points.npy", "w") as f:
            np.lib.format.write_array_header_1_0(f, header)
            f.write(b"\0" * 48)
        with zf.open("offsets.npy", "w") as f:
            np.lib.format.write_array(f, np.array([0, 4]))
    e = _expect_error(npz.parse_npz, p.read_bytes(), "huge.npz", "declares shape")
    assert "points" in e.problem


# ---------------------------------------------------------------- property-based
@FAST
@given(st.binary(max_size=300))
def test_data_random_bytes(b):
    try:
        s = usc_data.parse_data(b, "r.data")
    except StrandFileError:
        return
    assert isinstance(s, Strands) and np.isfinite(s.points).all()


@FAST
@given(st.integers(0, len(DATA_OK) - 1), st.binary(max_size=8))
def test_data_truncations(cut, junk):
    for b in (DATA_OK[:cut], DATA_OK[:cut] + junk):
        try:
            s = usc_data.parse_data(b, "t.data")
        except StrandFileError:
            continue
        assert isinstance(s, Strands) and s.num_points <= len(b) // 12


@FAST
@given(st.binary(max_size=400))
def test_hair_random_bytes(b):
    for data in (b, b"HAIR" + b):
        try:
            s, _ = cem_hair.parse_hair(data, "r.hair")
        except StrandFileError:
            continue
        assert isinstance(s, Strands) and np.isfinite(s.points).all()


@FAST
@given(st.integers(0, len(HAIR_OK) - 1), st.integers(0, len(HAIR_OK) - 1), st.integers(0, 255))
def test_hair_truncations_and_flips(cut, at, byte):
    flipped = bytearray(HAIR_OK)
    flipped[at] = byte
    for b in (HAIR_OK[:cut], bytes(flipped)):
        try:
            s, _ = cem_hair.parse_hair(b, "t.hair")
        except StrandFileError:
            continue
        assert isinstance(s, Strands) and np.isfinite(s.points).all()


def test_npz_random_truncations_and_flips(npz_ok):
    rng = np.random.default_rng(0)
    for k in range(60):
        b = bytearray(npz_ok[: int(rng.integers(0, len(npz_ok)))] if k % 2 else npz_ok)
        if k % 2 == 0:
            b[int(rng.integers(0, len(b)))] = int(rng.integers(0, 256))
        try:
            s, _ = npz.parse_npz(bytes(b), "t.npz")
        except StrandFileError:
            continue
        assert isinstance(s, Strands) and np.isfinite(s.points).all()


# ---------------------------------------------------------------- files on disk
@pytest.mark.parametrize("ext", READABLE)
def test_missing_empty_directory_garbage(tmp_path, ext):
    missing = tmp_path / f"missing{ext}"
    with pytest.raises(StrandFileError, match="does not exist") as ei:
        load_strands(missing)
    assert str(missing) in str(ei.value)
    d = tmp_path / f"dir{ext}"
    d.mkdir()
    with pytest.raises(StrandFileError, match="directory"):
        load_strands(d)
    (tmp_path / f"empty{ext}").write_bytes(b"")
    with pytest.raises(StrandFileError):
        load_strands(tmp_path / f"empty{ext}")
    (tmp_path / f"junk{ext}").write_bytes(b"\x07junk\xffdata" * 10)
    with pytest.raises(StrandFileError) as ei:
        load_strands(tmp_path / f"junk{ext}")
    assert f"junk{ext}" in str(ei.value)


def test_text_formats_hostile(tmp_path):
    cases = {"a.obj": ("v 0 0 0\nl 1 5\n", "refers to no vertex"),
             "b.obj": ("v 0 nan 0\nv 1 1 1\nl 1 2\n", "non-finite"),
             "c.obj": ("v 0 0\n", "3 coordinates"),
             "d.obj": ("v 0 0 0\n", "no polylines"),
             "a.ply": ("ply\nformat ascii 1.0\nelement vertex 99\nproperty float x\nproperty float y\n"
                       "property float z\nend_header\n0 0 0\n", "truncated"),
             "b.ply": ("ply\nformat ascii 1.0\nelement vertex -1\nend_header\n", "negative"),
             "c.ply": ("ply\nformat binary_little_endian 1.0\nelement vertex 1000000000\nproperty float x\n"
                       "property float y\nproperty float z\nend_header\n", "truncated"),
             "d.ply": ("ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
                       "property float z\nelement edge 1\nproperty int vertex1\nproperty int vertex2\n"
                       "end_header\n0 0 0\n1 1 1\n0 7\n", "out of range"),
             "e.ply": ("plx\n", "wrong magic"),
             "f.ply": ("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n", "end_header"),
             "g.ply": ("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
                       "property float z\nelement strand 2\nproperty ushort nsegs\nend_header\n"
                       "0 0 0\n1 1 1\n2 2 2\n1\n5\n", "nsegs add up to 8 points but the file has 3"),
             "h.ply": ("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
                       "property float z\nelement face 1\nproperty list uchar int vertex_indices\n"
                       "end_header\n0 0 0\n1 1 1\n2 2 2\n3 0 1 2\n", "surface mesh")}
    for name, (text, match) in cases.items():
        (tmp_path / name).write_text(text)
        with pytest.raises(StrandFileError, match=match) as ei:
            load_strands(tmp_path / name)
        assert name in str(ei.value)


def test_unknown_extension(tmp_path):
    with pytest.raises(StrandFileError, match="unknown strand file extension"):
        load_strands(tmp_path / "x.xyz")
    with pytest.raises(StrandFileError, match="unknown strand file extension"):
        save_strands(_small(), tmp_path / "x")


# ---------------------------------------------------------------- atomic writes
@pytest.mark.parametrize("ext", [".data", ".bin", ".hair", ".ply", ".obj", ".npz", ".usda", ".abc", ".glb"])
def test_nan_points_write_nothing(tmp_path, ext):
    s = _small()
    pts = s.points.copy()
    pts[3, 0] = np.nan
    with pytest.raises(StrandFileError, match="non-finite"):
        save_strands(s.with_points(pts), tmp_path / f"n{ext}")
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("ext", [".data", ".bin", ".hair", ".ply", ".obj", ".npz", ".usda", ".abc", ".glb"])
def test_failure_mid_write_keeps_old_file(tmp_path, monkeypatch, ext):
    target = tmp_path / f"keep{ext}"
    save_strands(_small(0), target)
    before = target.read_bytes()
    real_replace = os.replace

    def boom(src, dst):  # the write got to the end, the final rename fails
        assert os.path.exists(src)
        raise OSError("simulated failure")

    monkeypatch.setattr(atomic.os, "replace", boom)
    with pytest.raises(OSError, match="simulated"):
        save_strands(_small(1), target)
    monkeypatch.setattr(atomic.os, "replace", real_replace)
    assert target.read_bytes() == before
    assert os.listdir(tmp_path) == [target.name]


def test_exception_inside_atomic_write(tmp_path):
    target = tmp_path / "x.bin"
    with pytest.raises(RuntimeError):
        with atomic.atomic_write(target) as f:
            f.write(b"partial")
            raise RuntimeError("mid-write")
    assert os.listdir(tmp_path) == []
    with pytest.raises(StrandFileError, match="does not exist"):
        save_strands(_small(), tmp_path / "no" / "such" / "dir.data")


# ---------------------------------------------------------------- missing extras
@pytest.mark.parametrize("ext, module, extra", [(".usda", "pxr", "usd"), (".usdc", "pxr", "usd"),
                                                (".abc", "alembic3d", "alembic")])
def test_missing_extra_message(tmp_path, monkeypatch, ext, module, extra):
    monkeypatch.setitem(sys.modules, module, None)  # "import module" now raises ImportError
    with pytest.raises(MissingExtraError, match=rf"pip install hdhair\[{extra}\]"):
        save_strands(_small(), tmp_path / f"x{ext}")
    (tmp_path / f"y{ext}").write_bytes(b"whatever")
    with pytest.raises(MissingExtraError, match=rf"pip install hdhair\[{extra}\]"):
        load_strands(tmp_path / f"y{ext}")
    assert not (tmp_path / f"x{ext}").exists()
