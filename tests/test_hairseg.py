"""HairSegNet: shapes, loss, photo-size mapping, training on real photos, weights files."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from extras import shared_data

from nets.hairseg import HairSegConfig, HairSegNet, export_hairseg, hair_mask, letterbox, load_hairseg, segment_hair
from nets.train_hairseg import HairSegData, augment_pair, evaluate_hairseg, hairseg_loss, pack_hairseg, train_hairseg

DATA = shared_data("hairseg")
needs_data = pytest.mark.skipif(not (DATA / "figaro1k" / "train").is_dir(),
                                reason=f"real hair-segmentation photos not present at {DATA}")


@pytest.fixture(autouse=True)
def _one_thread():
    # the test machine is shared: one thread avoids OpenMP stalls under load
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def test_forward_shapes_and_loss():
    torch.manual_seed(0)
    net = HairSegNet(HairSegConfig.tiny())
    x = torch.rand(2, 3, 64, 96)
    y = net(x)
    assert y.shape == (2, 1, 64, 96)
    target = (torch.rand(2, 1, 64, 96) > 0.5).float()
    out = hairseg_loss(y, target)
    assert set(out) == {"loss", "bce", "dice"}
    assert torch.isfinite(out["loss"]) and out["loss"].requires_grad
    out["loss"].backward()
    assert all(p.grad is not None for p in net.parameters() if p.requires_grad)
    # perfect logits give ~zero loss; inverted ones a large one
    good = hairseg_loss((target * 2 - 1) * 20, target)
    bad = hairseg_loss((1 - target * 2) * 20, target)
    assert good["loss"] < 1e-3 and bad["loss"] > 10
    assert float(hairseg_loss(y, target, "bce")["loss"].detach()) == pytest.approx(float(out["bce"]))
    with pytest.raises(ValueError):
        net(torch.rand(1, 3, 60, 64))
    with pytest.raises(ValueError):
        hairseg_loss(y, target, "lovasz")


def test_config_round_trip_and_presets():
    full = HairSegConfig.full()
    assert HairSegConfig.from_dict(full.to_dict()) == full
    assert HairSegNet(full).num_parameters() > 20 * HairSegNet(HairSegConfig.tiny()).num_parameters()
    with pytest.raises(ValueError):
        HairSegConfig(size=100)
    with pytest.raises(ValueError):
        HairSegConfig.from_dict({"size": 64, "colour": 1})
    assert HairSegConfig.preset("wide") == HairSegConfig.wide() != full
    assert HairSegNet().config == HairSegConfig.wide()   # the default is the shipped preset
    with pytest.raises(ValueError, match="unknown HairSegConfig preset 'huge'"):
        HairSegConfig.preset("huge")


def test_shipped_weights_are_the_default_preset():
    from nets.hairseg import load_hairseg
    from pipeline.paths import HAIRSEG_WEIGHTS

    assert load_hairseg(HAIRSEG_WEIGHTS).config == HairSegConfig.wide()


@pytest.mark.parametrize("hw", [(37, 91), (301, 123), (64, 64), (517, 389)])
def test_segment_hair_maps_back_to_photo_size(hw):
    torch.manual_seed(0)
    net = HairSegNet(HairSegConfig.tiny())
    img = np.random.default_rng(0).integers(0, 256, hw + (3,), dtype=np.uint8)
    p = segment_hair(net, img)
    assert p.shape == hw and p.dtype == np.float32
    assert p.min() >= 0 and p.max() <= 1
    pf = segment_hair(net, img, flip=True)
    assert pf.shape == hw
    with pytest.raises(ValueError):
        segment_hair(net, img[..., 0])


def test_segment_hair_follows_the_photo_geometry():
    """A net whose output is its input's red channel must give back the photo's own red
    channel (to resampling error): the letterbox and its inverse line up."""

    class Red(HairSegNet):
        def forward(self, x):
            return torch.logit(x[:, :1].clamp(0.01, 0.99))

    net = Red(HairSegConfig.tiny())
    h, w = 150, 97
    img = np.zeros((h, w, 3), np.uint8)
    img[:, : w // 2, 0] = 255  # left half red
    p = segment_hair(net, img)
    assert p[:, : w // 2 - 4].mean() > 0.95 and p[:, w // 2 + 4:].mean() < 0.05


def test_letterbox_places_the_photo():
    img = np.full((50, 100, 3), 7, np.uint8)
    canvas, (y0, x0, h, w) = letterbox(img, 64)
    assert canvas.shape == (64, 64, 3) and (h, w) == (32, 64) and (y0, x0) == (16, 0)
    assert (canvas[y0:y0 + h] == 7).all() and (canvas[:y0] == 128).all()


def test_augment_pair_shapes_and_alignment():
    rng = np.random.default_rng(1)
    img = np.zeros((120, 90, 3), np.uint8)
    mask = np.zeros((120, 90), np.uint8)
    mask[:40] = 255
    img[:40] = 200
    for _ in range(10):
        a, m = augment_pair(img, mask, 64, rng)
        assert a.shape == (64, 64, 3) and a.dtype == np.uint8
        assert m.shape == (64, 64) and m.dtype == np.float32 and 0 <= m.min() and m.max() <= 1
    a, m = augment_pair(img, mask, 64, rng, "none")
    # unaugmented: the letterboxed mask covers the bright part of the photo
    assert a[m > 0.9].mean() > 150 and a[(m < 0.1) & (a.mean(-1) != 128)].mean() < 50


def test_light_augmentation_stays_near_the_letterbox_fit():
    """'light' keeps scale within 0.85-1.15 and rotation within 8 deg: the hair block's area
    stays near the plain letterbox's; 'full' spreads it far wider; a bad name is an error."""
    img = np.zeros((100, 100, 3), np.uint8)
    mask = np.zeros((100, 100), np.uint8)
    mask[30:70, 30:70] = 255
    _, ref = augment_pair(img, mask, 64, np.random.default_rng(0), "none")
    area = lambda s: [augment_pair(img, mask, 64, np.random.default_rng([5, k]), s)[1].sum() / ref.sum()
                      for k in range(40)]
    light, full = area("light"), area("full")
    assert 0.85 ** 2 * 0.97 <= min(light) and max(light) <= 1.15 ** 2 * 1.03
    assert min(full) < 0.6 and max(full) > 1.5
    with pytest.raises(ValueError, match="strength"):
        augment_pair(img, mask, 64, np.random.default_rng(0), "heavy")


