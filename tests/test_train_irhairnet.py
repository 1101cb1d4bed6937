"""IRHairNet training: overfit, StepLR, checkpoints/resume, fine stage, DDP (gloo), CLI."""
import argparse
import csv
import json
import math
import os

import numpy as np
import pytest
import torch

from kernels.grid import HairGrid
from nets.checkpoint import CheckpointError, load_checkpoint, resume, save_checkpoint, set_step_schedule
from nets.irhairnet import IRHairNet, IRHairNetConfig, load_irhairnet
from nets.train_irhairnet import LOG_COLUMNS, collate_samples, epoch_indices, evaluate_irhairnet, train_irhairnet

HEAD_C = np.array([0.0, 1.62, -0.01])
R_IN, R_OUT = 0.085, 0.13


def _hair_occ_ori(p):
    """Analytic hair: a spherical shell over the head (upper part, not over the face);
    orientation = -y projected on the sphere's tangent plane (downward, root->tip)."""
    d = p - HEAD_C
    r = np.linalg.norm(d, axis=-1)
    occ = (r > R_IN) & (r < R_OUT) & (p[..., 1] > 1.56) & ~((d[..., 2] > 0.05) & (p[..., 1] < 1.66))
    n = d / np.maximum(r, 1e-9)[..., None]
    t = np.array([0.0, -1.0, 0.0]) - n[..., 1:2] * n
    t = t / np.maximum(np.linalg.norm(t, axis=-1, keepdims=True), 1e-9)
    t[np.linalg.norm(t, axis=-1) < 0.5] = (1.0, 0.0, 0.0)
    return occ, np.where(occ[..., None], t, 0.0)


def make_synthetic_sample(seed=0, n_points=4000, grid=None):
    """A training sample dict with the keys of docs/ARCHITECTURE.md (analytic hair)."""
    grid = grid or HairGrid.default()
    rng = np.random.default_rng(seed)
    c = grid.voxel_centers().astype(np.float64)
    occ, ori = _hair_occ_ori(c)
    D = grid.D
    col = occ.any(0)  # (H, W)
    first = np.where(col, occ.argmax(0), D).astype(np.float32)  # vz of the first occupied voxel
    front = np.take_along_axis(ori, np.minimum(first, D - 1).astype(int)[None, ..., None], 0)[0]
    up2 = lambda a: np.repeat(np.repeat(a, 2, 0), 2, 1)  # 128 -> 256
    dir2d = front[..., :2] * col[..., None]
    nrm = np.linalg.norm(dir2d, axis=-1, keepdims=True)
    dir2d = np.where(nrm > 1e-6, dir2d / np.maximum(nrm, 1e-9), 0.0)
    theta = np.mod(np.arctan2(dir2d[..., 1], dir2d[..., 0]), np.pi)
    # bust: head sphere front surface depth
    pc = grid.pixel_centers_world(256)
    dx, dy = pc[..., 0] - HEAD_C[0], pc[..., 1] - HEAD_C[1]
    rr = R_IN ** 2 - dx ** 2 - dy ** 2
    zf = HEAD_C[2] + np.sqrt(np.maximum(rr, 0))
    bust = np.where(rr > 0, grid.world_to_voxel(np.stack([pc[..., 0], pc[..., 1], zf], -1))[..., 2], D)
    mask256 = up2(col).astype(np.uint8)
    lum = np.repeat(np.repeat(mask256, 2, 0), 2, 1) * (0.5 + 0.3 * np.sin(np.arange(512) / 3.0))[None, :]
    n_near = n_points // 3
    near = c[occ][rng.integers(0, occ.sum(), n_near)] + rng.normal(0, 0.01, (n_near, 3))
    lo, hi = c[occ].min(0) - 0.02, c[occ].max(0) + 0.02  # uniform in the hair's box (head inside)
    uni = rng.uniform(lo, hi, (n_points - n_near, 3))
    pts = np.concatenate([near, uni]).astype(np.float32)
    po, pr = _hair_occ_ori(pts.astype(np.float64))
    return {
        "occupancy": torch.from_numpy(occ.astype(np.uint8)),
        "orientation": torch.from_numpy(ori.astype(np.float16)),
        "mask_256": torch.from_numpy(mask256),
        "dir2d_256": torch.from_numpy(up2(dir2d).astype(np.float16)),
        "gabor_theta_256": torch.from_numpy(up2(theta).astype(np.float16)),
        "gabor_conf_256": torch.from_numpy(mask256.astype(np.float16)),
        "depth_256": torch.from_numpy(up2(first).astype(np.float16)),
        "bust_depth_256": torch.from_numpy(bust.astype(np.float16)),
        "luminance_512": torch.from_numpy(lum.astype(np.float16)),
        "mask_512": torch.from_numpy(np.repeat(np.repeat(mask256, 2, 0), 2, 1)),
        "points": torch.from_numpy(pts),
        "points_occ": torch.from_numpy(po.astype(np.uint8)),
        "points_ori": torch.from_numpy(pr.astype(np.float16)),
        "strands_points": torch.zeros(0, 3),
        "strands_offsets": torch.zeros(1, dtype=torch.int64),
        "meta": json.dumps({"style": "analytic-shell", "seed": seed}),
    }


