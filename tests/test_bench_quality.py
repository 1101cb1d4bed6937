"""Smoke test of bench/bench_quality.py: its ``--quick`` form on one tiny held-out sample
with tiny weights (an IRHairNet whose occupancy is everywhere on, a random GrowingNet), so
every stage runs: sample build, predict, both growers with both rootings, every metric,
the table. Checks the
JSON's structure, sane ranges and internal consistency, not fixed numbers."""
import json
import math

import numpy as np
import pytest
import torch
from script_loader import load_script

bq = load_script("bench/bench_quality.py")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    from nets.growingnet import GrowingNet
    from nets.growingnet import export_weights as export_gn
    from nets.irhairnet import IRHairNet, IRHairNetConfig
    from nets.irhairnet import export_weights as export_irh

    wdir = tmp_path_factory.mktemp("weights")
    torch.manual_seed(0)
    export_gn(GrowingNet(local_size=8, overlap=True), wdir / "growingnet.pt")
    irh = IRHairNet(IRHairNetConfig.tiny(fine=False))
    with torch.no_grad():
        irh.dec_occ[-1].bias.fill_(20.0)  # every queried voxel occupied: a field to grow in
    export_irh(irh, wdir / "irhairnet.pt")
    out = tmp_path_factory.mktemp("out")
    js, md = out / "quality.json", out / "quality.md"
    argv = ["--quick", "--data", str(out / "data"), "--weights", str(wdir), "--count", "1",
            "--strands", "150", "--gt-strands", "300", "--n-orient", "8", "--rootings", "scalp,volume", "--json", str(js), "--markdown", str(md)]
    res = bq.main(argv)
    return res, json.loads(js.read_text()), md.read_text(), out


def _numbers(obj, path="$"):
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _numbers(v, f"{path}.{k}")
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _numbers(v, f"{path}[{i}]")
    elif isinstance(obj, float):
        yield path, obj


def test_structure(run):
    res, data, _, out = run
    assert data["benchmark"] == "quality" and data["quick"] is True
    assert data["settings"]["count"] == 1 and data["settings"]["seed"] == bq.HELDOUT_SEED
    assert set(data["growers"]) == {"net", "trace", "net/volume", "trace/volume"}
    assert data["settings"]["rootings"] == ["scalp", "volume"]
    assert len(data["samples"]) == 1 and data["samples"][0]["dataset_seed"] == bq.HELDOUT_SEED
    assert data["samples"][0]["gt_strands"] == 300
    assert (out / "data" / "sample_000000.npz").is_file()
    assert data["published"]["SAFE-Hair"]["chamfer_mm"] == 3.28
    bad = [p for p, v in _numbers(data) if not math.isfinite(v)]
    assert not bad, bad
    assert res["markdown"] == data["markdown"]


def test_metric_ranges(run):
    _, data, _, _ = run
    for g, r in data["growers"].items():
        m = r["metrics"]
        for k in ("f_2mm_20deg", "f_3mm_30deg", "f_4mm_40deg", "f_invisible_4mm_40deg", "silhouette_iou",
                  "silhouette_iou_back", "export_success", "hidden_gt_share"):
            assert 0.0 <= m[k]["mean"] <= 1.0, (g, k)
            assert m[k]["mean"] == pytest.approx(np.mean(m[k]["per_sample"]))
        for k in ("2mm_20deg", "3mm_30deg", "4mm_40deg"):
            p, rc, f = (m[f"{x}_{k}"]["mean"] for x in ("precision", "recall", "f"))
            assert f == pytest.approx(2 * p * rc / (p + rc) if p + rc else 0.0)
        # looser thresholds match at least as much
        assert m["f_2mm_20deg"]["mean"] <= m["f_3mm_30deg"]["mean"] <= m["f_4mm_40deg"]["mean"]
        assert 0.0 < m["chamfer_mm"]["mean"] < 500.0
        assert 0 < m["num_strands"]["mean"] <= 150
        assert m["export_success"]["mean"] == 1.0 and m["export_formats_checked"]["mean"] >= 5
        for stage in ("grow", "chamfer", "f_score", "f_invisible", "silhouette", "export"):
            assert r["seconds"][stage]["mean"] > 0
    # a third of the ground truth or more lies behind the front layer and the head
    assert 0.2 < data["growers"]["trace"]["metrics"]["hidden_gt_share"]["mean"] < 0.95
    assert data["seconds"]["predict"]["mean"] > 0


