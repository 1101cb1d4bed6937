"""The main job end to end on CPU with the shipped weights: photo in, files out."""
import json
import math

import numpy as np
import pytest
import torch

from kernels.grid import HairGrid
from pipeline.cli.app import main as cli_main
from pipeline.io import load_strands
from pipeline.job.run import EXAMPLE_IMAGE, WEIGHTS_DIR, RunError, run

SHIPPED = [WEIGHTS_DIR / "irhairnet.pt", WEIGHTS_DIR / "growingnet.pt"]


def test_shipped_weights_load_weights_only():
    from nets.growingnet import load_growingnet
    from nets.irhairnet import load_irhairnet

    for p in SHIPPED:
        assert p.is_file(), f"shipped weights missing: {p}"
        obj = torch.load(p, map_location="cpu", weights_only=True)
        assert isinstance(obj, dict)
    total = sum(p.stat().st_size for p in SHIPPED)
    assert total < 60e6
    m = load_irhairnet(SHIPPED[0], "cpu")
    g = load_growingnet(SHIPPED[1], "cpu")
    assert not m.training and sum(p.numel() for p in m.parameters()) > 0
    assert g.local_size in (4, 8, 16, 32)


def test_networks_are_loaded_once_per_file_and_reloaded_when_it_changes(tmp_path):
    """``cached_model`` (the cache behind ``predict`` and the growers: ``hdhair serve``'s
    workers load each network once): the same object while the file is unchanged, a fresh
    load with the file's new weights once it is rewritten."""
    import shutil

    from nets.growingnet import export_weights, load_growingnet
    from pipeline.job.models import cached_model as load_model

    p = tmp_path / "growingnet.pt"
    shutil.copy(SHIPPED[1], p)
    a = load_model(load_growingnet, p, torch.device("cpu"))
    assert load_model(load_growingnet, p, torch.device("cpu")) is a
    g = load_growingnet(p, "cpu")
    with torch.no_grad():
        for t in g.parameters():
            t.mul_(0.5)
    export_weights(g, p)
    b = load_model(load_growingnet, p, torch.device("cpu"))
    assert b is not a
    pa, pb = next(a.parameters()), next(b.parameters())
    torch.testing.assert_close(pb, 0.5 * pa, rtol=2e-3, atol=1e-6)  # the new file's weights (fp16 export)


@pytest.fixture(scope="module")
def trace_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run_trace")
    res = run(EXAMPLE_IMAGE, out_dir=out, grower="trace", n_strands=400, device="cpu",
              formats=("data", "hair", "ply", "npz"))
    return res, out


def test_end_to_end_trace(trace_run):
    res, out = trace_run
    g = HairGrid.default()
    s = res.strands
    assert s.num_strands > 50
    assert np.isfinite(s.points).all() and g.contains_world(s.points).all()
    # rooted on the scalp, never inside the head (the reference bust's own SDF)
    from pipeline.data.bust import bust_sdf_reference

    assert bust_sdf_reference(s.points).min() > 0
    assert res.report["asset"]["valid_roots"] >= 0.995
    # the groom attributes reach the writers (npz holds all four)
    from pipeline.io import load_strands_file

    back, attrs = load_strands_file(out / "strands.npz")
    assert back.equals(s)
    np.testing.assert_allclose(attrs["widths"], res.groom.widths)
    np.testing.assert_array_equal(attrs["guide"], res.groom.guide)
    np.testing.assert_array_equal(attrs["group_id"], res.groom.group_id)
    np.testing.assert_allclose(attrs["color"], res.groom.color, atol=1e-6)
    # files load back
    for ext in ("data", "npz"):
        back = load_strands(out / f"strands.{ext}")
        assert back.equals(s)
    for ext in ("hair", "ply"):
        back = load_strands(out / f"strands.{ext}")
        assert back.num_strands == s.num_strands and np.allclose(back.points, s.points, atol=1e-6)
    rep = json.loads((out / "report.json").read_text())
    assert rep["num_strands"] == s.num_strands and rep["all_points_in_grid"] is True
    for k in ("orientation_l1", "angle_error_deg"):
        assert math.isfinite(rep["metrics"][k])
    assert 0 <= rep["metrics"]["orientation_l1"] <= 2 and 0 <= rep["metrics"]["angle_error_deg"] <= 90
    assert all(math.isfinite(v) and v >= 0 for v in rep["timings_s"].values())
    for name in ("preview_views.png", "preview_fields.png", "preview_photo.png", "fields.npz"):
        assert (out / name).is_file() and (out / name).stat().st_size > 1000
    # nothing half-written is left behind
    assert not [p for p in out.iterdir() if p.name.startswith(".")]


