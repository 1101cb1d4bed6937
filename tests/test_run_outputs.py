"""``hdhair run``'s output folder: arguments, weights, mask and folder checked before any
work; the output set staged and sealed by a manifest written last (an interrupted set has
no manifest); stale staging folders removed; a second run into a locked folder refused."""
import fcntl
import json
import os
import shutil
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from kernels.strands import Strands
from pipeline.cli.app import main as cli_main
from pipeline.job import outputs
from pipeline.job import run as job
from pipeline.job.run import EXAMPLE_IMAGE, WEIGHTS_DIR, RunError


@pytest.fixture
def no_work(monkeypatch):
    """Any work past the checks fails the test."""
    import pipeline.photo.preprocess as pre

    def refuse(*a, **k):
        raise AssertionError("the run started working before its checks")
    monkeypatch.setattr(pre, "preprocess", refuse)


def _fake_result(n=30, seed=0):
    rng = np.random.default_rng(seed)
    s = Strands.from_lengths(rng.random((n * 5, 3)).astype(np.float32), np.full(n, 5))
    inputs = SimpleNamespace(image_fine=np.full((64, 64, 3), 100, np.uint8), mask_fine=np.zeros((64, 64), bool))
    return SimpleNamespace(strands=s, occupancy=torch.zeros(2, 2, 2, dtype=torch.uint8),
                           orientation=torch.zeros(2, 2, 2, 3), inputs=inputs, groom=None)


@pytest.fixture
def quick_sheet(monkeypatch):
    from pipeline.photo import debug_sheet

    monkeypatch.setattr(debug_sheet, "debug_sheet", lambda inputs, path: (path.write_bytes(b"png"), path)[1])


@pytest.mark.parametrize("kwargs, match", [
    ({"device": "tpu"}, "unsupported device 'tpu'"),
    ({"device": "cuda:x"}, "unsupported device"),
    ({"formats": ()}, "no strand format"),
    ({"grower": "net", "weights": "ONLY_IRHAIRNET"}, "growingnet.pt"),
    ({"weights": "EMPTY"}, "irhairnet.pt"),
    ({"out_dir": "A_FILE"}, "is not a folder"),
    ({"out_dir": "A_FILE/sub"}, "is not a folder"),
    ({"mask": "WHITE"}, "all white"),
    ({"mask": "BLACK"}, "empty"),
    ({"face_index": -1}, "face_index"),
    ({"hairseg_weights": "EMPTY"}, "hair-segmenter weights not found"),
    ({"n_strands": 0}, "n_strands"),
])
def test_bad_arguments_fail_before_any_work(tmp_path, no_work, kwargs, match):
    import cv2

    (tmp_path / "only").mkdir()
    shutil.copy(WEIGHTS_DIR / "irhairnet.pt", tmp_path / "only" / "irhairnet.pt")
    (tmp_path / "empty").mkdir()
    (tmp_path / "file").write_text("x")
    h, w = cv2.imread(str(EXAMPLE_IMAGE)).shape[:2]
    cv2.imwrite(str(tmp_path / "white.png"), np.full((h, w), 255, np.uint8))
    cv2.imwrite(str(tmp_path / "black.png"), np.zeros((h, w), np.uint8))
    subs = {"ONLY_IRHAIRNET": tmp_path / "only", "EMPTY": tmp_path / "empty", "A_FILE": tmp_path / "file",
            "A_FILE/sub": tmp_path / "file" / "sub", "WHITE": tmp_path / "white.png",
            "BLACK": tmp_path / "black.png"}
    kwargs = {k: subs.get(v, v) if isinstance(v, str) else v for k, v in kwargs.items()}
    kwargs.setdefault("out_dir", tmp_path / "out")
    with pytest.raises(ValueError, match=match):
        job.run(EXAMPLE_IMAGE, **kwargs)
    assert not (tmp_path / "out").exists()


def test_unwritable_output_folder(tmp_path, no_work):
    if os.geteuid() == 0:
        pytest.skip("root can write anywhere")
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    with pytest.raises(RunError, match="not writable"):
        job.run(EXAMPLE_IMAGE, out_dir=ro / "out")


def test_cli_rejects_empty_format_and_bad_device(tmp_path, no_work, capsys):
    for extra, match in ((["--format", ""], "no strand format"), (["--device", "tpu"], "unsupported device")):
        code = cli_main(["run", "-o", str(tmp_path / "o")] + extra)
        assert code == 2
        err = capsys.readouterr().err
        assert "hdhair: error:" in err and match in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()