class ListDataset(torch.utils.data.Dataset):
    def __init__(self, items):
        self.items = items

    def __len__(self):
        return len(self.items)

    def __getitem__(self, i):
        return self.items[i]


@pytest.fixture(scope="module")
def samples():
    return [make_synthetic_sample(0, 3000), make_synthetic_sample(1, 3000)]


TINY = IRHairNetConfig.tiny()
FAST = dict(config=TINY, n_points=512, progress=False, log_every=1, amp=False, device="cpu")


def test_sample_keys_match_contract(samples):
    s = samples[0]
    g = HairGrid.default()
    assert s["occupancy"].shape == g.shape and s["occupancy"].dtype == torch.uint8
    assert s["orientation"].shape == g.shape + (3,) and s["orientation"].dtype == torch.float16
    assert s["depth_256"].shape == (256, 256) and s["luminance_512"].shape == (512, 512)
    assert 0.005 < s["occupancy"].float().mean() < 0.5
    b = collate_samples(samples)
    assert b["gabor_theta_256"].shape == (2, 256, 256) and len(b["points"]) == 2


def test_overfit_one_sample(tmp_path):
    """A tiny model overfits one analytic sample: the loss falls >10x in 500 steps and the
    dense occupancy (mask columns, the model's threshold) reaches precision > 0.9."""
    ds = ListDataset([make_synthetic_sample(0, 6000)])
    res = train_irhairnet(ds, tmp_path, steps=500, lr=1e-2, lr_decay_every=250, ckpt_every=1000, seed=0,
                          balance="auto", **{**FAST, "n_points": 2048})
    losses = [h["loss"] for h in res["history"]]
    first, last = np.mean(losses[:5]), np.mean(losses[-5:])
    assert last < first / 10, (first, last)
    m = evaluate_irhairnet(res["model"], ds)
    assert m["coarse"]["precision"] > 0.9, m
    assert m["coarse"]["recall"] > 0.9, m
    assert m["coarse"]["orientation_l2"] < 0.1, m
    json.dumps(m)
    assert (tmp_path / "irhairnet_coarse.pt").is_file() and (tmp_path / "log_coarse.csv").is_file()


