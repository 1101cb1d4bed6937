"""IRHairNet architecture, encoding, query, dense prediction, losses and metrics vs numpy."""
import numpy as np
import pytest
import torch
import torch.nn.functional as F

from kernels.grid import HairGrid
from nets.irhairnet import IRHairNet, IRHairNetConfig, encode_inputs, export_weights, load_irhairnet, predict_fields
from nets.losses import occupancy_loss, orientation_loss, visibility_weights
from nets.metrics import field_metrics, occupancy_metrics, orientation_l2
from nets.vifu import ToVoxel, theta_widths

TINY = IRHairNetConfig.tiny()


@pytest.fixture(scope="module")
def tiny_model():
    torch.manual_seed(0)
    return IRHairNet(TINY).eval()


def _inputs(b=1, seed=0, lum=True):
    g = torch.Generator().manual_seed(seed)
    d = torch.randn(b, 256, 256, 2, generator=g)
    bust = torch.rand(b, 256, 256, generator=g) * 120
    return encode_inputs(d, bust, luminance=torch.rand(b, 512, 512, generator=g) if lum else None)


def test_encode_inputs_matches_numpy():
    rng = np.random.default_rng(1)
    d = rng.normal(size=(256, 256, 2)).astype(np.float32)
    d[:10] = 0
    mask = (rng.random((256, 256)) > 0.3).astype(np.uint8)
    bust = rng.uniform(0, 120, (256, 256)).astype(np.float32)
    out = encode_inputs(torch.from_numpy(d), torch.from_numpy(bust), mask=torch.from_numpy(mask))["coarse"][0]
    th = np.arctan2(d[..., 1], d[..., 0])
    valid = (np.abs(d).sum(-1) > 0) & (mask > 0)
    np.testing.assert_allclose(out[0].numpy(), np.where(valid, np.cos(2 * th), 0), atol=1e-5)
    np.testing.assert_allclose(out[1].numpy(), np.where(valid, np.sin(2 * th), 0), atol=1e-5)
    np.testing.assert_allclose(out[2].numpy(), np.where(bust < 96, (96 - bust) / 96, 0), atol=1e-6)
    flipped = encode_inputs(-torch.from_numpy(d), torch.from_numpy(bust), mask=torch.from_numpy(mask))
    assert torch.allclose(flipped["coarse"][0], out, atol=1e-6)  # undirected encoding
    with pytest.raises(ValueError, match="orientation_2ch"):
        encode_inputs(torch.zeros(256, 256, 3), torch.zeros(256, 256))
    with pytest.raises(ValueError, match="bust_depth"):
        encode_inputs(torch.zeros(256, 256, 2), torch.zeros(128, 128))


def test_full_config_shapes_on_meta_device():
    cfg = IRHairNetConfig.full()
    with torch.device("meta"):
        m = IRHairNet(cfg)
        feats = m.coarse.encoder(torch.empty(1, 3, 256, 256))
        lat = m.coarse(torch.empty(1, 3, 256, 256))
        loc = m.hourglass(torch.empty(1, 1, 512, 512))
    assert [tuple(f.shape[1:]) for f in feats] == [(32, 128, 128), (64, 64, 64), (128, 32, 32),
                                                   (256, 16, 16), (256, 8, 8)]
    assert tuple(lat.shape) == (1, 64, 96, 128, 128) and m.coarse.latent_shape == (96, 128, 128)
    assert tuple(loc.shape) == (1, 32, 256, 256)
    assert [b.widths[0] for b in m.coarse.bridges] == [257, 513, 257, 129, 65]
    assert m.dec_ori[0].in_features == 65 and m.dec_ori[-1].out_features == 3
    assert m.fine_occ[0].in_features == 289 and [l.out_features for l in m.fine_ori] == [512, 256, 128, 64, 3]
    n = sum(p.numel() for p in m.parameters())
    assert n * 2 < 40e6  # fp16 weights fit in 40 MB