def test_end_to_end_net_grower(tmp_path):
    res = run(EXAMPLE_IMAGE, out_dir=None, grower="net", n_strands=200, device="cpu")
    g = HairGrid.default()
    assert res.strands.num_strands > 10
    assert g.contains_world(res.strands.points).all()
    assert res.report["grower"] == "net" and res.files == {}


def test_bad_inputs_leave_nothing(tmp_path):
    bad = tmp_path / "not_an_image.png"
    bad.write_bytes(b"this is not a png")
    out = tmp_path / "out"
    with pytest.raises(ValueError):
        run(bad, out_dir=out)
    assert not out.exists() or not any(out.iterdir())
    with pytest.raises(RunError, match="grower"):
        run(EXAMPLE_IMAGE, grower="magic")
    with pytest.raises(RunError, match="n_strands"):
        run(EXAMPLE_IMAGE, n_strands=0)
    with pytest.raises(RunError, match="format"):
        run(EXAMPLE_IMAGE, formats=("xyz",))
    noise = (np.random.default_rng(0).random((200, 200, 3)) * 255).astype(np.uint8)
    with pytest.raises(ValueError, match="face"):
        run(noise, out_dir=out)
    assert not out.exists() or not any(out.iterdir())


def test_cli_run_errors(tmp_path, capsys):
    code = cli_main(["run", str(tmp_path / "missing.jpg"), "-o", str(tmp_path / "o")])
    assert code == 2
    err = capsys.readouterr().err
    assert "hdhair: error:" in err and "missing.jpg" in err
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_cli_run_rooting_flag(tmp_path, capsys, trace_run):
    """``--rooting`` defaults to scalp; ``--rooting volume`` runs the unrooted growth (its
    roots float in the volume, not on the scalp), an unknown value is a usage error."""
    from pipeline.cli.app import build_parser

    assert build_parser().parse_args(["run"]).rooting == "scalp"
    assert cli_main(["run", "--rooting", "skin", "-o", str(tmp_path / "bad")]) == 2
    assert "invalid choice: 'skin'" in capsys.readouterr().err
    out = tmp_path / "vol"
    code = cli_main(["run", "--grower", "trace", "--strands", "400", "--rooting", "volume", "--no-previews",
                     "--format", "npz", "-o", str(out)])
    assert code == 0
    cap = capsys.readouterr()
    from pipeline.job.run import stages_for

    stages = stages_for("trace", fit=True, rooting="volume")  # the progress counter counts the job's stages
    n = len(stages)
    assert stages == ["preprocess", "irhairnet", "fit", "grow_trace", "curl", "groom", "metrics", "write"]
    assert f"[1/{n}] preprocess" in cap.err and f"[4/{n}] grow_trace" in cap.err and f"[{n}/{n}] write" in cap.err
    rep = json.loads((out / "report.json").read_text())
    assert rep["asset"]["rooting"] == "volume" and "roots_placed" not in rep["asset"]
    scalp_rep = trace_run[0].report["asset"]  # the same photo and strands through run(), default rooting
    assert scalp_rep["rooting"] == "scalp" and scalp_rep["valid_roots"] >= 0.995
    assert rep["asset"]["valid_roots"] < 0.5
    assert f"roots on the scalp {100 * rep['asset']['valid_roots']:.1f} %" in cap.out


def test_cli_options_are_the_jobs(capsys):
    """``hdhair run``'s choices and defaults are the job's constants, which are ``run()``'s
    own defaults (one source: pipeline.job.run); ``hdhair --version`` is the package's."""
    import argparse
    import importlib.metadata
    import inspect

    from pipeline.cli.app import build_parser
    from pipeline.job import run as job

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices["run"]
    opts = {a.dest: a for a in sub._actions}
    sig = {k: v.default for k, v in inspect.signature(job.run).parameters.items()}
    assert tuple(opts["grower"].choices) == job.GROWERS and opts["grower"].default == job.DEFAULT_GROWER
    assert tuple(opts["rooting"].choices) == job.ROOTINGS and opts["rooting"].default == job.DEFAULT_ROOTING
    assert tuple(opts["resolution"].choices) == job.RESOLUTIONS
    assert opts["strands"].default == job.DEFAULT_STRANDS
    assert opts["fit"].default is job.DEFAULT_FIT is sig["fit"]
    assert tuple(opts["format"].default.split(",")) == job.DEFAULT_FORMATS
    assert all(f in opts["format"].help for f in job.KNOWN_FORMATS)
    assert (sig["grower"], sig["rooting"], sig["n_strands"], sig["resolution"], tuple(sig["formats"])) == (
        job.DEFAULT_GROWER, job.DEFAULT_ROOTING, job.DEFAULT_STRANDS, opts["resolution"].default,
        job.DEFAULT_FORMATS)
    assert cli_main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"hdhair {importlib.metadata.version('hdhair')}"


