"""pipeline.data.dataset: determinism, flip consistency, GT consistency, files, resume, torch."""
import os
import time

import numpy as np
import pytest
import torch

from kernels.grid import HairGrid
from kernels.strands import Strands
from pipeline.data import bust as B
from pipeline.data import dataset as DS

G = HairGrid.default()
KW = dict(n_near=3000, n_uniform=1000, n_column=1000, sigma=0.004, n_orient=16)


def hanging_strands(every=25, n=20, length=0.16):
    """Simple hair: from every ``every``-th scalp root out along the normal, then down."""
    r, nr = B.scalp_roots()
    r, nr = r[::every].astype(np.float64), nr[::every].astype(np.float64)
    t = np.linspace(0.0, 1.0, n)[None, :, None]
    down = np.array([0.0, -1.0, 0.0])
    p = r[:, None] + 0.02 * nr[:, None] * np.sqrt(t) + length * down * t ** 1.5
    p = B.push_outside(p.reshape(-1, 3), offset=0.002)
    return Strands.from_lengths(p.astype(np.float32), np.full(len(r), n))


@pytest.fixture(scope="module")
def strands():
    return hanging_strands()


@pytest.fixture(scope="module")
def pair(strands):
    plain = DS.build_sample(strands, seed=5, augment={"flip": False}, **KW)
    flip = DS.build_sample(strands, seed=5, augment={"flip": True}, **KW)
    return plain, flip


def test_keys_dtypes_and_meta(pair):
    s, _ = pair
    assert tuple(s) == DS.SAMPLE_KEYS
    D, H, W = G.shape
    assert s["occupancy"].shape == (D, H, W) and s["occupancy"].dtype == np.uint8
    assert s["orientation"].shape == (D, H, W, 3) and s["orientation"].dtype == np.float16
    assert s["dir2d_256"].shape == (256, 256, 2) and s["luminance_512"].shape == (512, 512)
    assert s["points"].shape == (5000, 3) and s["points_ori"].dtype == np.float16
    m = DS.sample_meta(s)
    assert m["augmentation"]["flip"] is False and m["seed"] == 5 and m["n_near"] == 3000
    assert s["occupancy"].sum() > 500 and s["mask_256"].sum() > 500
    # luminance in [0, 1], zero off the mask; theta in [0, pi)
    lum = s["luminance_512"].astype(np.float32)
    assert lum.min() >= 0 and lum.max() <= 1 and np.all(lum[s["mask_512"] == 0] == 0)
    th = s["gabor_theta_256"].astype(np.float32)
    assert th.min() >= 0 and th.max() <= np.pi + 1e-3
    # dir2d is unit inside the mask, zero outside
    d2 = s["dir2d_256"].astype(np.float32)
    m256 = s["mask_256"].astype(bool)
    np.testing.assert_allclose(np.linalg.norm(d2[m256], axis=1), 1.0, atol=2e-3)
    assert np.all(d2[~m256] == 0)
    # hanging hair points downward on screen over most of the mask
    assert (d2[m256][:, 1] < 0).mean() > 0.7


def test_gt_matches_fields(pair):
    s, _ = pair
    v = np.floor(G.world_to_voxel(s["points"].astype(np.float64))).astype(int)
    inside = np.all((v >= 0) & (v < [G.W, G.H, G.D]), axis=1)
    occ = np.zeros(len(v), np.uint8)
    occ[inside] = s["occupancy"][v[inside, 2], v[inside, 1], v[inside, 0]]
    assert (occ == s["points_occ"]).mean() > 0.99
    assert s["points_occ"][:3000].mean() > 0.5  # near points mostly inside the hair
    # hair depth is in front of (or at) the bust where both are seen
    both = (s["mask_256"] > 0) & (s["bust_depth_256"] < G.D)
    assert (s["depth_256"][both] <= s["bust_depth_256"][both] + 0.5).mean() > 0.98


def test_same_seed_identical(strands, pair):
    a = DS.build_sample(strands, seed=11, **KW)
    b = DS.build_sample(strands, seed=11, **KW)
    for k in DS.SAMPLE_KEYS:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    c = DS.build_sample(strands, seed=12, **KW)
    assert DS.sample_meta(a)["augmentation"] != DS.sample_meta(c)["augmentation"]
    assert DS.sample_seed(3, 4) == DS.sample_seed(3, 4) != DS.sample_seed(3, 5)