def test_tiny_shapes_every_stage(tiny_model):
    m = tiny_model
    ins = _inputs(2)
    x = F.interpolate(ins["coarse"], size=(64, 64), mode="bilinear", antialias=True, align_corners=False)
    feats = m.coarse.encoder(x)
    assert [tuple(f.shape) for f in feats] == [(2, 8, 32, 32), (2, 16, 16, 16), (2, 16, 8, 8), (2, 16, 4, 4)]
    with torch.no_grad():
        f = m.encode(ins, fine=True)
        assert tuple(f["latent"].shape) == (2, 8, 24, 32, 32) and tuple(f["local"].shape) == (2, 8, 32, 32)
        out = m.query(f, torch.rand(2, 50, 3) * 0.2 + torch.tensor([-0.1, 1.5, -0.1]))
    for k in ("occ_logit", "coarse_occ_logit"):
        assert out[k].shape == (2, 50)
    for k in ("orientation", "coarse_orientation"):
        assert out[k].shape == (2, 50, 3)
        torch.testing.assert_close(out[k].norm(dim=-1), torch.ones(2, 50))


def test_tovoxel_uses_depth_and_matches_naive_reference():
    torch.manual_seed(0)
    tv = ToVoxel(5, 4, 6, cap=None, slab_voxels=64)
    assert tv.widths == (10, 40, 20, 10, 6) and theta_widths(65, 128) == (128, 64, 32)
    f2d = torch.ones(1, 5, 4, 4)  # constant 2D input
    up = torch.zeros(1, 4, 8, 4, 4)  # constant 3D input
    with torch.no_grad():
        out = tv(f2d, up, 8)
        assert out.shape == (1, 6, 8, 4, 4)
        per_z = out[0, :, :, 0, 0]
        assert (per_z[:, 1:] - per_z[:, :-1]).abs().max() > 1e-4  # varies along z
        assert torch.allclose(out, out[..., :1, :1].expand_as(out))  # constant in x, y
        tv.wz.zero_()
        flat = tv(f2d, up, 8)
        assert torch.allclose(flat, flat[:, :, :1].expand_as(flat))  # only z made it vary
    torch.manual_seed(1)
    tv = ToVoxel(3, 2, 4, slab_voxels=40)
    f2d, up = torch.randn(2, 3, 5, 5), torch.randn(2, 2, 6, 5, 5)
    z = (np.arange(6) + 0.5) / 6
    x = np.concatenate([np.broadcast_to(f2d.numpy()[:, :, None], (2, 3, 6, 5, 5)), up.numpy(),
                        np.broadcast_to(z[None, None, :, None, None], (2, 1, 6, 5, 5))], 1)
    x = np.moveaxis(x, 1, -1).astype(np.float64)
    W1 = np.concatenate([tv.w2d.weight.detach().numpy(), tv.w3d.weight.detach().numpy(),
                         tv.wz.detach().numpy()[:, None]], 1)
    lrelu = lambda a: np.where(a > 0, a, 0.01 * a)
    h = lrelu(x @ W1.T + tv.w2d.bias.detach().numpy())
    for lin in tv.rest:
        h = lrelu(h @ lin.weight.detach().numpy().T + lin.bias.detach().numpy())
    ref = np.moveaxis(h, -1, 1)
    np.testing.assert_allclose(tv(f2d, up, 6).detach().numpy(), ref, atol=1e-5)  # autograd path
    with torch.no_grad():
        np.testing.assert_allclose(tv(f2d, up, 6).numpy(), ref, atol=1e-5)  # slab path


def test_query_samples_latent_at_voxel_centres(tiny_model):
    m = tiny_model
    g = HairGrid.default()
    lat = torch.randn(1, 8, 24, 32, 32)
    # the latent's own voxel centres: a grid 4x coarser over the same box
    iz, iy, ix = 5, 17, 9
    v = torch.tensor([[(ix + 0.5) * 4, (iy + 0.5) * 4, (iz + 0.5) * 4]], dtype=torch.float32)
    p = g.voxel_to_world(v)
    with torch.no_grad():
        out = m.query({"latent": lat}, p[None])
        x = torch.cat([lat[0, :, iz, iy, ix], torch.tensor([(iz + 0.5) / 24])])
        h = x
        for i, lin in enumerate(m.dec_occ):
            h = lin(h)
            if i < len(m.dec_occ) - 1:
                h = F.leaky_relu(h, 0.01)
    torch.testing.assert_close(out["occ_logit"][0, 0], h[0], atol=1e-5, rtol=1e-5)