def test_hair_mask_drops_specks_keeps_parts():
    prob = np.zeros((100, 100), np.float32)
    prob[10:40, 10:60] = 0.9          # 1,500 px: 15 % of the photo
    prob[80:84, 80:84] = 0.8          # 16 px speck: 0.16 %
    prob[60:70, 10:20] = 0.7          # 100 px: 1 %
    prob[90:95, 10:12] = 0.4          # below the threshold
    m = hair_mask(prob)               # MIN_PART 0.5 %
    assert m.dtype == bool and m.shape == prob.shape
    assert m[10:40, 10:60].all() and m[60:70, 10:20].all() and not m[80:84, 80:84].any()
    assert m.sum() == 1600
    assert hair_mask(prob, min_part=0).sum() == 1616
    assert hair_mask(prob, threshold=0.3, min_part=0).sum() == 1626
    assert not hair_mask(np.zeros((8, 8))).any()
    with pytest.raises(ValueError, match="H, W"):
        hair_mask(np.zeros((2, 8, 8)))


def test_export_load_round_trip(tmp_path):
    torch.manual_seed(0)
    net = HairSegNet(HairSegConfig.tiny()).eval()
    path = export_hairseg(net, tmp_path / "hairseg.pt")
    obj = torch.load(path, weights_only=True)
    assert obj["config"] == HairSegConfig.tiny().to_dict()
    assert all(v.dtype == torch.float16 for v in obj["state"].values() if v.is_floating_point())
    back = load_hairseg(path)
    assert back.config == net.config and not back.training
    x = torch.rand(1, 3, 64, 64)
    with torch.no_grad():
        np.testing.assert_allclose(back(x).numpy(), net(x).numpy(), atol=0.05)
    assert not list(tmp_path.glob(".*tmp*"))  # atomic write leaves no temp file


def test_bad_weights_files_name_the_file(tmp_path):
    bad = tmp_path / "hairseg.pt"
    bad.write_bytes(b"not a torch file at all")
    with pytest.raises(ValueError, match="hairseg.pt"):
        load_hairseg(bad)
    torch.save({"format": "something-else"}, bad)
    with pytest.raises(ValueError, match="hairseg.pt"):
        load_hairseg(bad)
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        load_hairseg(tmp_path / "missing.pt")
    net = HairSegNet(HairSegConfig.tiny())
    export_hairseg(net, bad)
    obj = torch.load(bad, weights_only=True)
    obj["state"].popitem()
    torch.save(obj, bad)
    with pytest.raises(ValueError, match="hairseg.pt"):
        load_hairseg(bad)


