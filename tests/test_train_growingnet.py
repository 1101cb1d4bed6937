"""GrowingNet training: pairs against a numpy reference, item forms, checkpoints, resume
equals an uninterrupted run, CSV log, fp16 export / load."""
import csv

import numpy as np
import pytest
import torch

from kernels.grid import HairGrid
from kernels.strands import Strands
from nets.growingnet import GrowingNet, export_weights, load_growingnet
from nets.train_growingnet import make_pairs, prepare_item, train_growingnet

GRID = HairGrid.default()


def helix_strands(n=12, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        c = rng.uniform([40, 40, 40], [48, 48, 46])  # clustered: small training crops
        t = np.linspace(0, 3 * np.pi, 200)
        v = np.stack([c[0] + 6 * np.cos(t), c[1] + 2.0 * t, c[2] + 6 * np.sin(t)], -1)
        out.append(GRID.voxel_to_world(v))
    return Strands.from_list(out)


def field_of(strands):
    """A simple directed field: every voxel a strand point falls in gets its tangent."""
    ori = np.zeros(GRID.shape + (3,), np.float32)
    occ = np.zeros(GRID.shape, np.uint8)
    idx = GRID.voxel_index(strands.points)
    tan = strands.tangents()
    ori[idx[:, 2], idx[:, 1], idx[:, 0]] = tan
    occ[idx[:, 2], idx[:, 1], idx[:, 0]] = 1
    return ori, occ


@pytest.fixture(scope="module")
def items():
    s = helix_strands()
    ori, occ = field_of(s)
    return [(s, ori, occ)]


def test_make_pairs_reference():
    # a straight strand along +x (voxel frame) of 20 voxels, resampled at 1.5 voxels
    v = np.stack([np.linspace(10, 30, 41), np.full(41, 50.0), np.full(41, 40.0)], -1)
    s = Strands.from_list([GRID.voxel_to_world(v)])
    x, nxt, prv = make_pairs(s, GRID, 1.5)
    n = int(np.floor(20 / 1.5 + 1e-9)) + 1  # resampled points
    assert len(x) == n - 2
    np.testing.assert_allclose(x[:, 0], 10 + 1.5 * np.arange(1, n - 1), atol=1e-3)
    np.testing.assert_allclose(nxt - x, np.tile([1.5, 0, 0], (n - 2, 1)), atol=1e-3)
    np.testing.assert_allclose(prv - x, np.tile([-1.5, 0, 0], (n - 2, 1)), atol=1e-3)


def test_prepare_item_forms(items):
    m = GrowingNet(4, True)
    s, ori, occ = items[0]
    a = prepare_item(items[0], m, GRID)
    b = prepare_item({"strands_points": s.points, "strands_offsets": s.offsets,
                      "orientation": ori.astype(np.float16), "occupancy": occ}, m, GRID)
    torch.testing.assert_close(a.x, b.x)
    torch.testing.assert_close(a.field, b.field, atol=1e-3, rtol=0)
    assert a.field.shape == (3, GRID.D + 4, GRID.H + 4, GRID.W + 4)
    with pytest.raises(ValueError, match="orientation"):
        prepare_item((s, ori[:10], occ), m, GRID)
    with pytest.raises(ValueError, match="strands_offsets"):
        prepare_item({"strands_points": s.points, "orientation": ori}, m, GRID)
    with pytest.raises(ValueError, match="training item"):
        prepare_item(42, m, GRID)


def test_train_resume_equals_uninterrupted(items, tmp_path):
    kw = dict(local_size=4, overlap=True, batch_points=64, lr=1e-3, lr_decay_every=4,
              log_every=2, ckpt_every=3, progress=False, seed=7)
    full = train_growingnet(items, tmp_path / "full", steps=8, **kw)
    train_growingnet(items, tmp_path / "part", steps=5, **kw)
    assert (tmp_path / "part" / "step_0000003.pt").is_file()
    assert (tmp_path / "part" / "latest.pt").is_file()
    resumed = train_growingnet(items, tmp_path / "part", steps=8, **kw)
    for (k, a), (_, b) in zip(full.state_dict().items(), resumed.state_dict().items()):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-4, msg=k)  # float reordering only
    rows = list(csv.DictReader(open(tmp_path / "part" / "log.csv")))
    assert [int(r["step"]) for r in rows] == [2, 4, 5, 6, 8]
    ref_rows = list(csv.DictReader(open(tmp_path / "full" / "log.csv")))
    assert float(ref_rows[-1]["loss"]) == pytest.approx(float(rows[-1]["loss"]), rel=1e-4)
    assert all(np.isfinite(float(r["loss"])) for r in rows)
    # the learning rate decays by half every 4 steps (never becomes 0)
    assert float(rows[-1]["lr"]) == pytest.approx(1e-3 * 0.25)
    # a different config in the same folder is refused
    with pytest.raises(ValueError, match="config"):
        train_growingnet(items, tmp_path / "part", steps=9, **{**kw, "local_size": 8})