def test_predict_fields_dense_chunked(tiny_model):
    ins = _inputs(1, lum=False)
    g1 = HairGrid.default()
    occ, ori = predict_fields(tiny_model, ins, g1, chunk=100000, fine=False, mask_orientation=False)
    assert occ.shape == (96, 128, 128) and ori.shape == (96, 128, 128, 3)
    assert occ.dtype == torch.float32 and occ.is_contiguous() and ori.is_contiguous()
    occ2, ori2 = predict_fields(tiny_model, ins, g1, chunk=77777, fine=False, mask_orientation=False)
    torch.testing.assert_close(occ, occ2)
    torch.testing.assert_close(ori.norm(dim=-1), torch.ones(96, 128, 128))
    # spot check against a direct query at voxel centres
    idx = [(3, 40, 70), (50, 100, 20), (95, 0, 127)]
    v = torch.tensor([[x + 0.5, y + 0.5, z + 0.5] for z, y, x in idx])
    with torch.no_grad():
        out = tiny_model(ins, g1.voxel_to_world(v)[None])
    for j, (z, y, x) in enumerate(idx):
        assert abs(occ[z, y, x] - torch.sigmoid(out["occ_logit"][0, j])) < 1e-5
        torch.testing.assert_close(ori[z, y, x], out["orientation"][0, j], atol=1e-5, rtol=1e-5)
    # masked orientation: zero exactly where occupancy < 0.5
    occ_m, ori_m = predict_fields(tiny_model, ins, g1, fine=False)
    assert torch.equal(ori_m.norm(dim=-1) > 0, occ_m >= 0.5)


def test_predict_fields_x2_with_fine(tiny_model):
    occ, ori = predict_fields(tiny_model, _inputs(1), HairGrid(2), chunk=1 << 20, fine=True)
    assert occ.shape == (192, 256, 256) and ori.shape == (192, 256, 256, 3)
    assert torch.isfinite(occ).all() and ((occ >= 0) & (occ <= 1)).all()
    with pytest.raises(ValueError, match="chunk"):
        predict_fields(tiny_model, _inputs(1), HairGrid(1), chunk=0)


def test_vifu_off_ablation_and_stage_flags():
    m = IRHairNet(IRHairNetConfig.tiny(vifu=False, fine=False))
    with torch.no_grad():
        f = m.encode(_inputs(1, lum=False))
    assert tuple(f["latent"].shape) == (1, 8, 24, 32, 32)
    with pytest.raises(ValueError, match="fine"):
        m.set_stage("fine")
    m2 = IRHairNet(TINY).set_stage("fine")
    assert not any(p.requires_grad for p in m2.coarse_parameters())
    assert all(p.requires_grad for p in m2.fine_parameters())
    with pytest.raises(ValueError, match="stage"):
        m2.set_stage("medium")


def test_export_load_roundtrip(tmp_path, tiny_model):
    path = export_weights(tiny_model, tmp_path / "w.pt", fp16=True)
    n = sum(p.numel() for p in tiny_model.parameters())
    assert path.stat().st_size < n * 2 + 200_000
    m = load_irhairnet(path, "cpu")
    assert m.config == tiny_model.config
    ins, pts = _inputs(1), torch.rand(1, 64, 3) * 0.3 + torch.tensor([-0.15, 1.4, -0.15])
    with torch.no_grad():
        a = tiny_model(ins, pts, )["coarse_occ_logit"]
        b = m(ins, pts)["coarse_occ_logit"]
    torch.testing.assert_close(a, b, atol=2e-2, rtol=2e-2)
    (tmp_path / "junk.pt").write_bytes(b"\x00junk")
    with pytest.raises(ValueError, match="junk.pt"):
        load_irhairnet(tmp_path / "junk.pt")
    blob = torch.load(path, weights_only=True)
    blob["state_dict"].pop(next(iter(blob["state_dict"])))
    torch.save(blob, tmp_path / "short.pt")
    with pytest.raises(ValueError, match="do not match"):
        load_irhairnet(tmp_path / "short.pt")
    with pytest.raises(FileNotFoundError, match="IRHairNet"):
        load_irhairnet(tmp_path / "missing.pt")