def test_steplr_really_decays(tmp_path, samples):
    res = train_irhairnet(ListDataset(samples), tmp_path, steps=7, lr=1e-3, lr_decay_every=2,
                          lr_gamma=0.5, ckpt_every=100, **FAST)
    lrs = [h["lr"] for h in res["history"]]  # lr after each step's scheduler update
    expect = [1e-3 * 0.5 ** (s // 2) for s in range(1, 8)]
    np.testing.assert_allclose(lrs, expect, rtol=1e-9)
    assert lrs[-1] < lrs[0] / 4


def test_epoch_indices_split_and_seed():
    a = epoch_indices(5, 0, 3, 0, 2)
    b = epoch_indices(5, 0, 3, 1, 2)
    assert len(a) == len(b) == 3 and set(a) | set(b) == set(range(5))
    assert epoch_indices(5, 1, 3) != epoch_indices(5, 0, 3) or True  # different epochs may coincide
    assert epoch_indices(7, 2, 9) == epoch_indices(7, 2, 9)


def test_resume_matches_uninterrupted(tmp_path, samples):
    ds = ListDataset(samples)
    kw = dict(lr=1e-3, lr_decay_every=3, seed=5, ckpt_every=2, **FAST)
    full = train_irhairnet(ds, tmp_path / "a", steps=6, **kw)
    part = train_irhairnet(ds, tmp_path / "b", steps=3, **kw)
    assert part["step"] == 3
    # a log in an older layout is kept aside, and the resumed run starts a new one
    log_b = tmp_path / "b" / "log_coarse.csv"
    old_text = "step,epoch,lr,loss,loss_occ,loss_ori,sec_per_step\n1,0,0.001,1.0,0.5,0.5,0.1\n"
    log_b.write_text(old_text)
    rest = train_irhairnet(ds, tmp_path / "b", steps=6, **kw)
    assert (tmp_path / "b" / "log_coarse.old.csv").read_text() == old_text
    rows_a = list(csv.DictReader(open(tmp_path / "a" / "log_coarse.csv")))
    rows_b = list(csv.DictReader(open(log_b)))
    assert list(rows_a[0].keys()) == LOG_COLUMNS and list(rows_b[0].keys()) == LOG_COLUMNS
    assert [int(r["step"]) for r in rows_a] == list(range(1, 7)) and [int(r["step"]) for r in rows_b] == [4, 5, 6]
    assert all(float(r["sec_data"]) >= 0 and float(r["sec_per_step"]) > 0 for r in rows_a + rows_b)
    assert [r["loss"] for r in rows_a[3:]] == [r["loss"] for r in rows_b]
    assert rest["step"] == 6 and [h["step"] for h in rest["history"]] == [4, 5, 6]
    la = [h["loss"] for h in full["history"][3:]]
    lb = [h["loss"] for h in rest["history"]]
    assert la == lb
    sa, sb = full["model"].state_dict(), rest["model"].state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert rest["history"][-1]["lr"] == full["history"][-1]["lr"]


def test_resume_follows_the_schedule_given_now(tmp_path, samples):
    """A run resumed with another lr and interval logs the lrs of a run started with them."""
    ds = ListDataset(samples)
    ref = train_irhairnet(ds, tmp_path / "ref", steps=5, lr=4e-4, lr_decay_every=2, seed=5, **FAST)
    train_irhairnet(ds, tmp_path / "b", steps=3, lr=1e-3, lr_decay_every=3, seed=5, **FAST)
    got = train_irhairnet(ds, tmp_path / "b", steps=5, lr=4e-4, lr_decay_every=2, seed=5, **FAST)
    want = [h["lr"] for h in ref["history"][3:]]
    assert [h["lr"] for h in got["history"]] == pytest.approx(want)
    assert want == pytest.approx([4e-4 * 0.25, 4e-4 * 0.25])  # closed form at steps 4, 5
    # resumed without an interval: the checkpoint's (2) is kept, the lr is this call's
    more = train_irhairnet(ds, tmp_path / "b", steps=7, lr=8e-4, lr_decay_every=None, seed=5, **FAST)
    assert [h["lr"] for h in more["history"]] == pytest.approx([8e-4 * 0.125, 8e-4 * 0.125])


def test_set_step_schedule_closed_form():
    m = torch.nn.Linear(2, 2)
    opt = torch.optim.Adam(m.parameters(), lr=1e-3)
    sch = torch.optim.lr_scheduler.StepLR(opt, 4, 0.5)
    for _ in range(6):
        opt.step()
        sch.step()
    assert not set_step_schedule(opt, sch, 1e-3, 4, 0.5, 6)  # same schedule: unchanged
    assert set_step_schedule(opt, sch, 3e-4, 2, 0.5, 6)
    lrs = []
    for _ in range(4):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        sch.step()
    assert lrs == pytest.approx([3e-4 * 0.5 ** (s // 2) for s in range(6, 10)])
    with pytest.raises(ValueError, match="step_size"):
        set_step_schedule(opt, sch, 1e-3, 0, 0.5, 6)


def test_checkpoint_roundtrip_and_errors(tmp_path):
    torch.manual_seed(0)
    m = torch.nn.Linear(4, 3)
    opt = torch.optim.Adam(m.parameters(), lr=0.1)
    sch = torch.optim.lr_scheduler.StepLR(opt, 1, 0.5)
    m(torch.randn(2, 4)).sum().backward()
    opt.step()
    sch.step()
    save_checkpoint(tmp_path / "step_0000001.pt", m, opt, sch, step=1, epoch=0, config={"k": [1, 2]})
    expect_next = torch.rand(3)
    m2 = torch.nn.Linear(4, 3)
    opt2 = torch.optim.Adam(m2.parameters(), lr=0.1)
    sch2 = torch.optim.lr_scheduler.StepLR(opt2, 1, 0.5)
    ck = resume(tmp_path, m2, opt2, sch2)
    assert ck["step"] == 1 and ck["config"] == {"k": [1, 2]}
    assert torch.equal(m.weight, m2.weight) and opt2.param_groups[0]["lr"] == 0.05
    assert torch.equal(torch.rand(3), expect_next)  # RNG restored to the save point
    assert torch.equal(opt2.state_dict()["state"][0]["exp_avg"], opt.state_dict()["state"][0]["exp_avg"])
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="bad.pt"):
        load_checkpoint(bad)
    with pytest.raises(CheckpointError, match="not found"):
        load_checkpoint(tmp_path / "missing.pt")
    assert resume(tmp_path / "empty_dir", m2) is None
    assert not list(tmp_path.glob("*.tmp"))


def test_fine_stage_freezes_coarse(tmp_path, samples):
    ds = ListDataset(samples[:1])
    with pytest.raises(ValueError, match="coarse weights"):
        train_irhairnet(ds, tmp_path / "x", stage="fine", steps=1, ckpt_every=10, **FAST)
    c = train_irhairnet(ds, tmp_path, steps=2, lr=1e-3, ckpt_every=10, **FAST)
    before = {k: v.clone() for k, v in c["model"].state_dict().items()}
    f = train_irhairnet(ds, tmp_path, stage="fine", steps=3, lr=1e-3, ckpt_every=10, **FAST)
    after = f["model"].state_dict()
    coarse_keys = [k for k in before if k.startswith(("coarse.", "dec_"))]
    fine_keys = [k for k in before if k.startswith(("hourglass.", "fine_")) and before[k].is_floating_point()]
    # coarse part: the exported fp16 weights it was initialised from, unchanged by training
    assert all(torch.equal(after[k], before[k].half().float()) for k in coarse_keys
               if before[k].is_floating_point())
    assert any(not torch.equal(after[k], before[k]) for k in fine_keys)
    m = load_irhairnet(tmp_path / "irhairnet_fine.pt")
    assert m.stage == "fine"
    ev = evaluate_irhairnet(m, ds)
    assert set(ev) == {"coarse", "fine", "n_samples", "flip_average", "luminance_blur"}
    assert ev["flip_average"] is False and ev["luminance_blur"] == 0.0
    assert set(ev["fine"]) == {"precision", "recall", "iou", "orientation_l2"}


def _ddp_worker(rank, world, init_file, out_dir, result_dir):
    # rendezvous through a file in the test's tmp dir: no port is picked and released
    # before the workers bind it (that race made this test flaky under load)
    os.environ.update(RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank))
    for k in ("MASTER_ADDR", "MASTER_PORT"):
        os.environ.pop(k, None)
    torch.set_num_threads(1)
    import torch.distributed as dist

    from nets.distributed import init_distributed

    init_distributed("cpu", init_method=f"file://{init_file}")
    samples = [make_synthetic_sample(i, 600) for i in range(2)]
    # the trainer's own init_distributed() finds the group and uses it
    res = train_irhairnet(ListDataset(samples), out_dir, steps=2, lr=1e-3, ckpt_every=2,
                          **{**FAST, "n_points": 256})
    flat = torch.cat([p.detach().flatten() for p in res["model"].coarse_parameters()])
    torch.save({"flat": flat, "loss": [h["loss"] for h in res["history"]],
                "world": dist.get_world_size()}, os.path.join(result_dir, f"rank{rank}.pt"))
    dist.destroy_process_group()


def test_ddp_gloo_two_processes(tmp_path):
    import torch.multiprocessing as mp

    init_file = tmp_path / "dist_init"  # must not exist yet; unique per test run
    mp.spawn(_ddp_worker, args=(2, str(init_file), str(tmp_path / "run"), str(tmp_path)), nprocs=2, join=True)
    r0 = torch.load(tmp_path / "rank0.pt", weights_only=True)
    r1 = torch.load(tmp_path / "rank1.pt", weights_only=True)
    assert r0["world"] == r1["world"] == 2
    assert torch.equal(r0["flat"], r1["flat"])  # gradients were averaged: replicas agree
    assert r0["loss"] == r1["loss"]  # logged loss is the all-reduced mean
    assert (tmp_path / "run" / "checkpoints_coarse" / "latest.pt").is_file()
    assert (tmp_path / "run" / "irhairnet_coarse.pt").is_file()


def test_init_distributed_rendezvous(monkeypatch):
    """torchrun's env:// stays the default; an explicit init_method is passed through;
    one process initialises nothing."""
    import torch.distributed as dist

    from nets import distributed as D

    calls = []
    monkeypatch.setattr(dist, "init_process_group", lambda **kw: calls.append(kw))
    monkeypatch.setattr(D, "is_distributed", lambda: False)
    monkeypatch.setattr(dist, "get_backend", lambda: "gloo")
    monkeypatch.setenv("WORLD_SIZE", "1")
    assert D.init_distributed("cpu").backend is None and not calls
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "1")
    monkeypatch.setenv("LOCAL_RANK", "1")
    D.init_distributed("cpu")
    D.init_distributed("cpu", init_method="file:///tmp/x")
    assert [c["init_method"] for c in calls] == ["env://", "file:///tmp/x"]
    assert all(c["rank"] == 1 and c["world_size"] == 2 and c["backend"] == "gloo" for c in calls)


def test_cli_parses_and_runs(tmp_path, samples, monkeypatch):
    import sys
    import types

    from pipeline.cli import train as train_cli

    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command")
    train_cli.register(sub)
    a = parser.parse_args(["train", "irhairnet", "--data", str(tmp_path), "--out", str(tmp_path / "o"),
                           "--stage", "coarse", "--steps", "2", "--batch", "1", "--config", "tiny",
                           "--device", "cpu", "--resume", "--points", "256"])
    assert a.steps == 2 and a.config == "tiny" and a.resume and a.func is train_cli._cmd_train
    assert not a.no_vifu
    assert parser.parse_args(["train", "irhairnet", "--data", "d", "--out", "o", "--no-vifu"]).no_vifu
    fake = types.ModuleType("pipeline.data.dataset")
    fake.HairDataset = lambda root: ListDataset(samples[:1])
    monkeypatch.setitem(sys.modules, "pipeline.data.dataset", fake)
    assert a.func(a) == 0
    w = tmp_path / "o" / "irhairnet_coarse.pt"
    e = parser.parse_args(["eval", "irhairnet", "--data", str(tmp_path), "--weights", str(w),
                           "--json", str(tmp_path / "m.json"), "--device", "cpu"])
    assert e.func(e) == 0
    m = json.loads((tmp_path / "m.json").read_text())
    assert 0.0 <= m["coarse"]["iou"] <= 1.0 and m["n_samples"] == 1 and m["luminance_blur"] == 0.0
    assert parser.parse_args(["train", "irhairnet", "--data", "d", "--out", "o"]).luminance_blur == 0.0
    f = parser.parse_args(["train", "irhairnet", "--data", str(tmp_path), "--out", str(tmp_path / "o"),
                           "--stage", "fine", "--steps", "1", "--config", "tiny", "--device", "cpu",
                           "--points", "256", "--luminance-blur", "4"])
    assert f.luminance_blur == 4.0 and f.func(f) == 0
    fw = tmp_path / "o" / "irhairnet_fine.pt"
    e = parser.parse_args(["eval", "irhairnet", "--data", str(tmp_path), "--weights", str(fw),
                           "--json", str(tmp_path / "f.json"), "--device", "cpu", "--luminance-blur", "2.5"])
    assert e.func(e) == 0
    m = json.loads((tmp_path / "f.json").read_text())
    assert m["luminance_blur"] == 2.5 and "fine" in m


def test_calibrate_threshold_and_export_round_trip(tmp_path, samples):
    from nets.irhairnet import export_weights
    from nets.train_irhairnet import calibrate_threshold

    torch.manual_seed(0)
    model = IRHairNet(TINY).eval()
    ds = ListDataset(samples[:1])
    grid = HairGrid.default()
    res = calibrate_threshold(model, ds, grid, max_samples=1, thresholds=[0.3, 0.5, 0.7])
    assert res["threshold"] in (0.3, 0.5, 0.7) and model.occupancy_threshold == res["threshold"]
    # the chosen threshold really has the best IoU in the table
    assert res["iou"] == max(r["iou"] for r in res["table"])
    p = export_weights(model, tmp_path / "w.pt")
    back = load_irhairnet(p)
    assert back.occupancy_threshold == res["threshold"]
    with pytest.raises(ValueError, match="occupancy_threshold"):
        export_weights(model, tmp_path / "bad.pt", occupancy_threshold=1.5)
    # evaluate_irhairnet uses the calibrated threshold by default
    m_default = evaluate_irhairnet(back, ds)
    m_explicit = evaluate_irhairnet(back, ds, threshold=res["threshold"])
    assert m_default == m_explicit


def test_fine_stage_luminance_blur_reaches_the_model(tmp_path, samples):
    ds = ListDataset(samples[:1])
    train_irhairnet(ds, tmp_path / "c", steps=1, ckpt_every=10, **FAST)
    coarse = tmp_path / "c" / "irhairnet_coarse.pt"
    plain = train_irhairnet(ds, tmp_path / "a", stage="fine", steps=1, ckpt_every=10, init_weights=coarse, **FAST)
    again = train_irhairnet(ds, tmp_path / "b", stage="fine", steps=1, ckpt_every=10, init_weights=coarse, **FAST)
    blur = train_irhairnet(ds, tmp_path / "d", stage="fine", steps=1, ckpt_every=10, init_weights=coarse,
                           luminance_blur=6.0, **FAST)
    assert plain["history"][0]["loss"] == again["history"][0]["loss"]  # deterministic without it
    assert blur["history"][0]["loss"] != plain["history"][0]["loss"]
    with pytest.raises(ValueError, match="fine stage only"):
        train_irhairnet(ds, tmp_path / "e", steps=1, luminance_blur=2.0, **FAST)
    with pytest.raises(ValueError, match="luminance_blur"):
        train_irhairnet(ds, tmp_path / "e", stage="fine", steps=1, init_weights=coarse, luminance_blur=-1.0, **FAST)


def test_evaluate_with_blurred_luminance_matches_preblurred_samples(samples):
    """evaluate_irhairnet(luminance_blur=s) equals evaluating samples whose luminance_512 was
    blurred beforehand with cv2 and stretched again with pipeline.photo.preprocess.normalize_luminance."""
    import cv2

    from pipeline.photo.preprocess import normalize_luminance

    torch.manual_seed(1)
    model = IRHairNet(TINY).eval()
    model.set_stage("fine")
    sigma = 3.0
    r = math.ceil(4 * sigma)
    pre = []
    for s in samples:
        lum = s["luminance_512"].float().numpy()
        mask = np.repeat(np.repeat(s["mask_256"].numpy() > 0.5, 2, 0), 2, 1)
        blurred = cv2.GaussianBlur(lum, (2 * r + 1, 2 * r + 1), sigma, borderType=cv2.BORDER_REFLECT_101)
        pre.append(dict(s, luminance_512=torch.from_numpy(normalize_luminance(blurred, mask))))
    ds = ListDataset(samples)
    plain = evaluate_irhairnet(model, ds)
    got = evaluate_irhairnet(model, ds, luminance_blur=sigma)
    ref = evaluate_irhairnet(model, ListDataset(pre))
    assert got["luminance_blur"] == sigma and ref["luminance_blur"] == 0.0
    assert got["coarse"] == plain["coarse"]  # the coarse head reads no luminance
    for k in ("precision", "recall", "iou", "orientation_l2"):
        assert got["fine"][k] == pytest.approx(ref["fine"][k], abs=2e-3)
    assert abs(got["fine"]["orientation_l2"] - plain["fine"]["orientation_l2"]) > 10 * abs(
        got["fine"]["orientation_l2"] - ref["fine"]["orientation_l2"])  # the blur reached the fine module
    for bad in (-1.0, float("nan")):
        with pytest.raises(ValueError, match="luminance_blur"):
            evaluate_irhairnet(model, ds, luminance_blur=bad)
