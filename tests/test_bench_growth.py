"""Smoke test of bench/bench_growth.py: one ``--quick`` run (tiny sizes) with a weights
folder holding a GrowingNet local-16 file, a corrupt GrowingNet file and a tiny
IRHairNet, so every path runs: weights found by config, in-bench training of the local-8
model, random-init growers, the IRHairNet field. Checks the JSON against plain numpy
recomputation of its medians, throughputs and F1 values."""
import json
import math

import numpy as np
import pytest
import torch
from script_loader import load_script

COUNT = 48


bg = load_script("bench/bench_growth.py")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    from nets.growingnet import GrowingNet
    from nets.growingnet import export_weights as export_gn
    from nets.irhairnet import IRHairNet, IRHairNetConfig
    from nets.irhairnet import export_weights as export_irh

    wdir = tmp_path_factory.mktemp("weights")
    torch.manual_seed(0)
    export_gn(GrowingNet(local_size=16, overlap=True), wdir / "growingnet_ls16.pt")
    (wdir / "growingnet_broken.pt").write_bytes(b"not a torch file")
    irh = IRHairNet(IRHairNetConfig.tiny(fine=False))
    with torch.no_grad():
        irh.dec_occ[-1].bias.fill_(20.0)  # every voxel occupied: a field to grow in
    export_irh(irh, wdir / "irhairnet.pt")
    out = tmp_path_factory.mktemp("out")
    js, md = out / "growth.json", out / "growth.md"
    res = bg.main(["--quick", "--device", "cpu", "--json", str(js), "--markdown", str(md),
                   "--weights", str(wdir), "--counts", str(COUNT), "--save-trained", str(out / "gn8.pt")])
    return res, json.loads(js.read_text()), md.read_text(), wdir


def _finite_numbers(obj, path="$"):
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _finite_numbers(v, f"{path}.{k}")
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _finite_numbers(v, f"{path}[{i}]")
    elif isinstance(obj, float):
        yield path, obj


def test_json_keys_and_finite(run):
    res, data, _, _ = run
    assert data["benchmark"] == "growth" and data["quick"] is True
    env = data["environment"]
    for k in ("device", "device_name", "torch", "warp", "cpu_model", "cpu_count", "load_avg_start",
              "load_avg_end"):
        assert k in env
    assert env["torch"] == torch.__version__
    assert data["settings"]["counts"] == [COUNT]
    assert data["paper_seconds"] == {"tracer": 10.57, "gn8": 1.21, "gn8_no_overlap": 0.25,
                                     "gn4": 5.75, "gn16": 1.13, "gn32": 1.04}
    bad = [p for p, v in _finite_numbers(data) if not math.isfinite(v)]
    assert not bad, bad
    assert set(data["fields"]) == {"synthetic", "irhairnet"}
    assert res["settings"] == data["settings"]


def test_timings_match_numpy(run):
    _, data, _, _ = run
    runs = data["settings"]["runs"]
    for fname in ("synthetic", "irhairnet"):
        f = data["fields"][fname]
        assert "skipped" not in f and f["occupied_voxels"] > 0
        growers = f["counts"][str(COUNT)]["growers"]
        assert list(growers) == list(bg.GROWERS)
        for k, r in growers.items():
            assert len(r["runs_s"]) == runs
            assert r["median_s"] == pytest.approx(float(np.median(r["runs_s"])), rel=1e-12)
            assert r["median_s"] > 0 and r["warmup_s"] > 0
            assert r["strands_per_s"] == pytest.approx(COUNT / r["median_s"], rel=1e-9)
            assert 0 <= r["num_strands"] <= COUNT
            assert r["num_points"] >= 2 * r["num_strands"]
            if k == "tracer":
                assert "fixed_work" not in r
            else:
                fw = r["fixed_work"]
                assert len(fw["runs_s"]) == data["settings"]["fixed_runs"] >= 1
                assert fw["median_s"] == pytest.approx(float(np.median(fw["runs_s"])), rel=1e-12)
                assert fw["point_steps"] == 2 * data["settings"]["steps"] * COUNT


def test_models_and_fidelity(run):
    _, data, _, wdir = run
    m = data["models"]
    assert m["gn8"]["trained"] and m["gn8"]["trained_in_bench"]
    t = m["gn8"]["training"]
    assert t["steps"] >= 2 and t["final_loss"] > 0
    from nets.growingnet import load_growingnet

    saved = load_growingnet(m["gn8"]["saved_to"])
    assert saved.config == {"local_size": 8, "overlap": True, "step_size": 1.0}
    assert m["gn16"] == {"local_size": 16, "overlap": True, "trained": True, "trained_in_bench": False,
                         "weights": str(wdir / "growingnet_ls16.pt"), "step_size": 1.0}
    for k in ("gn8_no_overlap", "gn4", "gn32"):
        assert m[k]["trained"] is False and m[k]["weights"] is None
    assert str(wdir / "growingnet_broken.pt") in data["weights_errors"]
    growers = data["fields"]["synthetic"]["counts"][str(COUNT)]["growers"]
    for k, r in growers.items():
        if k in ("tracer", "gn8", "gn16"):
            assert r["trained"]
            fids = [r["fidelity_vs_gt"]] + ([r["fidelity_vs_tracer"]] if k != "tracer" else [])
            for fid in fids:
                assert set(fid) == {"2mm_20deg", "3mm_30deg", "4mm_40deg"}
                for v in fid.values():
                    p, rc, f1 = v["precision"], v["recall"], v["f1"]
                    assert 0 <= p <= 1 and 0 <= rc <= 1
                    assert f1 == pytest.approx(2 * p * rc / (p + rc) if p + rc else 0.0)
            # looser thresholds can only match more points
            g = r["fidelity_vs_gt"]
            assert g["2mm_20deg"]["precision"] <= g["3mm_30deg"]["precision"] <= g["4mm_40deg"]["precision"]
        else:
            assert not r["trained"] and "fidelity_vs_gt" not in r and "fidelity_vs_tracer" not in r


def test_markdown_table(run):
    res, data, md, _ = run
    assert md.strip() == data["markdown"].strip() == res["markdown"].strip()
    rows = [ln for ln in md.splitlines() if ln.startswith("| ") and "paper" not in ln]
    assert len(rows) == 2 * len(bg.GROWERS)
    for paper in ("10.57", "1.21", "0.25", "5.75", "1.13", "1.04"):
        assert f"| {paper} |" in md
    r = data["fields"]["synthetic"]["counts"][str(COUNT)]["growers"]["tracer"]
    assert f"{r['median_s']:.3f} ({r['strands_per_s']:,.0f})" in md
    fw = data["fields"]["synthetic"]["counts"][str(COUNT)]["growers"]["gn8"]["fixed_work"]
    assert f" {fw['median_s']:.3f} |" in md
    assert "GrowingNet local 4 *" in md and "GrowingNet local 16 *" not in md


@pytest.mark.parametrize("argv", [["--counts", "0"], ["--counts", "10k"], ["--growers", "tracer,nope"],
                                  ["--runs", "0"], ["--steps", "-3"], ["--fixed-runs", "-1"]])
def test_bad_arguments(argv, tmp_path):
    with pytest.raises(SystemExit):
        bg.parse_args(["--json", str(tmp_path / "x.json")] + argv)