def _np_bce(x, y, w, lam):
    ls = lambda a: -np.log1p(np.exp(-a))
    return -np.mean(w * (lam * y * ls(x) + (1 - lam) * (1 - y) * ls(-x)))


def test_losses_match_numpy():
    rng = np.random.default_rng(3)
    g = HairGrid.default()
    pts = rng.uniform(g.bounds[0], g.bounds[1], (2, 300, 3)).astype(np.float32)
    depth = rng.uniform(0, 96, (2, 256, 256)).astype(np.float32)
    w = visibility_weights(torch.from_numpy(pts), torch.from_numpy(depth)).numpy()
    v = g.world_to_voxel(pts.astype(np.float64))
    px, py = np.floor(v[..., 0] * 2).astype(int).clip(0, 255), np.floor(v[..., 1] * 2).astype(int).clip(0, 255)
    dref = np.stack([depth[b][py[b], px[b]] for b in range(2)])
    np.testing.assert_array_equal(w, np.where(v[..., 2] - dref < 5, 10.0, 1.0))
    x = rng.normal(size=(2, 300)).astype(np.float32)
    y = (rng.random((2, 300)) > 0.7).astype(np.float32)
    got = occupancy_loss(torch.from_numpy(x), torch.from_numpy(y), torch.from_numpy(w), balance=0.3).item()
    np.testing.assert_allclose(got, _np_bce(x, y, w, 0.3), rtol=1e-5)
    lam = np.clip(1 - y.mean(-1, keepdims=True), 0.05, 0.95)
    got = occupancy_loss(torch.from_numpy(x), torch.from_numpy(y), torch.from_numpy(w)).item()
    np.testing.assert_allclose(got, _np_bce(x, y, w, lam), rtol=1e-5)
    o, t = rng.normal(size=(2, 300, 3)), rng.normal(size=(2, 300, 3))
    got = orientation_loss(torch.from_numpy(o), torch.from_numpy(t), torch.from_numpy(y), torch.from_numpy(w)).item()
    np.testing.assert_allclose(got, (w * y * np.abs(o - t).sum(-1)).sum() / y.sum(), rtol=1e-5)
    with pytest.raises(ValueError, match="lambda"):
        occupancy_loss(torch.from_numpy(x), torch.from_numpy(y), balance=1.5)


def test_metrics_match_numpy():
    rng = np.random.default_rng(4)
    p = rng.random((12, 10, 8)).astype(np.float32)
    gt = rng.random((12, 10, 8)) > 0.6
    po, go = rng.normal(size=(12, 10, 8, 3)), rng.normal(size=(12, 10, 8, 3))
    m = field_metrics(torch.from_numpy(p), torch.from_numpy(po), torch.from_numpy(gt.astype(np.uint8)),
                      torch.from_numpy(go))
    pr = p >= 0.5
    tp, fp, fn = (pr & gt).sum(), (pr & ~gt).sum(), (~pr & gt).sum()
    assert m["precision"] == pytest.approx(tp / (tp + fp))
    assert m["recall"] == pytest.approx(tp / (tp + fn))
    assert m["iou"] == pytest.approx(tp / (tp + fp + fn))
    assert m["orientation_l2"] == pytest.approx(np.linalg.norm(po[gt] - go[gt], axis=-1).mean(), rel=1e-6)
    assert occupancy_metrics(torch.zeros(3), torch.zeros(3)) == {"precision": 1.0, "recall": 1.0, "iou": 1.0}
    assert np.isnan(orientation_l2(torch.zeros(2, 3), torch.zeros(2, 3), torch.zeros(2)))
    with pytest.raises(ValueError, match="shape"):
        occupancy_metrics(torch.zeros(3), torch.zeros(4))