def test_flip_is_consistent(pair):
    a, b = pair
    # strands mirrored about the bust mid-plane
    cx = B.head_center()[0]
    np.testing.assert_allclose(b["strands_points"][:, 0], 2 * cx - a["strands_points"][:, 0], atol=2e-6)
    # voxel fields mirrored along x, orientation x negated
    occ_a, occ_b = a["occupancy"], b["occupancy"][:, :, ::-1]
    assert (occ_a == occ_b).mean() > 0.9999
    both = (occ_a > 0) & (occ_b > 0)
    oa = a["orientation"].astype(np.float32)[both]
    ob = b["orientation"].astype(np.float32)[:, :, ::-1][both]
    np.testing.assert_allclose(ob * [-1, 1, 1], oa, atol=5e-3)
    # 2-D maps mirrored, dir2d x negated
    for k in ("mask_256", "mask_512"):
        assert (a[k] == b[k][:, ::-1]).mean() > 0.999
    m = (a["mask_256"] > 0) & (b["mask_256"][:, ::-1] > 0)
    da, db = a["dir2d_256"].astype(np.float32)[m], b["dir2d_256"].astype(np.float32)[:, ::-1][m]
    assert (np.abs(db * [-1, 1] - da).max(axis=1) < 5e-3).mean() > 0.99
    np.testing.assert_allclose(b["depth_256"][:, ::-1][m], a["depth_256"][m], atol=0.05)
    # undirected Gabor angle: theta -> pi - theta under a mirror
    conf = (a["gabor_conf_256"] > 0.3) & m
    ta = a["gabor_theta_256"].astype(np.float64)[conf]
    tb = b["gabor_theta_256"].astype(np.float64)[:, ::-1][conf]
    d = np.abs(((np.pi - tb) - ta + np.pi / 2) % np.pi - np.pi / 2)
    assert np.median(d) < np.deg2rad(6)
    assert DS.sample_meta(b)["augmentation"]["flip"] is True


def test_apply_augmentation_math(strands):
    c = B.head_center()
    p = Strands.from_list([np.array([c + [0.0, 0.05, 0.12], c + [0.02, -0.1, 0.13]])])
    q = DS.apply_augmentation(p, {"flip": True, "scale": 1.05, "rotation_deg": 5.0})
    a = np.deg2rad(5.0)
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    x = p.points.astype(np.float64).copy()
    x[:, 0] = 2 * c[0] - x[:, 0]
    np.testing.assert_allclose(q.points, (x - c) @ R.T * 1.05 + c, atol=1e-6)
    s = DS.apply_augmentation(strands, {"scale": 0.95})  # shrinking pushes hair out of the head
    assert B.bust_sdf(s.points).min() >= 0.0
    with pytest.raises(ValueError, match="scale"):
        DS.apply_augmentation(p, {"scale": 0.0})
    with pytest.raises(ValueError, match="unknown"):
        DS.apply_augmentation(p, {"shear": 1.0})


def test_write_load_and_errors(tmp_path, pair):
    s, _ = pair
    p = DS.write_sample(tmp_path / "sample_000000.npz", s)
    back = DS.load_sample(p)
    for k in DS.SAMPLE_KEYS:
        np.testing.assert_array_equal(back[k], s[k])
    assert not [f for f in os.listdir(tmp_path) if f.startswith(".")]  # no temp left
    with pytest.raises(ValueError, match="missing keys"):
        DS.write_sample(tmp_path / "x.npz", {"occupancy": s["occupancy"]})
    bad = tmp_path / "sample_000001.npz"
    bad.write_bytes(p.read_bytes()[:1000])
    with pytest.raises(ValueError, match="sample_000001"):
        DS.load_sample(bad)
    with pytest.raises(ValueError, match="at least 2 points"):
        DS.build_sample(Strands.from_list([np.zeros((1, 3))]), **KW)


