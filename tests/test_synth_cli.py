"""``hdhair synth``: samples of every family (--styles), the contact sheet (--sheet), the
default mix left as dataset version 3, bad input refused before anything is written."""
import cv2
import numpy as np
import pytest

from pipeline.cli import app
from pipeline.cli.synth import parse_styles
from pipeline.data import dataset as DS
from pipeline.data import synth

NEW = ("ponytail", "bun", "braids", "coily", "long_curly")


def test_cli_builds_every_new_family_and_sheet(tmp_path, capsys):
    out, sheet = tmp_path / "ds", tmp_path / "sheet.png"
    rc = app.main(["synth", "--count", "5", "--out", str(out), "--styles", ",".join(NEW),
                   "--n-strands", "150", "--quiet", "--sheet", str(sheet)])
    assert rc == 0, capsys.readouterr().err
    styles = []
    for k in range(5):
        s = DS.load_sample(DS.sample_path(out, k))
        m = DS.sample_meta(s)
        styles.append(m["style"])
        assert m["source"] == "synth" and m["num_strands"] == 150
        assert s["mask_256"].sum() > 100 and s["occupancy"].sum() > 100
    assert styles == list(NEW)
    img = cv2.imread(str(sheet))
    assert img.shape == (5 * 256, 5 * 256, 3)  # a row per family: front, mask, orientation, side, photo
    rows = img.reshape(5, 256, 5, 256, 3)
    for r in range(5):
        assert np.abs(rows[r, :, 3].astype(int) - rows[r, :, 0].astype(int)).mean() > 2  # side != front
        assert rows[r, :, 4].std() > 5  # the photo panel has content
    assert np.abs(rows[0, :, 3].astype(int) - rows[1, :, 3].astype(int)).mean() > 1  # ponytail != bun


def test_default_mix_is_dataset_version_3(tmp_path):
    assert parse_styles("base") == synth.BASE_STYLES and len(synth.BASE_STYLES) == 7
    assert parse_styles("all") == synth.STYLES and parse_styles("bun, coily") == ("bun", "coily")
    # sample k = 7 of the default mix is styles[7 % 7] = buzz (with all 12 it would be ponytail)
    paths = DS.build_dataset(tmp_path, 8, seed=1, shard=(7, 8), progress=False, n_strands=100,
                             n_near=500, n_uniform=200, n_column=200, n_orient=8)
    assert DS.sample_meta(DS.load_sample(paths[0]))["style"] == "buzz"


@pytest.mark.parametrize("styles", ["mohawk", "bun,afro", ","])
def test_bad_styles_refused_before_writing(tmp_path, capsys, styles):
    out = tmp_path / "never"
    rc = app.main(["synth", "--count", "2", "--out", str(out), "--styles", styles, "--quiet"])
    assert rc == 2
    assert "--styles" in capsys.readouterr().err
    assert not out.exists()