def test_predict_fields_column_mask(tiny_model):
    """Only voxels in the masked columns are queried; they equal the dense prediction."""
    from nets.irhairnet import column_mask_for

    ins = _inputs(1, lum=False)
    g1 = HairGrid.default()
    mask2d = torch.zeros(256, 256, dtype=torch.bool)
    mask2d[60:90, 100:140] = True
    cols = column_mask_for(mask2d, g1, dilate_voxels=1)
    # pixels 60..89 -> voxel rows 30..44, dilated by one
    assert cols.shape == (128, 128) and cols[29:46, 49:71].all() and cols.sum() == 17 * 22
    dense, dense_o = predict_fields(tiny_model, ins, g1, fine=False, mask_orientation=False)
    occ, ori = predict_fields(tiny_model, ins, g1, fine=False, mask_orientation=False, column_mask=cols)
    torch.testing.assert_close(occ[:, cols], dense[:, cols])
    torch.testing.assert_close(ori[:, cols], dense_o[:, cols])
    assert torch.all(occ[:, ~cols] == 0) and torch.all(ori[:, ~cols] == 0)
    with pytest.raises(ValueError, match="column_mask"):
        predict_fields(tiny_model, ins, g1, fine=False, column_mask=torch.ones(10, 10, dtype=torch.bool))
    # a voxel mask on top: only voxels in both are queried, with the dense values
    vm = torch.zeros(g1.shape, dtype=torch.bool)
    vm[10:50, 20:40, :] = True
    both = vm & cols[None]
    occ2, ori2 = predict_fields(tiny_model, ins, g1, fine=False, mask_orientation=False, column_mask=cols,
                                voxel_mask=vm)
    assert 0 < int(both.sum()) < int(cols.sum()) * g1.D
    torch.testing.assert_close(occ2[both], dense[both])
    torch.testing.assert_close(ori2[both], dense_o[both])
    assert torch.all(occ2[~both] == 0) and torch.all(ori2[~both] == 0)
    occ3, _ = predict_fields(tiny_model, ins, g1, fine=False, mask_orientation=False, voxel_mask=vm)
    torch.testing.assert_close(occ3[vm], dense[vm])
    assert torch.all(occ3[~vm] == 0)
    with pytest.raises(ValueError, match="voxel_mask"):
        predict_fields(tiny_model, ins, g1, fine=False, voxel_mask=torch.ones(4, 4, 4, dtype=torch.bool))


def test_column_mask_adds_bust_columns():
    """Columns the bust covers join the mask's (hair hidden behind the head is in no mask);
    checked against a plain numpy footprint test on 2x2 pixel blocks."""
    from nets.irhairnet import column_mask_for

    g = HairGrid.default()
    mask2d = np.zeros((256, 256), bool)
    mask2d[20:30, 40:50] = True
    yy, xx = np.mgrid[0:256, 0:256]
    bust = np.where((yy - 150) ** 2 + (xx - 128) ** 2 < 40 ** 2, 50.0, float(g.D)).astype(np.float32)
    bust[0, 0] = g.D + 7.0  # beyond the grid counts as empty too
    cols = column_mask_for(torch.from_numpy(mask2d), g, dilate_voxels=0, occluder_depth=torch.from_numpy(bust))
    ref = (mask2d | (bust < g.D)).reshape(128, 2, 128, 2).any(axis=(1, 3))
    np.testing.assert_array_equal(cols.numpy(), ref)
    only_mask = column_mask_for(torch.from_numpy(mask2d), g, dilate_voxels=0)
    assert only_mask.sum() == 25 and cols.sum() > 25 * 10
    with pytest.raises(ValueError, match="occluder_depth"):
        column_mask_for(torch.from_numpy(mask2d), g, occluder_depth=torch.zeros(4, 5))