def test_resume_follows_the_schedule_given_now(items, tmp_path):
    """Resumed with another lr and interval, the run decays as if it had started with them."""
    kw = dict(local_size=4, overlap=True, batch_points=64, log_every=1, ckpt_every=3, progress=False, seed=7)
    train_growingnet(items, tmp_path / "r", steps=3, lr=1e-3, lr_decay_every=3, **kw)
    train_growingnet(items, tmp_path / "r", steps=5, lr=4e-4, lr_decay_every=2, **kw)
    rows = {int(r["step"]): float(r["lr"]) for r in csv.DictReader(open(tmp_path / "r" / "log.csv"))}
    train_growingnet(items, tmp_path / "ref", steps=5, lr=4e-4, lr_decay_every=2, **kw)
    ref_rows = {int(r["step"]): float(r["lr"]) for r in csv.DictReader(open(tmp_path / "ref" / "log.csv"))}
    # the logged lr of step k is the rate after that step: lr * 0.5 ** (k // every)
    assert rows[3] == pytest.approx(1e-3 * 0.5)  # first call: 1e-3, halved every 3
    assert [rows[s] for s in (4, 5)] == pytest.approx([4e-4 * 0.25] * 2)
    assert [rows[s] for s in (4, 5)] == pytest.approx([ref_rows[s] for s in (4, 5)])


def test_training_lowers_loss(items, tmp_path):
    train_growingnet(items, tmp_path, local_size=4, overlap=False, steps=60, batch_points=128,
                     lr=3e-3, log_every=10, ckpt_every=1000, progress=False)
    loss = [float(r["loss"]) for r in csv.DictReader(open(tmp_path / "log.csv"))]
    assert loss[-1] < 0.8 * loss[0], loss


def test_export_load_fp16(tmp_path):
    torch.manual_seed(0)
    m = GrowingNet(8, True, step_size=0.5)
    path = export_weights(m, tmp_path / "g.pt", fp16=True)
    obj = torch.load(path, weights_only=True)
    assert obj["config"] == {"local_size": 8, "overlap": True, "step_size": 0.5}
    assert all(v.dtype == torch.float16 for v in obj["state_dict"].values())
    m2 = load_growingnet(path, "cpu")
    assert m2.config == m.config
    for (k, a), (_, b) in zip(m.state_dict().items(), m2.state_dict().items()):
        torch.testing.assert_close(b, a.half().float(), atol=0, rtol=0, msg=k)
    (tmp_path / "bad.pt").write_bytes(b"not a torch file")
    with pytest.raises(ValueError, match="bad.pt"):
        load_growingnet(tmp_path / "bad.pt")
    with pytest.raises(FileNotFoundError):
        load_growingnet(tmp_path / "missing.pt")


def test_bad_arguments(items, tmp_path):
    with pytest.raises(ValueError, match="empty"):
        train_growingnet([], tmp_path, steps=1)
    with pytest.raises(ValueError, match="steps"):
        train_growingnet(items, tmp_path, steps=0)
    with pytest.raises(ValueError, match="local_size"):
        train_growingnet(items, tmp_path, steps=1, local_size=5, progress=False)