def test_shipped_weights_load():
    from pipeline.paths import HAIRSEG_WEIGHTS

    assert HAIRSEG_WEIGHTS.stat().st_size <= 10 * 1024 * 1024
    net = load_hairseg(HAIRSEG_WEIGHTS)
    assert net.config.size % 32 == 0
    p = segment_hair(net, np.full((100, 80, 3), 90, np.uint8))
    assert p.shape == (100, 80)


@needs_data
def test_data_folder_and_pack_agree(tmp_path):
    data = HairSegData(DATA / "lfw" / "test")
    assert len(data) > 10 and data.group_names == ["lfw"]
    img, mask = data[0]
    assert img.shape[:2] == mask.shape and img.dtype == np.uint8
    sub = tmp_path / "lfw" / "train"
    sub.mkdir(parents=True)
    for name in data.names[:5]:
        for suffix in (".jpg", "_hair.png"):
            (sub / (name + suffix)).write_bytes((DATA / "lfw" / "test" / (name + suffix)).read_bytes())
    info = pack_hairseg(tmp_path, tmp_path / "p.npz", max_side=200, quality=90)
    assert info["n"] == 5
    packed = HairSegData(tmp_path / "p.npz")
    assert packed.names == data.names[:5] and packed.group_names == ["lfw"]
    a, m = packed[2]
    b, n = data[2]
    assert max(a.shape[:2]) == 200 and a.shape[:2] == m.shape
    assert set(np.unique(m)) <= {0, 255}
    np.testing.assert_allclose(a.mean(), b.mean(), atol=4)
    with np.load(tmp_path / "p.npz", allow_pickle=False) as z:  # no pickles inside
        assert all(z[k].dtype != object for k in z.files)


@needs_data
def test_training_overfits_real_photos(tmp_path):
    """The tiny net trained on 4 real photos (no augmentation) must segment those photos
    clearly better than at the start (IoU in the photos' own pixels)."""
    data = HairSegData(DATA / "figaro1k" / "train")
    idx = [0, 1, 2, 3]
    torch.manual_seed(0)
    start = evaluate_hairseg(HairSegNet(HairSegConfig.tiny()), data, indices=idx)["iou"]
    r = train_hairseg(data, tmp_path, steps=150, batch_size=4, lr=1e-2, device="cpu",
                      config=HairSegConfig.tiny(), indices=idx, augment="none", log_every=50,
                      ckpt_every=100, eval_every=1000, warmup=10)
    assert r["step"] == 150 and r["stopped"] == "steps"
    end = evaluate_hairseg(r["model"], data, indices=idx)
    assert end["iou"] > start + 0.2 and end["iou"] > 0.6, (start, end["iou"])
    assert (tmp_path / "hairseg.pt").is_file() and (tmp_path / "checkpoints" / "latest.pt").is_file()
    log = (tmp_path / "log.csv").read_text().splitlines()
    assert log[0].startswith("step,") and len(log) >= 4
    # the exported weights give the same scores
    again = evaluate_hairseg(load_hairseg(tmp_path / "hairseg.pt"), data, indices=idx)
    assert again["iou"] == pytest.approx(end["iou"], abs=0.02)


@needs_data
def test_training_resumes_where_it_stopped(tmp_path):
    data = HairSegData(DATA / "lfw" / "test")
    kw = dict(batch_size=2, device="cpu", config=HairSegConfig.tiny(), indices=[0, 1, 2], log_every=1,
              ckpt_every=100, eval_every=1000, warmup=2)
    train_hairseg(data, tmp_path / "a", steps=6, **kw)
    full = torch.load(tmp_path / "a" / "checkpoints" / "latest.pt", weights_only=True)["model"]
    train_hairseg(data, tmp_path / "b", steps=3, **kw)
    r = train_hairseg(data, tmp_path / "b", steps=6, resume=True, **kw)
    assert r["step"] == 6 and len(r["history"]) == 3
    part = torch.load(tmp_path / "b" / "checkpoints" / "latest.pt", weights_only=True)["model"]
    for k in full:
        torch.testing.assert_close(part[k].float(), full[k].float(), atol=1e-5, rtol=1e-4)
    assert len((tmp_path / "b" / "log.csv").read_text().splitlines()) == 7
    with pytest.raises(ValueError, match="differs"):
        train_hairseg(data, tmp_path / "b", steps=7, resume=True,
                      **{**kw, "config": HairSegConfig(size=64, widths=(8, 8, 8, 8, 8), depth=1)})


