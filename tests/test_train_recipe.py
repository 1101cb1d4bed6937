"""The training recipe's CPU variant, a few steps of every stage, end to end."""
import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from script_loader import load_script

ROOT = Path(__file__).resolve().parents[1]
RECIPE = [sys.executable, str(ROOT / "scripts" / "train_recipe.py")]


def _run(*args):
    out = subprocess.run(RECIPE + [str(a) for a in args], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    lines = [l for l in out.stdout.splitlines() if l.startswith("{")]
    return json.loads(lines[-1]) if lines and lines[-1].endswith("}") else out.stdout


@pytest.fixture(scope="module")
def recipe_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("recipe")
    data, run, weights = root / "data", root / "run", root / "weights"
    info = _run("data", "--out", data, "--count", 2, "--seed", 3, "--workers", 1, "--n-strands", 600,
                "--styles", "ponytail,bun", "--render", "photo")
    assert info["samples"] == 2
    from pipeline.data.dataset import load_sample

    metas = [json.loads(str(load_sample(p)["meta"])) for p in sorted(data.glob("sample_*.npz"))]
    assert [(m["style"], m["render"]) for m in metas] == [("ponytail", "photo"), ("bun", "photo")]
    common = ["--data", data, "--run", run, "--config", "tiny", "--batch", 1, "--points", 512,
              "--workers", 0, "--device", "cpu", "--time-limit", 120]
    c = _run("coarse", *common, "--max-steps", 3, "--chunk", 2)
    f = _run("fine", *common, "--max-steps", 2, "--chunk", 2, "--luminance-blur", 3)  # the photo-like input option
    g = _run("growing", "--data", data, "--run", run, "--max-steps", 4, "--chunk", 2,
             "--batch-points", 256, "--device", "cpu", "--time-limit", 120)
    cal = _run("calibrate", "--data", data, "--run", run, "--which", "fine", "--max-samples", 1,
               "--device", "cpu")
    _run("eval", "--data", data, "--run", run, "--max-samples", 1, "--device", "cpu",
         "--json", run / "eval.json")
    _run("export", "--run", run, "--out", weights)
    return {"coarse": c, "fine": f, "growing": g, "calibrate": cal, "run": run, "weights": weights}


def test_stages_reach_their_step_budgets(recipe_run):
    assert recipe_run["coarse"]["to_step"] == 3 and recipe_run["fine"]["to_step"] == 2
    assert recipe_run["growing"]["to_step"] == 4
    assert {recipe_run[k]["stopped_by"] for k in ("coarse", "fine", "growing")} == {"max-steps"}
    assert 0 < recipe_run["calibrate"]["threshold"] < 1


def test_exported_weights_load_and_carry_the_threshold(recipe_run):
    from nets.growingnet import load_growingnet
    from nets.irhairnet import load_irhairnet

    w = recipe_run["weights"]
    m = load_irhairnet(w / "irhairnet.pt")
    assert m.stage == "fine" and m.occupancy_threshold == recipe_run["calibrate"]["threshold"]
    assert load_growingnet(w / "growingnet.pt").local_size == 8
    ev = json.loads((recipe_run["run"] / "eval.json").read_text())
    fine = ev["irhairnet_fine_with_fine"]["fine"]
    assert all(0.0 <= fine[k] <= 1.0 for k in ("precision", "recall", "iou"))
    assert torch.isfinite(torch.tensor(fine["orientation_l2"]))


def test_resume_continues_from_the_checkpoint(recipe_run, tmp_path):
    run = recipe_run["run"]
    data = run.parent / "data"
    again = _run("coarse", "--data", data, "--run", run, "--config", "tiny", "--batch", 1, "--points", 512,
                 "--workers", 0, "--device", "cpu", "--time-limit", 120, "--max-steps", 5, "--chunk", 2)
    assert again["from_step"] == 3 and again["to_step"] == 5


def test_init_starts_a_fresh_run_from_exported_weights(recipe_run, tmp_path):
    """``--init`` warm-starts a run without a checkpoint: after 2 small steps the weights are
    still those of the init file, which is shifted by 0.25 so that no seeded start is near it."""
    from nets.irhairnet import export_weights, load_irhairnet

    data = recipe_run["run"].parent / "data"
    m = load_irhairnet(recipe_run["weights"] / "irhairnet.pt")
    with torch.no_grad():
        for p in m.parameters():
            p.add_(0.25)
    init = tmp_path / "shifted.pt"
    export_weights(m, init, fp16=True)
    run = tmp_path / "warm"
    res = _run("coarse", "--data", data, "--run", run, "--config", "tiny", "--batch", 1, "--points", 512,
               "--workers", 0, "--device", "cpu", "--time-limit", 120, "--max-steps", 2, "--chunk", 2,
               "--lr", 1e-5, "--init", init)
    assert res["from_step"] == 0 and res["to_step"] == 2
    a = load_irhairnet(init).state_dict()
    b = load_irhairnet(run / "irhairnet_coarse.pt").state_dict()
    assert max(float((a[k].float() - b[k].float()).abs().max()) for k in a) < 1e-2


def test_no_vifu_ablation_trains_and_exports_its_config(recipe_run, tmp_path):
    from nets.irhairnet import load_irhairnet

    data, run = recipe_run["run"].parent / "data", tmp_path / "novifu"
    res = _run("coarse", "--data", data, "--run", run, "--config", "tiny", "--batch", 1, "--points", 512,
               "--workers", 0, "--device", "cpu", "--time-limit", 120, "--max-steps", 1, "--chunk", 1,
               "--no-vifu")
    assert res["to_step"] == 1
    assert load_irhairnet(run / "irhairnet_coarse.pt").config.vifu is False
    assert load_irhairnet(recipe_run["weights"] / "irhairnet.pt").config.vifu is True


@pytest.mark.parametrize("stage", ["data", "coarse"])
def test_time_limit_must_be_positive(tmp_path, stage):
    args = (["--out", tmp_path / "d", "--count", 1] if stage == "data"
            else ["--data", tmp_path, "--run", tmp_path / "r"])
    out = subprocess.run(RECIPE + [stage] + [str(a) for a in args] + ["--time-limit", "-1"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "--time-limit must be > 0" in out.stderr
    assert not (tmp_path / "d").exists() and not (tmp_path / "r").exists()


def test_preload_trains_the_same_steps_as_the_loader(recipe_run, tmp_path):
    """--preload (samples held in memory, no loader processes) trains exactly as reading each
    batch from disk does."""
    from nets.irhairnet import load_irhairnet

    data = recipe_run["run"].parent / "data"
    common = ["--data", data, "--config", "tiny", "--batch", 1, "--points", 512, "--device", "cpu",
              "--time-limit", 120, "--max-steps", 2, "--chunk", 1]
    out = subprocess.run(RECIPE + [str(a) for a in ["coarse", "--run", tmp_path / "pre", "--workers", 2,
                                                     "--preload", *common]],
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    pre = [json.loads(l) for l in out.stdout.splitlines() if l.startswith('{"stage": "preload"')]
    assert [p["samples"] for p in pre] == [2, 2] and pre[0]["megabytes"] > 1  # one line per chunk
    _run("coarse", "--run", tmp_path / "plain", "--workers", 0, *common)
    a = load_irhairnet(tmp_path / "pre" / "irhairnet_coarse.pt").state_dict()
    b = load_irhairnet(tmp_path / "plain" / "irhairnet_coarse.pt").state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize("time_limit, max_steps, expect", [
    (25.0, 100, (4, "time-limit")),   # chunks end at t=10, 20; 5 s left < 1.3 * 10 s
    (1.0, 100, (2, "time-limit")),    # the first chunk runs even past the limit
    (1000.0, 5, (5, "max-steps")),    # 2 + 2 + 1 steps
])
def test_time_box_says_which_budget_ended(monkeypatch, time_limit, max_steps, expect):
    mod = load_script("scripts/train_recipe.py", "train_recipe_mod")
    clock = [0.0]
    monkeypatch.setattr(mod.time, "time", lambda: clock[0])
    calls = []

    def chunk(target):  # each chunk takes 10 fake seconds
        calls.append(target)
        clock[0] += 10.0
        return target

    assert mod._time_boxed(chunk, 0, 2, time_limit, max_steps) == expect
    assert calls[-1] == expect[0]


def test_a_run_takes_in_samples_written_while_it_trains(recipe_run, tmp_path, monkeypatch, capsys):
    """The streamed GPU jobs (``scripts/gpu/train.sh``) build samples into the folder a run
    trains from: every chunk re-lists it, so a sample that appears after the first chunk is preloaded by the next."""
    import shutil

    import nets.train_irhairnet as T

    data, aside = tmp_path / "data", tmp_path / "aside"
    shutil.copytree(recipe_run["run"].parent / "data", data)
    shutil.copytree(data, aside)
    assert _run("data", "--out", aside, "--count", 3, "--seed", 3, "--workers", 1,
                "--n-strands", 600, "--styles", "ponytail,bun", "--render", "photo")["built_now"] == 1
    real, calls = T.train_irhairnet, []

    def train_then_write(ds, *args, **kwargs):
        calls.append(len(ds))
        res = real(ds, *args, **kwargs)
        if len(calls) == 1:  # a builder finishes a sample during the first chunk
            shutil.copy(aside / "sample_000002.npz", data / "sample_000002.npz")
        return res

    monkeypatch.setattr(T, "train_irhairnet", train_then_write)
    mod = load_script("scripts/train_recipe.py", "train_recipe_mod")
    mod.main([str(a) for a in ["coarse", "--data", data, "--run", tmp_path / "run", "--config", "tiny",
                               "--batch", 1, "--points", 512, "--workers", 1, "--preload", "--device", "cpu",
                               "--time-limit", 120, "--max-steps", 2, "--chunk", 1]])
    lines = [json.loads(l) for l in capsys.readouterr().out.splitlines() if l.startswith("{")]
    assert calls == [2, 3]
    assert [l["samples"] for l in lines if l["stage"] == "preload"] == [2, 3]
    assert lines[-1]["stage"] == "coarse" and lines[-1]["to_step"] == 2


def test_data_light_option_reaches_the_samples(tmp_path):
    """``data --light random`` builds samples lit by draw_light(sample seed)."""
    from pipeline.data import dataset as DS

    out = tmp_path / "lit"
    info = _run("data", "--out", out, "--count", 1, "--seed", 4, "--workers", 1, "--n-strands", 300,
                "--light", "random")
    assert info["samples"] == 1
    m = DS.sample_meta(DS.load_sample(out / "sample_000000.npz"))
    assert m["light"] == "random"
    assert m["light_dir"] == pytest.approx(list(DS.draw_light(DS.sample_seed(4, 0))))


def test_data_refuses_an_unknown_style_before_writing(tmp_path):
    out = subprocess.run(RECIPE + ["data", "--out", str(tmp_path / "d"), "--count", "1", "--styles", "short,mohawk"],
                         capture_output=True, text=True, timeout=600)
    assert out.returncode != 0 and "unknown style(s) ['mohawk']" in out.stderr
    assert not (tmp_path / "d").exists()
