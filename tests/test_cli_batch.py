"""``hdhair run`` on many photos (one folder each, a bad file reported and skipped, exit
status 1, ``--resume``) and the CLI's light start (no torch before a command needs it)."""
import json
import shutil
import subprocess
import sys

import pytest

from pipeline.cli.app import REGISTRARS, build_parser
from pipeline.cli.app import main as cli_main
from pipeline.job.run import EXAMPLE_IMAGE

FAST = ["--grower", "trace", "--strands", "300", "--no-previews", "--format", "npz"]


@pytest.fixture(scope="module")
def batch(tmp_path_factory):
    src = tmp_path_factory.mktemp("photos")
    shutil.copy(EXAMPLE_IMAGE, src / "portrait.png")
    (src / "broken.jpg").write_bytes(b"\xff\xd8 not really a jpeg")
    (src / "notes.txt").write_text("not a photo: ignored")
    out = tmp_path_factory.mktemp("out")
    return src, out


def test_batch_reports_and_skips_a_bad_file(batch, capsys):
    src, out = batch
    code = cli_main(["run", str(src), "-o", str(out)] + FAST)
    cap = capsys.readouterr()
    assert code == 1  # one photo failed
    assert "broken.jpg: error:" in cap.err and "1 done, 0 skipped (complete), 1 failed of 2 photos" in cap.err
    man = json.loads((out / "portrait" / "manifest.json").read_text())
    assert man["complete"] and "strands.npz" in man["files"] and "report.json" in man["files"]
    rep = json.loads((out / "portrait" / "report.json").read_text())
    assert rep["num_strands"] > 50
    assert not (out / "broken").exists()  # nothing left behind for the failed photo
    assert sorted(p.name for p in out.iterdir()) == ["portrait"]


def test_resume_skips_finished_photos(batch, capsys):
    src, out = batch
    before = (out / "portrait" / "manifest.json").stat().st_mtime_ns
    code = cli_main(["run", str(src), "-o", str(out), "--resume"] + FAST)
    err = capsys.readouterr().err
    assert code == 1 and "0 done, 1 skipped (complete), 1 failed of 2 photos" in err
    assert (out / "portrait" / "manifest.json").stat().st_mtime_ns == before
    # an incomplete folder (no manifest) is run again
    (out / "portrait" / "manifest.json").unlink()
    (src / "broken.jpg").unlink()
    assert cli_main(["run", str(src), "-o", str(out), "--resume"] + FAST) == 0
    assert "1 done, 0 skipped (complete), 0 failed of 1 photos" in capsys.readouterr().err
    assert json.loads((out / "portrait" / "manifest.json").read_text())["complete"]
    # one photo keeps today's layout: -o OUT is the folder itself; --resume skips it when complete
    single = out / "portrait"
    assert cli_main(["run", str(src / "portrait.png"), "-o", str(single), "--resume"] + FAST) == 0
    assert "skipped (--resume)" in capsys.readouterr().err


def test_batch_refuses_a_mask_and_an_empty_folder(tmp_path, capsys):
    (tmp_path / "a.png").write_bytes(b"x")
    (tmp_path / "b.png").write_bytes(b"x")
    assert cli_main(["run", str(tmp_path / "a.png"), str(tmp_path / "b.png"), "--mask", str(tmp_path / "a.png"),
                     "-o", str(tmp_path / "o")]) == 2
    assert "--mask" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert cli_main(["run", str(tmp_path / "empty"), "-o", str(tmp_path / "o")]) == 2
    assert "no photos" in capsys.readouterr().err


def test_cli_starts_without_torch():
    """``import pipeline.cli.app`` and ``hdhair --help`` load neither torch nor Warp."""
    code = ("import sys, pipeline.cli.app as a; from pipeline.cli.app import main; "
            "import contextlib, io\nwith contextlib.redirect_stdout(io.StringIO()): main(['--help'])\n"
            "print(sorted(m for m in ('torch', 'warp', 'cv2') if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert r.stdout.strip() == "[]"


def test_command_table_matches_the_registered_help():
    """The one-line help listed without importing a command group is the one it registers."""
    parser = build_parser(REGISTRARS)
    sub = parser._subparsers._group_actions[0]
    registered = {a.dest: a.help for a in sub._choices_actions}
    listed = {name: text for reg in REGISTRARS for name, text in reg.commands.items()}
    assert listed == registered