def test_orient_roots_puts_the_scalp_end_first():
    from kernels.strands import Strands
    from pipeline.data.bust import bust_sdf, head_center
    from pipeline.job.run import orient_roots

    c = np.asarray(head_center())
    top = c + [0.0, 0.10, 0.0]  # just above the scalp
    out = c + [0.0, 0.20, 0.0]  # further out
    line = np.linspace(top, out, 5)
    s = Strands.from_list([line, line[::-1], line[:1]])
    r = orient_roots(s)
    for i in range(2):
        assert bust_sdf(r[i][:1])[0] <= bust_sdf(r[i][-1:])[0]
        np.testing.assert_allclose(r[i], line.astype(np.float32))
    np.testing.assert_allclose(r[2], line[:1].astype(np.float32))


def test_bust_prior_is_a_shell_around_the_bust():
    from pipeline.data.bust import bust_sdf
    from pipeline.job.run import BUST_PRIOR_MAX_M, bust_prior

    g = HairGrid.default()
    prior = bust_prior(g).numpy()
    c = g.voxel_centers().reshape(-1, 3)
    rng = np.random.default_rng(0)
    pick = rng.choice(len(c), 20000, replace=False)
    d = np.asarray(bust_sdf(c[pick]))
    inside_shell = (d >= 0) & (d <= BUST_PRIOR_MAX_M)
    np.testing.assert_array_equal(prior.reshape(-1)[pick], inside_shell)
    assert 0.05 < prior.mean() < 0.9


@pytest.mark.parametrize("grower", ["trace", "net"])
def test_growers_reach_the_length_of_long_hair(grower):
    """On the voxelized ground truth of a long style, strands grown by the pipeline are as
    long as the ground truth's: both growers get GROWTH_REACH_M each way. (The tracer
    used to stop at 100 half-voxel steps each way, 0.57 m in all, and its strands averaged
    80 % of the ground truth's length.)"""
    from kernels.fill import fill_holes
    from kernels.voxelize import voxelize
    from pipeline.data.synth import generate
    from pipeline.job.run import GROWTH_REACH_M, grow, growth_steps

    grid = HairGrid(1)
    gt = generate("long_straight", seed=0, n_strands=4000, points_per_strand=100)
    vf = voxelize(gt.to_torch("cpu"), grid)
    ori, occ = fill_holes(vf.orientation, vf.occupancy)
    strands = grow(ori, occ, grid, grower=grower, n_strands=3000, seed=0, device="cpu")
    lg, ls = gt.lengths(), strands.lengths()
    # grown from the scalp like the ground truth, and never through the head
    from pipeline.metrics.asset import asset_metrics

    a = asset_metrics(strands)
    assert a["num_strands"] == 3000 and a["valid_roots"] == 1.0 and a["penetration_points"] == 0.0
    old_cap = 2 * 100 * 0.5 * grid.voxel_size
    assert lg.max() > old_cap  # the style is long enough to tell
    assert ls.mean() == pytest.approx(lg.mean(), rel=0.12)
    assert (ls > old_cap).mean() > 0.05
    assert ls.max() <= 2 * GROWTH_REACH_M + 2 * grid.voxel_size
    # the reach is in metres: finer grids take proportionally more steps
    assert [growth_steps(HairGrid(r), 0.5) for r in (1, 2, 4)] == [200, 400, 800]
    assert [growth_steps(HairGrid(r), 1.0) for r in (1, 2, 4)] == [100, 200, 400]


def test_run_writes_the_viewer_page(trace_run):
    """``viewer.html``: the run's strands (int16 against their box), the aligned photo and its mask."""
    import base64
    import re

    res, out = trace_run
    html = (out / "viewer.html").read_text()
    assert "http://" not in html and "https://" not in html
    d = json.loads(re.search(r'id="hdhair-data">(.*?)</script>', html, re.S).group(1))
    s = res.strands
    assert d["meta"]["num_strands"] == s.num_strands and d["meta"]["num_points"] == s.num_points
    from pipeline.viewer.page import decode_points

    counts = np.frombuffer(base64.b64decode(d["counts"]), "<u4")
    q = decode_points(base64.b64decode(d["points"]), counts).astype(np.float64)
    back = np.asarray(d["lo"]) + (q + 32768) * np.asarray(d["step"])
    assert np.abs(back - s.points).max() <= max(d["step"]) / 2 + 1e-6
    assert d["photo"].startswith("data:image/jpeg;base64,") and d["mask"].startswith("data:image/png;base64,")