def test_build_dataset_shards_resume_and_torch(tmp_path, strands):
    from pipeline.io.formats import save_strands

    src = tmp_path / "src"
    src.mkdir()
    save_strands(strands.subset(np.arange(0, len(strands), 2)), src / "a.npz")
    save_strands(strands.subset(np.arange(1, len(strands), 2)), src / "b.npz")
    out = tmp_path / "out"
    kw = dict(from_data=src, progress=False, **KW)
    p0 = DS.build_dataset(out, 3, seed=2, shard=(0, 2), **kw)
    assert [p.name for p in p0] == ["sample_000000.npz", "sample_000002.npz"]
    p1 = DS.build_dataset(out, 3, seed=2, shard="1/2", **kw)
    assert [p.name for p in p1] == ["sample_000001.npz"]
    m = [DS.sample_meta(DS.load_sample(p)) for p in sorted(out.glob("sample_*.npz"))]
    assert [x["source"] for x in m] == ["a.npz", "b.npz", "a.npz"]
    assert m[0]["seed"] == DS.sample_seed(2, 0) and m[2]["seed"] == DS.sample_seed(2, 2)
    # resume: existing good files are kept, a damaged one is rebuilt identically
    mt = {p.name: p.stat().st_mtime_ns for p in out.glob("sample_*.npz")}
    good = DS.load_sample(out / "sample_000002.npz")
    (out / "sample_000002.npz").write_bytes(b"garbage")
    DS.build_dataset(out, 3, seed=2, **kw)
    assert (out / "sample_000000.npz").stat().st_mtime_ns == mt["sample_000000.npz"]
    again = DS.load_sample(out / "sample_000002.npz")
    for k in DS.SAMPLE_KEYS:
        np.testing.assert_array_equal(again[k], good[k])
    with pytest.raises(ValueError, match="shard"):
        DS.build_dataset(out, 3, shard=(2, 2), **kw)
    # a passed deadline keeps what exists and starts nothing new
    (out / "sample_000001.npz").unlink()
    left = DS.build_dataset(out, 3, seed=2, deadline=time.time() - 1.0, **kw)
    assert [p.name for p in left] == ["sample_000000.npz", "sample_000002.npz"]
    assert not (out / "sample_000001.npz").exists()
    DS.build_dataset(out, 3, seed=2, **kw)
    # resuming into a folder of another dataset fails and changes nothing
    mt = {p.name: p.stat().st_mtime_ns for p in out.glob("sample_*.npz")}
    with pytest.raises(ValueError, match="dataset seed 2.*seed 3"):
        DS.build_dataset(out, 4, seed=3, **kw)
    with pytest.raises(ValueError, match="from the generator"):
        DS.build_dataset(out, 4, seed=2, progress=False, **KW)
    with pytest.raises(ValueError, match="light 'fixed'.*asks for 'random'"):
        DS.build_dataset(out, 3, seed=2, light="random", **kw)
    with pytest.raises(ValueError, match="light must be one of"):
        DS.build_dataset(tmp_path / "never", 3, seed=2, light="sunny", **kw)
    assert not (tmp_path / "never").exists()
    assert {p.name: p.stat().st_mtime_ns for p in out.glob("sample_*.npz")} == mt
    # torch dataset
    ds = DS.HairDataset(out)
    assert len(ds) == 3
    item = ds[1]
    assert set(item) == set(DS.HairDataset.DEFAULT_KEYS)
    assert all(v.dtype == torch.float32 for v in item.values())
    assert item["orientation"].shape == (96, 128, 128, 3)
    np.testing.assert_array_equal(item["mask_256"].numpy(), DS.load_sample(ds.files[1])["mask_256"])
    batch = next(iter(torch.utils.data.DataLoader(DS.HairDataset(out, keys=["mask_256", "points"]), batch_size=2)))
    assert batch["mask_256"].shape == (2, 256, 256) and batch["points"].shape == (2, 5000, 3)
    # in-memory cache: the same tensors, each file read once, shared across re-listings
    keys = ("mask_256", "depth_256", "points", "points_ori")
    cache = {}
    cached = DS.HairDataset(out, keys=keys, cache=cache)
    held = cached.preload(threads=2)
    ref = [DS.load_sample(f) for f in cached.files]
    assert held == sum(ref[i][k].nbytes for i in range(3) for k in keys)
    assert len(cache) == 3
    with pytest.raises(ValueError, match="cache"):
        DS.HairDataset(out).preload()
    (out / "sample_000000.npz").rename(out / "sample_000000.npz.aside")  # no longer readable by name
    try:
        again = DS.HairDataset(out, keys=keys, cache=cache)
        assert len(again) == 2 and again.preload() == held - sum(ref[0][k].nbytes for k in keys)
        first = cached[0]  # listed before the move: served from the cache
        assert all(v.dtype == torch.float32 for v in first.values())
        for k in keys:
            np.testing.assert_array_equal(first[k].numpy(), ref[0][k].astype(np.float32))
        first["points"] += 1.0  # callers get copies: the cache stays as read
        np.testing.assert_array_equal(cached[0]["points"].numpy(), ref[0]["points"].astype(np.float32))
    finally:
        (out / "sample_000000.npz.aside").rename(out / "sample_000000.npz")


