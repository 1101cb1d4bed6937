"""USD and Alembic files that this project did not write are parsed in a child process:
a crash (50,000 nested Xforms), a hang (a time limit) or a sublayer that is a FIFO become
a StrandFileError here; files this project wrote (intact checksum marker) are read in
this process; other tools' files still read correctly."""
import os
import time

import numpy as np
import pytest
from extras import need_module, shared_data
from test_io_budget import usda

from kernels.strands import Strands
from pipeline.io import native
from pipeline.io.errors import StrandFileError
from pipeline.io.formats import load_strands, load_strands_file, save_strands


def _small():
    rng = np.random.default_rng(5)
    counts = np.array([6, 2, 5])
    return Strands.from_lengths(rng.random((counts.sum(), 3)).astype(np.float32), counts)


def _need(ext):
    if ext == ".abc":
        need_module("alembic3d", "alembic")
    else:
        need_module("pxr", "usd")


def _no_child(monkeypatch):
    def refuse(*a, **k):
        raise AssertionError("read in a child process")
    monkeypatch.setattr(native, "read_isolated", refuse)


def test_deep_nesting_crash_is_a_clean_error(tmp_path):
    _need(".usda")
    p = tmp_path / "deep.usda"
    p.write_text(usda(depth=50_000))
    with pytest.raises(StrandFileError) as ei:
        load_strands(p)
    assert str(p) in str(ei.value)
    assert "USD" in ei.value.problem
    assert load_strands(_ok(tmp_path)).num_points == 2


def _ok(tmp_path):
    q = tmp_path / "ok.usda"
    q.write_text(usda(depth=3))
    return q  # the service survives the crash and reads the next file


def test_fifo_sublayer_and_time_limit(tmp_path, monkeypatch):
    _need(".usda")
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    p = tmp_path / "sub.usda"
    p.write_text(usda(meta=f"subLayers = [@{fifo}@]\nmetersPerUnit = 1"))
    monkeypatch.setenv("HDHAIR_NATIVE_TIMEOUT", "10")
    t0 = time.monotonic()
    try:
        s = load_strands(p)  # the FIFO is skipped, or the child is stopped at its limit
        assert s.num_points == 2
    except StrandFileError as exc:
        assert str(p) in str(exc)
    assert time.monotonic() - t0 < 40
    # a read that hangs: the child is killed at the time limit
    monkeypatch.setenv("HDHAIR_NATIVE_TIMEOUT", "0.05")
    with pytest.raises(StrandFileError, match="did not finish within 0.05 s"):
        load_strands(_deep(tmp_path))


def _service_children():
    """Pids of the reader service's child processes (killed forks not reaped included)."""
    pid = native._SERVICE.proc.pid
    with open(f"/proc/{pid}/task/{pid}/children") as f:
        return f.read().split()


def test_killed_forks_are_answered_then_reaped(tmp_path, monkeypatch):
    """Forks past their limit give clean errors and are answered for before they are
    reaped; later requests reap them, so no killed fork is left behind."""
    _need(".usda")
    monkeypatch.setenv("HDHAIR_NATIVE_TIMEOUT", "0.05")
    for _ in range(3):
        with pytest.raises(StrandFileError, match="did not finish within 0.05 s"):
            load_strands(_deep(tmp_path))
    monkeypatch.setenv("HDHAIR_NATIVE_TIMEOUT", "60")
    for _ in range(100):  # each request first reaps the forks that have died by then
        assert load_strands(_ok(tmp_path)).num_points == 2
        if not _service_children():
            break
        time.sleep(0.1)
    assert _service_children() == []


def _deep(tmp_path):
    q = tmp_path / "slow.usda"
    q.write_text(usda(depth=5_000))  # parses for longer than 0.05 s
    return q


@pytest.mark.parametrize("ext", [".usda", ".usdc", ".abc"])
def test_own_files_take_the_fast_path(tmp_path, monkeypatch, ext):
    _need(ext)
    s = _small()
    p = tmp_path / f"own{ext}"
    save_strands(s, p, widths=np.full(s.num_points, 2e-4), guide=[True, False, True], group_id=[0, 1, 1])
    assert native.own_file(p)
    with monkeypatch.context() as m:
        _no_child(m)
        got, attrs = load_strands_file(p)
    np.testing.assert_allclose(got.points, s.points, rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(attrs["guide"], [True, False, True])
    # any changed byte breaks the checksum: the same file goes to the child
    b = bytearray(p.read_bytes())
    b[len(b) // 3] ^= 0x01
    q = tmp_path / f"changed{ext}"
    q.write_bytes(bytes(b))
    assert not native.own_file(q)
    monkeypatch.setenv("HDHAIR_ISOLATE_ALL", "1")
    assert not native.own_file(p)


@pytest.mark.parametrize("name", ["Bangs_100.abc"])
def test_peer_files_read_in_the_child(name):
    _need(".abc")
    f = shared_data("peer-hair") / name
    if not f.is_file():
        pytest.skip(f"{f} is missing")
    assert not native.own_file(f)
    ref = load_strands(shared_data("peer-hair") / "Bangs_100.data")
    with pytest.warns(UserWarning, match="records no units"):
        got = load_strands(f)
    np.testing.assert_array_equal(got.offsets, ref.offsets)
    np.testing.assert_allclose(got.points, ref.points, rtol=1e-6)