@needs_data
def test_training_fine_tunes_from_exported_weights(tmp_path):
    """``init`` starts a fresh run from exported weights: with lr 0 the conv weights stay
    those of the file (a different seed's random init would not), and its config is used."""
    data = HairSegData(DATA / "lfw" / "test")
    kw = dict(batch_size=2, device="cpu", indices=[0, 1], log_every=1, ckpt_every=100, eval_every=1000, warmup=1)
    src = HairSegNet(HairSegConfig(size=64, widths=(8, 8, 16, 16, 16), depth=1))
    export_hairseg(src, tmp_path / "src.pt")
    r = train_hairseg(data, tmp_path / "ft", steps=2, lr=0.0, seed=5, init=tmp_path / "src.pt",
                      config=HairSegConfig.tiny(), **kw)
    assert r["model"].config == src.config
    ref = load_hairseg(tmp_path / "src.pt").state_dict()
    got = r["model"].state_dict()
    convs = [k for k in ref if k.endswith("weight") and ref[k].ndim == 4]
    assert convs and all(torch.equal(got[k].float().cpu(), ref[k].float()) for k in convs)
    fresh = train_hairseg(data, tmp_path / "fresh", steps=2, lr=0.0, seed=5, config=src.config, **kw)["model"]
    assert not all(torch.equal(fresh.state_dict()[k].float(), ref[k].float()) for k in convs)


@needs_data
def test_evaluate_perfect_and_empty_predictions():
    data = HairSegData(DATA / "lfw" / "test")

    class Const(HairSegNet):
        def __init__(self, v):
            super().__init__(HairSegConfig.tiny())
            self.v = v

        def forward(self, x):
            return torch.full_like(x[:, :1], self.v)

    allhair = evaluate_hairseg(Const(10.0), data, indices=[0, 1])
    nohair = evaluate_hairseg(Const(-10.0), data, indices=[0, 1])
    assert allhair["recall"] == 1.0 and 0 < allhair["iou"] < 1
    assert nohair["iou"] == 0.0 and nohair["recall"] == 0.0
    assert set(allhair["per_group"]) == {"lfw"} and allhair["n"] == 2


@needs_data
def test_cli_trains_with_balance_and_light_augmentation_then_evaluates(tmp_path, capsys):
    """`hdhair train hairseg` passes --balance / --augment / --eval-every through (two source
    folders, held-out scoring at step 2) and `hdhair eval hairseg --min-part` scores the result."""
    import json

    from pipeline.cli import app as cli

    for group in ("figaro1k", "lfw"):
        src = DATA / group / "test"
        sub = tmp_path / "data" / group / "train"
        sub.mkdir(parents=True)
        for name in sorted(p.stem for p in src.glob("*.jpg"))[:3]:
            for suffix in (".jpg", "_hair.png"):
                (sub / (name + suffix)).write_bytes((src / (name + suffix)).read_bytes())
    out = tmp_path / "run"
    assert cli.main(["train", "hairseg", "--data", str(tmp_path / "data"), "--out", str(out), "--steps", "4",
                     "--batch", "2", "--config", "tiny", "--device", "cpu", "--balance", "1", "--augment", "light",
                     "--eval-every", "2", "--val-every", "3", "--log-every", "1"]) == 0
    rows = (out / "log.csv").read_text().splitlines()
    assert len(rows) == 1 + 4 and rows[2].split(",")[7] != "nan"     # step 2 scored the 2 held-out photos
    assert load_hairseg(out / "hairseg.pt").config == HairSegConfig.tiny()
    capsys.readouterr()
    assert cli.main(["eval", "hairseg", "--data", str(tmp_path / "data" / "lfw" / "train"), "--split", "train",
                     "--weights", str(out / "hairseg.pt"), "--min-part", "0"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["n"] == 3 and res["min_part"] == 0.0 and 0.0 <= res["iou"] <= 1.0
    assert cli.main(["train", "hairseg", "--data", "d", "--out", "o", "--augment", "heavy"]) == 2
    assert "invalid choice: 'heavy'" in capsys.readouterr().err