def test_asset_columns(run):
    _, data, md, _ = run
    if not data["asset_metrics"]:
        assert "n/a" in md
        return
    for g, r in list(data["growers"].items()) + [("gt", data["ground_truth"])]:
        m = r["metrics"]
        for k in ("penetration_points", "penetration_strands", "valid_roots"):
            assert 0.0 <= m[k]["mean"] <= 1.0, (g, k)
        assert m["root_distance_mm_median"]["mean"] >= 0
    # the generator roots its strands on the scalp, and so does scalp rooting; volume
    # seeds in a field that fills the box do not start on it
    assert data["ground_truth"]["metrics"]["valid_roots"]["mean"] > 0.9
    for g in ("net", "trace"):
        scalp, vol = (data["growers"][k]["metrics"]["valid_roots"]["mean"] for k in (g, f"{g}/volume"))
        assert scalp >= 0.99 and vol < 0.5, (g, scalp, vol)


def test_markdown_table(run):
    _, data, md, _ = run
    rows = [ln for ln in md.splitlines() if ln.startswith("| ") and "---" not in ln]
    assert len(rows) == 1 + 4 + len(bq.PUBLISHED)
    for name, vals in bq.PUBLISHED.items():
        assert f"| {name} (published) |" in md and f"| {vals[0]:.2f} |" in md
    c = data["growers"]["trace"]["metrics"]["chamfer_mm"]["mean"]
    assert f"| hdhair Warp tracer | this project's held-out synthetic set" in md and f"{c:.2f}" in md
    assert "| hdhair Warp tracer, volume seeds (no rooting) |" in md
    assert "not comparable" in md


@pytest.mark.parametrize("argv", [["--count", "0"], ["--growers", "net,nope"], ["--strands", "-1"],
                                  ["--rootings", "skin"], ["--fit", "on,no-wings"]])
def test_bad_arguments(argv, tmp_path):
    with pytest.raises(SystemExit):
        bq.parse_args(["--data", str(tmp_path), "--json", str(tmp_path / "x.json")] + argv)


def test_training_seed_refused(tmp_path):
    with pytest.raises(SystemExit, match="training seed"):
        bq.main(["--data", str(tmp_path / "d"), "--json", str(tmp_path / "x.json"), "--seed", "9000", "--count", "1"])
    assert not (tmp_path / "d").exists()


def test_augmented_or_other_samples_refused(run, tmp_path):
    from pipeline.data.dataset import build_dataset

    _, _, _, out = run
    d = tmp_path / "aug"
    build_dataset(d, 1, seed=bq.HELDOUT_SEED, progress=False, n_strands=300, n_orient=8,
                  augment={"flip": True, "scale": 1.0, "rotation_deg": 0.0}, **bq.SAMPLE_POINTS)
    args = ["--count", "1", "--gt-strands", "300", "--json", str(tmp_path / "x.json")]
    with pytest.raises(SystemExit, match="augmentation"):
        bq.main(["--data", str(d)] + args)
    with pytest.raises(SystemExit, match="strands"):  # the quick run's folder holds 300-strand samples
        bq.main(["--data", str(out / "data"), "--count", "1", "--gt-strands", "400", "--json", str(tmp_path / "y.json")])
    assert not (tmp_path / "x.json").exists() and not (tmp_path / "y.json").exists()


def test_fit_ablation_keys():
    """``--fit no-PART`` runs the fit without one part, under its own key and label."""
    assert bq.run_key("net", "scalp", "on") == "net+fit" and bq.run_key("net", "scalp", True) == "net+fit"
    assert bq.run_key("trace", "scalp", "off") == "trace" and bq.run_key("trace", "volume", "on") == "trace/volume+fit"
    assert bq.run_key("trace", "scalp", "no-cover") == "trace+fit-no-cover"
    assert bq.run_label("trace+fit-no-cover") == "hdhair Warp tracer, photo fit without cover"
    assert bq.run_label("net+fit") == "hdhair GrowingNet, photo fit"
    sw = bq.fit_switches("no-trim")
    assert sw["trim"] is False and all(v for k, v in sw.items() if k != "trim")
    assert all(bq.fit_switches("on").values())