def test_mirror_inputs_is_the_encoding_of_the_mirrored_maps():
    """Reference: mirror the raw maps (columns reversed, u -> -u) and encode them."""
    from nets.irhairnet import mirror_inputs

    g = torch.Generator().manual_seed(3)
    d = torch.randn(1, 256, 256, 2, generator=g)
    bust = torch.rand(1, 256, 256, generator=g) * 120
    lum = torch.rand(1, 512, 512, generator=g)
    mask = torch.rand(1, 256, 256, generator=g) > 0.3
    ins = encode_inputs(d, bust, mask=mask, luminance=lum)
    dm = d.flip(2).clone()
    dm[..., 0] = -dm[..., 0]
    ref = encode_inputs(dm, bust.flip(2), mask=mask.flip(2), luminance=lum.flip(2))
    got = mirror_inputs(ins)
    assert set(got) == set(ref)
    for k in ref:
        torch.testing.assert_close(got[k], ref[k], atol=1e-6, rtol=1e-6)
    back = mirror_inputs(got)
    for k in ins:
        torch.testing.assert_close(back[k], ins[k])
    with pytest.raises(ValueError, match="unknown input"):
        mirror_inputs({**ins, "depth": bust})


def test_image_mirror_is_the_training_flip():
    """Reversing image columns / voxel columns mirrors about the bust's mid-plane, the plane
    the dataset flips strands about (pipeline.data.dataset): the grid is centred on it."""
    from pipeline.data.bust import head_center

    cx = float(head_center()[0])
    for scale in (1, 2):
        g = HairGrid(scale)
        lo = g.voxel_to_world(torch.tensor([[0.0, 0.0, 0.0]]))[0, 0].item()
        hi = g.voxel_to_world(torch.tensor([[float(g.W), 0.0, 0.0]]))[0, 0].item()
        assert 0.5 * (lo + hi) == pytest.approx(cx, abs=1e-6)
        q = g.world_to_pixel(torch.tensor([[cx, 1.7, 0.0]], dtype=torch.float64), 256)
        assert float(q[0, 0]) == pytest.approx(128.0, abs=1e-4)


def test_predict_fields_flip_average_matches_two_passes(tiny_model):
    """flip_average == the plain pass averaged with the mirrored pass mirrored back,
    computed here in numpy; masks are asymmetric, so the mirrored pass queries other voxels."""
    from nets.irhairnet import mirror_inputs

    ins = _inputs(1, seed=5)
    g1 = HairGrid.default()
    cols = torch.zeros(128, 128, dtype=torch.bool)
    cols[20:90, 10:75] = True
    vm = torch.zeros(g1.shape, dtype=torch.bool)
    vm[5:70, :, 30:128] = True
    kw = dict(fine=True, mask_orientation=False, chunk=50000)
    o1, r1 = predict_fields(tiny_model, ins, g1, column_mask=cols, voxel_mask=vm, **kw)
    o2, r2 = predict_fields(tiny_model, mirror_inputs(ins), g1, column_mask=cols.flip(1),
                            voxel_mask=vm.flip(2), **kw)
    o2, r2 = o2.numpy()[:, :, ::-1], r2.numpy()[:, :, ::-1].copy()
    r2[..., 0] *= -1
    sel = (vm & cols[None]).numpy()
    occ_ref = np.where(sel, 0.5 * (o1.numpy() + o2), 0.0)
    s = r1.numpy() + r2
    ori_ref = np.where(sel[..., None], s / np.linalg.norm(s, axis=-1, keepdims=True).clip(1e-6), 0.0)
    occ, ori = predict_fields(tiny_model, ins, g1, column_mask=cols, voxel_mask=vm, flip_average=True, **kw)
    np.testing.assert_allclose(occ.numpy(), occ_ref, atol=1e-6)
    np.testing.assert_allclose(ori.numpy(), ori_ref, atol=1e-5)
    # the mirror pass counts
    assert np.abs(ori.numpy()[sel] - r1.numpy()[sel]).max() > 1e-2
    assert np.abs(occ.numpy()[sel] - o1.numpy()[sel]).max() > 1e-6
    # masked orientation follows the averaged occupancy
    occ_m, ori_m = predict_fields(tiny_model, ins, g1, column_mask=cols, voxel_mask=vm, flip_average=True,
                                  fine=True, threshold=0.5)
    assert torch.equal(ori_m.norm(dim=-1) > 0, occ_m >= 0.5)