def test_output_set_has_a_manifest_written_last(tmp_path, quick_sheet):
    out = tmp_path / "out"
    files = job.write_outputs(_fake_result(), out, ["data", "ply"], previews=False,
                              report=lambda: {"num_strands": 30})
    man = json.loads((out / "manifest.json").read_text())
    assert man["complete"] is True
    assert set(man["files"]) == {"strands.data", "strands.ply", "fields.npz", "preprocess.png", "report.json"}
    import hashlib

    for name, e in man["files"].items():
        b = (out / name).read_bytes()
        assert len(b) == e["bytes"] and hashlib.sha256(b).hexdigest() == e["sha256"]
    assert files["manifest"] == out / "manifest.json"
    assert sorted(p.name for p in out.iterdir()) == sorted(list(man["files"]) + ["manifest.json"])
    # a second set without .ply: the old strands.ply is removed, not left beside the new set
    job.write_outputs(_fake_result(seed=1), out, ["data"], previews=False)
    assert not (out / "strands.ply").exists()
    assert set(json.loads((out / "manifest.json").read_text())["files"]) == {
        "strands.data", "fields.npz", "preprocess.png"}


def test_kill_between_moves_leaves_no_manifest_and_the_next_run_recovers(tmp_path, quick_sheet, monkeypatch):
    out = tmp_path / "out"
    job.write_outputs(_fake_result(seed=0), out, ["data", "hair"], previews=False, report=lambda: {"run": 1})
    real, moves = os.replace, []

    def dying_move(src, dst):
        if len(moves) == 2:
            raise KeyboardInterrupt("killed between moves")
        moves.append(dst)
        real(src, dst)

    monkeypatch.setattr(outputs, "_move", dying_move)
    with pytest.raises(KeyboardInterrupt):
        job.write_outputs(_fake_result(seed=1), out, ["data", "hair"], previews=False, report=lambda: {"run": 2})
    # part of the new set is in place, and the folder says the set is incomplete
    assert len(moves) == 2 and not (out / "manifest.json").exists()
    assert outputs.read_manifest(out) == {}
    # a killed process would also leave its staging folder: make one
    stale = out / ".partial-killed"
    stale.mkdir()
    (stale / "strands.data").write_bytes(b"half")
    monkeypatch.setattr(outputs, "_move", real)
    with outputs.out_dir_lock(out):
        assert outputs.clean_stale_staging(out) == [".partial-killed"]
    job.write_outputs(_fake_result(seed=1), out, ["data", "hair"], previews=False, report=lambda: {"run": 2})
    assert json.loads((out / "report.json").read_text()) == {"run": 2}
    assert outputs.read_manifest(out)["complete"] is True
    assert not [p for p in out.iterdir() if p.name.startswith(".")]


def test_run_cleans_stale_staging_before_work(tmp_path, monkeypatch):
    out = tmp_path / "out"
    (out / ".partial-old").mkdir(parents=True)
    seen = {}
    import pipeline.photo.preprocess as pre

    def stop(*a, **k):
        seen["stale"] = (out / ".partial-old").exists()
        raise RunError("stop here")
    monkeypatch.setattr(pre, "preprocess", stop)
    with pytest.raises(RunError, match="stop here"):
        job.run(EXAMPLE_IMAGE, out_dir=out, grower="trace", device="cpu")
    assert seen == {"stale": False}


def test_second_run_into_a_locked_folder_is_refused(tmp_path, no_work):
    out = tmp_path / "out"
    out.mkdir()
    holder = subprocess.Popen([sys.executable, "-c", "import fcntl, os, sys, time\n"
                               "fd = os.open(sys.argv[1], os.O_RDONLY)\n"
                               "fcntl.flock(fd, fcntl.LOCK_EX)\nprint('locked', flush=True)\ntime.sleep(60)",
                               str(out)], stdout=subprocess.PIPE)
    try:
        assert holder.stdout.readline().strip() == b"locked"
        with pytest.raises(RunError, match="in use by another hdhair run"):
            job.run(EXAMPLE_IMAGE, out_dir=out, grower="trace", device="cpu")
        with pytest.raises(outputs.OutputDirError, match="in use"):
            job.write_outputs(_fake_result(), out, ["data"], previews=False)
    finally:
        holder.kill()
        holder.wait()
    # released: the folder can be locked again, and the lock is re-entrant in one process
    with outputs.out_dir_lock(out):
        with outputs.out_dir_lock(out):
            pass
        fd = os.open(out, os.O_RDONLY)
        with pytest.raises(BlockingIOError):
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        os.close(fd)