def test_register_synth_parses():
    import argparse

    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="cmd")
    from pipeline.cli import synth as synth_cli

    synth_cli.register(sub)
    a = ap.parse_args(["synth", "--count", "4", "--out", "d", "--seed", "3", "--shard", "1/2",
                       "--n-strands", "500"])
    assert (a.count, a.out, a.seed, a.shard, a.n_strands, a.from_data) == (4, "d", 3, "1/2", 500, None)
    assert a.func is synth_cli._cmd_synth and a.light == "fixed"
    assert ap.parse_args(["synth", "--count", "1", "--out", "d", "--light", "random"]).light == "random"
    assert a.threads == 1 and ap.parse_args(["synth", "--count", "1", "--out", "d", "--threads", "2"]).threads == 2
    with pytest.raises(ValueError, match="threads"):
        DS.set_threads(0)


def test_column_points_lie_in_mask_columns():
    g = HairGrid.default()
    mask = np.zeros((256, 256), bool)
    mask[100:110, 40:45] = True
    p = DS.column_points(mask, g, 5000, seed=3)
    q = g.world_to_pixel(p.astype(np.float64), 256)
    ix, iy = np.floor(q[:, 0]).astype(int), np.floor(q[:, 1]).astype(int)
    assert mask[iy, ix].all()
    # depths cover the whole grid uniformly
    assert q[:, 2].min() >= 0 and q[:, 2].max() <= g.D
    hist = np.histogram(q[:, 2], bins=4, range=(0, g.D))[0]
    assert hist.min() > 0.8 * 5000 / 4
    np.testing.assert_array_equal(p, DS.column_points(mask, g, 5000, seed=3))


def test_draw_light_ranges_and_determinism():
    from kernels.raster import DEFAULT_LIGHT

    vs = np.array([DS.draw_light(k) for k in range(400)])
    np.testing.assert_allclose(np.linalg.norm(vs, axis=1), 1.0, atol=1e-12)
    az = np.rad2deg(np.arctan2(vs[:, 0], vs[:, 2]))
    el = np.rad2deg(np.arcsin(vs[:, 1]))
    assert az.min() >= -60 and az.max() <= 60 and az.min() < -50 and az.max() > 50
    assert el.min() >= 0 and el.max() <= 60 and el.min() < 5 and el.max() > 55
    assert DS.draw_light(7) == DS.draw_light(7) and DS.draw_light(7) != DS.draw_light(8)
    d = np.asarray(DEFAULT_LIGHT) / np.linalg.norm(DEFAULT_LIGHT)
    assert DS.sample_light(3, "fixed") == pytest.approx(tuple(d))
    assert DS.sample_light(3, "random") == DS.draw_light(3)
    # the fixed light lies inside the random ranges
    assert -60 <= np.rad2deg(np.arctan2(d[0], d[2])) <= 60 and 0 <= np.rad2deg(np.arcsin(d[1])) <= 60
    with pytest.raises(ValueError, match="light must be one of"):
        DS.sample_light(0, "sunny")


def test_random_light_changes_the_render_only(strands, pair):
    """light="random": the fields and query points are the fixed-light sample's; the
    luminance is the rasterizer's with draw_light(seed), recomputed here on its own."""
    from kernels.raster import rasterize_strands
    from pipeline.data.bust import bust_depth_map
    from pipeline.photo.preprocess import normalize_luminance

    plain = pair[0]
    lit = DS.build_sample(strands, seed=5, augment={"flip": False}, light="random", **KW)
    for k in ("occupancy", "orientation", "points", "points_occ", "points_ori", "mask_256", "dir2d_256",
              "depth_256", "mask_512"):
        np.testing.assert_array_equal(lit[k], plain[k])
    pts, off = strands.to_torch("cpu")
    bd512, _ = bust_depth_map(512, G)
    r = rasterize_strands(pts, off, G, 512, seed=5, occluder_depth=bd512, light_dir=DS.draw_light(5))
    ref = normalize_luminance(r.luminance.numpy(), r.mask.numpy()).astype(np.float16)
    np.testing.assert_array_equal(lit["luminance_512"], ref)
    assert np.abs(lit["luminance_512"].astype(np.float32) - plain["luminance_512"].astype(np.float32)).max() > 0.05
    m, mp = DS.sample_meta(lit), DS.sample_meta(plain)
    assert m["light"] == "random" and m["light_dir"] == pytest.approx(list(DS.draw_light(5)))
    assert mp["light"] == "fixed" and mp["light_dir"] == pytest.approx(list(DS.sample_light(5, "fixed")))
