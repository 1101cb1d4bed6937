"""The photo fit: kernels.photo_fit against numpy references, and pipeline.fit on constructed
volumes (a box under a larger / smaller mask, a known 2-D mismatch, a long-hair volume)."""
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from kernels.grid import HairGrid
from kernels.photo_fit import (
    contain_directions,
    diffuse_correction,
    edit_outline,
    extend_orientation,
    lift_directions,
    visible_span,
)


def _unit(v):
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _random_field(seed, shape=(14, 12, 10), p=0.45):
    rng = np.random.default_rng(seed)
    occ = (rng.random(shape) < p).astype(np.uint8)
    ori = _unit(rng.normal(size=shape + (3,))).astype(np.float32) * occ[..., None]
    zlim = rng.uniform(0, shape[0] + 0.5, size=shape[1:]).astype(np.float32)
    zlim[rng.random(shape[1:]) < 0.3] = shape[0]
    return occ, ori, zlim


# ----------------------------------------------------------------------------- references
def ref_span(occ, zlim):
    D = occ.shape[0]
    vis = (occ != 0) & ((np.arange(D) + 0.5)[:, None, None] < zlim[None])
    any_ = vis.any(0)
    front = np.where(any_, vis.argmax(0), -1)
    back = np.where(any_, D - 1 - vis[::-1].argmax(0), -1)
    return front, back


def ref_outline(occ, carve, zlim, lo, hi, body):
    D = occ.shape[0]
    z = np.arange(D)[:, None, None]
    vis = (z + 0.5) < zlim[None]
    out = occ.copy()
    out[(occ != 0) & carve[None] & vis] = 0
    add = (occ == 0) & (z >= lo[None]) & (z <= hi[None]) & (body == 0)
    out[add] = 1
    return out, add


def ref_extend(ori, known, unknown, max_iters):
    ori = ori.astype(np.float64).copy()
    kn = known.astype(bool).copy()
    todo = unknown.astype(bool) & ~kn
    D, H, W = kn.shape
    for _ in range(max_iters):
        pk = np.pad(kn, 1)
        po = np.pad(ori, ((1, 1), (1, 1), (1, 1), (0, 0)))
        acc = np.zeros(ori.shape)
        for dz in (-1, 0, 1):
            for dy in (-1, 0, 1):
                for dx in (-1, 0, 1):
                    if dx == dy == dz == 0:
                        continue
                    sl = (slice(1 + dz, 1 + dz + D), slice(1 + dy, 1 + dy + H), slice(1 + dx, 1 + dx + W))
                    w = (1 - abs(dx) / 2) * (1 - abs(dy) / 2) * (1 - abs(dz) / 2)
                    acc += w * pk[sl][..., None] * po[sl]
        n = np.linalg.norm(acc, axis=-1)
        new = todo & ~kn & (n > 1e-6)
        if not new.any():
            break
        ori[new] = acc[new] / n[new][:, None]
        kn = kn | new
        if kn[todo].all():
            break
    return ori, kn & todo


def ref_lift(ori, occ, zlim, m, conf, min_conf, layers, max_dz):
    D, H, W = occ.shape
    fixed = np.zeros(occ.shape, bool)
    delta = np.zeros(ori.shape, np.float64)
    for y in range(H):
        for x in range(W):
            if conf[y, x] < min_conf:
                continue
            n = 0
            for z in range(D):
                if n < layers and z + 0.5 < zlim[y, x] and occ[z, y, x]:
                    n += 1
                    d = ori[z, y, x].astype(np.float64)
                    dz = np.clip(d[2], -max_dz, max_dz)
                    s = -1.0 if d[0] * m[y, x, 0] + d[1] * m[y, x, 1] < 0 else 1.0
                    pl = np.sqrt(max(1 - dz * dz, 0.0))
                    fixed[z, y, x] = True
                    delta[z, y, x] = np.array([s * pl * m[y, x, 0], s * pl * m[y, x, 1], dz]) - d
    return fixed, delta


def _shift(a, dz, dy, dx):
    """a[z+dz, y+dy, x+dx] with zeros outside (channels-last kept)."""
    out = np.zeros_like(a)
    D, H, W = a.shape[:3]
    src = a[max(dz, 0):D + min(dz, 0), max(dy, 0):H + min(dy, 0), max(dx, 0):W + min(dx, 0)]
    out[max(-dz, 0):D + min(-dz, 0), max(-dy, 0):H + min(-dy, 0), max(-dx, 0):W + min(-dx, 0)] = src
    return out


def ref_diffuse(ori, occ, fixed, delta, iters, decay):
    occb = occ != 0
    fx = fixed & occb
    d = delta.astype(np.float64) * fx[..., None]
    for _ in range(iters):
        acc = np.zeros(d.shape)
        cnt = np.zeros(occ.shape)
        for off in ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)):
            acc += _shift(d * occb[..., None], *off)
            cnt += _shift(occb.astype(float), *off)
        new = np.where(cnt[..., None] > 0, acc * decay / np.maximum(cnt, 1)[..., None], 0.0)
        d = np.where(fx[..., None], d, np.where(occb[..., None], new, 0.0))
    v = ori.astype(np.float64) + d
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    out = np.where((n > 1e-6) & occb[..., None], v / np.maximum(n, 1e-12), ori)
    return out


def ref_contain(ori, occ, radius, min_length):
    occb = occ != 0
    r = np.arange(-radius, radius + 1)
    g = np.zeros(ori.shape)
    flat = 0.0
    for dz in r:
        for dy in r:
            for dx in r:
                r2 = dx * dx + dy * dy + dz * dz
                if r2 == 0:
                    continue
                if dz > 0:
                    flat += dz / r2
                g += _shift(occb.astype(float), dz, dy, dx)[..., None] * np.array([dx, -dy, -dz]) / r2
    L = np.linalg.norm(g, axis=-1)
    n = g / np.maximum(L, 1e-12)[..., None]
    k = np.minimum(L / flat, 1.0)
    a = (ori * n).sum(-1)
    d = np.where(((a < 0) & (L > 1e-6))[..., None], ori - (k * a)[..., None] * n, ori)
    m = np.linalg.norm(d, axis=-1)
    out = np.where((m >= min_length)[..., None], d / np.maximum(m, 1e-12)[..., None], 0.0)
    return np.where(occb[..., None], out, ori)


# ----------------------------------------------------------------------------- kernels
@pytest.mark.parametrize("seed", [0, 1])
def test_visible_span_matches_reference(device, seed):
    occ, _, zlim = _random_field(seed)
    f, b = visible_span(torch.from_numpy(occ).to(device), torch.from_numpy(zlim).to(device))
    rf, rb = ref_span(occ, zlim)
    np.testing.assert_array_equal(f.cpu().numpy(), rf)
    np.testing.assert_array_equal(b.cpu().numpy(), rb)


def test_edit_outline_matches_reference(device):
    occ, _, zlim = _random_field(2)
    rng = np.random.default_rng(3)
    H, W = occ.shape[1:]
    carve = rng.random((H, W)) < 0.4
    lo = rng.integers(0, 14, (H, W)).astype(np.int32)
    hi = (lo + rng.integers(-2, 6, (H, W))).astype(np.int32)
    body = (rng.random(occ.shape) < 0.2).astype(np.uint8)
    t = lambda a: torch.from_numpy(np.ascontiguousarray(a)).to(device)  # noqa: E731
    out, added = edit_outline(t(occ), t(carve), t(zlim), t(lo), t(hi), t(body).bool())
    r_out, r_add = ref_outline(occ, carve, zlim, lo, hi, body)
    np.testing.assert_array_equal(out.cpu().numpy(), r_out)
    np.testing.assert_array_equal(added.cpu().numpy().astype(bool), r_add)


def test_extend_orientation_matches_reference(device):
    occ, ori, _ = _random_field(4, p=0.15)
    rng = np.random.default_rng(5)
    unknown = (rng.random(occ.shape) < 0.5) & (occ == 0)
    got, filled = extend_orientation(torch.from_numpy(ori).to(device), torch.from_numpy(occ).to(device).bool(),
                                     torch.from_numpy(unknown).to(device), max_iters=6)
    ref, rfilled = ref_extend(ori, occ, unknown, 6)
    np.testing.assert_array_equal(filled.cpu().numpy(), rfilled)
    np.testing.assert_allclose(got.cpu().numpy()[rfilled], ref[rfilled], atol=1e-5)
    assert rfilled.sum() > 50


def test_lift_directions_matches_reference_and_keeps_depth(device):
    occ, ori, zlim = _random_field(6)
    rng = np.random.default_rng(7)
    H, W = occ.shape[1:]
    th = rng.uniform(0, np.pi, (H, W))
    m = np.stack([np.cos(th), np.sin(th)], -1).astype(np.float32)
    conf = rng.random((H, W)).astype(np.float32)
    t = lambda a: torch.from_numpy(np.ascontiguousarray(a)).to(device)  # noqa: E731
    fixed, delta = lift_directions(t(ori), t(occ), t(zlim), t(m), t(conf), 0.3, layers=2, max_dz=0.6)
    r_fixed, r_delta = ref_lift(ori, occ, zlim, m, conf, 0.3, 2, 0.6)
    np.testing.assert_array_equal(fixed.cpu().numpy(), r_fixed)
    np.testing.assert_allclose(delta.cpu().numpy(), r_delta, atol=1e-5)
    new = ori + delta.cpu().numpy()
    z, y, x = np.nonzero(r_fixed)
    # the projection follows the photo (undirected) and the depth is the clamped prediction
    uv = _unit(new[z, y, x, :2])
    assert np.degrees(np.arccos(np.abs((uv * m[y, x]).sum(1)).clip(0, 1))).max() < 0.05
    np.testing.assert_allclose(new[z, y, x, 2], np.clip(ori[z, y, x, 2], -0.6, 0.6), atol=1e-6)


def test_diffuse_correction_matches_reference(device):
    occ, ori, _ = _random_field(8, p=0.7)
    rng = np.random.default_rng(9)
    fixed = (rng.random(occ.shape) < 0.1) & (occ != 0)
    delta = rng.normal(size=ori.shape).astype(np.float32) * 0.5
    got = diffuse_correction(torch.from_numpy(ori).to(device), torch.from_numpy(occ).to(device),
                             torch.from_numpy(fixed).to(device), torch.from_numpy(delta).to(device), iters=5, decay=0.8)
    ref = ref_diffuse(ori, occ, fixed, delta, 5, 0.8)
    np.testing.assert_allclose(got.cpu().numpy(), ref, atol=1e-5)


def test_contain_directions_matches_reference(device):
    occ, ori, _ = _random_field(10, p=0.6)
    got = contain_directions(torch.from_numpy(ori).to(device), torch.from_numpy(occ).to(device), radius=2,
                             min_length=0.3)
    ref = ref_contain(ori, occ, 2, 0.3)
    np.testing.assert_allclose(got.cpu().numpy(), ref, atol=1e-5)


# ----------------------------------------------------------------------------- pipeline.fit
@pytest.fixture(scope="module")
def bust_maps():
    from pipeline.data.bust import bust_depth_map

    depth, bmask = bust_depth_map(256, HairGrid(1))
    return np.asarray(depth, np.float32), np.asarray(bmask, bool)


def _inputs(mask, bust_maps, theta=None, conf=None):
    depth, bmask = bust_maps
    return SimpleNamespace(mask_256=mask, bust_depth_256=depth, bust_mask_256=bmask,
                           theta_256=np.zeros((256, 256), np.float32) if theta is None else theta,
                           confidence_256=np.zeros((256, 256), np.float32) if conf is None else conf)


def _box(grid, y0, y1, x0, x1, z0, z1, direction=(0.0, -1.0, 0.0)):
    occ = torch.zeros(grid.shape, dtype=torch.uint8)
    occ[z0:z1, y0:y1, x0:x1] = 1
    ori = torch.zeros(grid.shape + (3,))
    ori[occ.bool()] = torch.tensor(direction, dtype=torch.float32)
    return occ, ori


def _pixels(y0, y1, x0, x1):
    m = np.zeros((256, 256), bool)
    m[2 * y0:2 * y1, 2 * x0:2 * x1] = True
    return m


def test_larger_mask_gains_volume_only_in_front_of_the_bust(bust_maps):
    from pipeline.fit import body_voxels, fit_fields

    g = HairGrid(1)
    occ, ori = _box(g, 10, 30, 50, 78, 20, 60)  # above and over the head's top
    mask = _pixels(6, 60, 40, 88)  # wider and reaching down over the face and neck
    res = fit_fields(occ, ori, _inputs(mask, bust_maps), g, direction=False, length=False)
    added = res.added.numpy()
    assert added.sum() > 500
    zlim = res.columns.zlim
    z, y, x = np.nonzero(added)
    assert ((z + 0.5) < zlim[y, x]).all(), "added voxels lie behind the bust"
    assert not (added & body_voxels(g, "cpu").numpy()).any()
    # every hair column of the mask now shows hair in front of the bust
    from kernels.photo_fit import visible_span

    front, _ = visible_span(res.occupancy, torch.from_numpy(zlim))
    shows = front.numpy() >= 0
    assert shows[res.columns.hair].mean() > 0.99
    # outside the mask nothing is added
    assert not added[:, ~res.columns.near_hair].any()
    # added voxels got directions from the box (down)
    assert (res.orientation.numpy()[added][:, 1] < -0.99).all()


def test_smaller_mask_carves_except_behind_the_head(bust_maps):
    from pipeline.fit import fit_fields

    g = HairGrid(1)
    occ, ori = _box(g, 10, 40, 40, 88, 5, 80)  # a block through the head
    mask = _pixels(10, 40, 55, 73)  # only a middle strip is hair
    res = fit_fields(occ, ori, _inputs(mask, bust_maps), g, direction=False, length=False)
    before, after = occ.numpy() != 0, res.occupancy.numpy() != 0
    zlim = res.columns.zlim
    z = np.arange(g.D)[:, None, None]
    visible = (z + 0.5) < zlim[None]
    outside = ~res.columns.near_hair[None]
    assert not (after & visible & outside).any(), "visible hair outside the mask survived"
    hidden = before & ~visible & outside
    assert hidden.sum() > 1000, "the constructed case has hair behind the head"
    assert after[hidden].all(), "hair behind the head was carved"
    inside = before & ~outside
    assert after[inside].all()
    assert res.counts["carved_voxels"] == int((before & ~after).sum()) > 0


def test_known_2d_mismatch_turns_to_the_photo(bust_maps):
    from pipeline.fit import fit_fields
    from pipeline.fit.report import field_measures

    g = HairGrid(1)
    d = np.array([np.cos(np.radians(-60)) * 0.9, np.sin(np.radians(-60)) * 0.9, 0.3])
    d /= np.linalg.norm(d)
    occ, ori = _box(g, 5, 25, 30, 98, 8, 30, direction=tuple(d))  # in front of the face, off the bust
    mask = _pixels(5, 25, 30, 98)
    theta = np.full((256, 256), np.radians(170.0), np.float32)  # photo: 50 degrees off (undirected)
    conf = np.full((256, 256), 0.8, np.float32)
    res = fit_fields(occ, ori, _inputs(mask, bust_maps, theta, conf), g, outline=False, length=False)
    from kernels.photo_fit import visible_span

    front, _ = visible_span(res.occupancy, torch.from_numpy(res.columns.zlim))
    f = front.numpy()
    ys, xs = np.nonzero(f >= 0)
    v = res.orientation.numpy()[f[ys, xs], ys, xs]
    m = np.array([np.cos(np.radians(170.0)), np.sin(np.radians(170.0))])
    ang = np.degrees(np.arccos(np.abs(_unit(v[:, :2]) @ m).clip(0, 1)))
    assert ang.max() < 2.0
    np.testing.assert_allclose(v[:, 2], d[2], atol=1e-5)  # depth component kept
    assert (v @ d > 0).all()  # the sign of the prediction (the photo's map is undirected)
    before = field_measures(occ, ori, res.columns)["angle_error_deg"]
    after = field_measures(res.occupancy, res.orientation, res.columns)["angle_error_deg"]
    assert before == pytest.approx(50.0, abs=0.5) and after < 2.0


def test_growth_reaches_the_end_of_a_long_hair_volume():
    """A sheet of hair behind the head from the crown down to the chest, its directions
    slanted out of the sheet: raw, the traced strands leave it within centimetres; after the
    fit's length stage they reach its end."""
    from pipeline.data.bust import voxel_sdf
    from pipeline.fit.length import fit_length
    from pipeline.groom.grow import grow_from_roots
    from pipeline.job.run import GROWTH_REACH_M, dilate_occupancy

    g = HairGrid(1)
    y0, y1, x0, x1 = 10, 110, 50, 78
    z0 = next(z for z in range(g.D) if voxel_sdf(g)[z, y0:y1, x0:x1].min() > 0.01)
    occ, ori = _box(g, y0, y1, x0, x1, z0, z0 + 5, direction=(0.0, -0.8, -0.6))  # down, out the back
    c = g.voxel_centers()
    roots = c[z0 + 2, y0 + 1, x0 + 2:x1 - 2:2]
    normals = np.tile(np.array([[0.0, -1.0, 0.0]], np.float32), (len(roots), 1))
    tips = {}
    for name, field in (("raw", ori), ("fit", fit_length(ori, occ))):
        st, _ = grow_from_roots(field, dilate_occupancy(occ, 1), g, roots, normals, grower="trace",
                                reach_m=2 * GROWTH_REACH_M, device="cpu")
        assert st.num_strands == len(roots)
        tips[name] = np.median(g.world_to_voxel(st.points[st.offsets[1:] - 1])[:, 1])
    assert tips["fit"] > y1 - 3, tips  # the sheet's end
    assert tips["raw"] < y0 + 20, tips  # without it: out of the sheet near the root


# ----------------------------------------------------------------------------- the run
@pytest.fixture(scope="module")
def example_runs():
    from pipeline.job.run import EXAMPLE_IMAGE, run

    kw = dict(grower="trace", n_strands=600, device="cpu", previews=False, seed=3, curl="none")
    return run(EXAMPLE_IMAGE, **kw), run(EXAMPLE_IMAGE, fit=False, **kw)


def test_run_reports_the_fit(example_runs):
    from pipeline.data.bust import bust_sdf_reference

    fit, _ = example_runs
    rep = fit.report["fit"]
    assert rep["enabled"] is True and "fit" in fit.report["timings_s"]
    for when in ("before", "after"):
        f = rep["field"][when]
        assert set(f["silhouette"]) == {"iou", "precision", "recall"}
        assert 0 <= f["silhouette"]["iou"] <= 1 and 0 <= f["angle_error_deg"] <= 90
    # the field's visible directions follow the photo after the fit, and its outline the mask
    assert rep["field"]["after"]["angle_error_deg"] < rep["field"]["before"]["angle_error_deg"] - 5
    assert rep["field"]["after"]["silhouette"]["iou"] >= rep["field"]["before"]["silhouette"]["iou"]
    s = rep["strands"]
    assert 0 < s["silhouette"]["iou"] <= 1 and 0 <= s["angle_error_deg"] <= 90
    assert rep["seconds"] > 0 and rep["added_voxels"] >= 0 and rep["carved_voxels"] >= 0
    # still groom-ready: rooted on the scalp, no point inside the head
    assert fit.report["asset"]["valid_roots"] >= 0.995
    assert bust_sdf_reference(fit.strands.points).min() > 0


def test_no_fit_grows_in_the_networks_fields_bit_for_bit(example_runs):
    """``fit=False`` is the chain without the fit stage: the fields IRHairNet predicts and
    the strands grown in them, identical to calling the stages by hand."""
    from kernels.grid import HairGrid
    from pipeline.job.run import grow, predict

    fit, off = example_runs
    assert off.report["fit"] == {"enabled": False} and "fit" not in off.report["timings_s"]
    g = HairGrid(1)
    occ, ori = predict(off.inputs, g, torch.device("cpu"))
    assert torch.equal(occ, off.occupancy) and torch.equal(ori, off.orientation)
    st = grow(ori, occ, g, grower="trace", n_strands=600, seed=3, device=torch.device("cpu"))
    np.testing.assert_array_equal(st.offsets, off.strands.offsets)
    np.testing.assert_array_equal(st.points, off.strands.points)
    assert not torch.equal(fit.orientation, off.orientation)


def test_cli_fit_flag():
    from pipeline.cli.app import build_parser

    p = build_parser()
    assert p.parse_args(["run"]).fit is True
    assert p.parse_args(["run", "--no-fit"]).fit is False


def test_cover_branches_strands_into_unreached_visible_hair(bust_maps):
    """A cap of hair on the head (grown from the scalp) and, 6 voxels below it, a separate
    sheet in front of the chest that no scalp strand can reach: branches from the cap's
    strands cover the sheet, rooted on the scalp, outside the head."""
    from pipeline.data.bust import bust_sdf_reference, voxel_sdf
    from pipeline.fit import photo_columns
    from pipeline.fit.cover import cover_visible
    from pipeline.fit.length import fit_length
    from pipeline.job.run import GROWTH_REACH_M, dilate_occupancy, grow
    from pipeline.metrics.asset import asset_metrics
    from pipeline.metrics.image import strand_silhouette

    g = HairGrid(1)
    sdf = voxel_sdf(g)
    yc = np.arange(g.H)[None, :, None]
    cap = (sdf > 0.002) & (sdf < 0.025) & (yc < 46)
    depth, bmask = bust_maps
    zl = photo_columns(_inputs(np.ones((256, 256), bool), bust_maps), g).zlim
    top = int(np.nonzero(cap.any((0, 2)))[0].max()) + 7
    sheet = np.zeros(g.shape, bool)
    z1 = int(np.floor(zl[top:top + 30, 52:76].min())) - 2  # a flat sheet in front of face and neck
    sheet[z1 - 3:z1, top:top + 30, 52:76] = True
    assert sheet.sum() > 1000 and not (sheet & (sdf < 0)).any()
    occ = torch.from_numpy((cap | sheet).astype(np.uint8))
    d = np.zeros(g.shape + (3,), np.float32)
    d[cap | sheet] = (0.0, -1.0, 0.0)  # hair falls; kept inside the layers as the fit does
    ori = fit_length(torch.from_numpy(d), occ)
    front = occ.numpy().astype(bool)
    mask = np.repeat(np.repeat(front.any(0), 2, 0), 2, 1)
    inputs = _inputs(mask, bust_maps)
    cols = photo_columns(inputs, g)
    st = grow(ori, occ, g, grower="trace", n_strands=2000, seed=0, device="cpu")
    sil0 = strand_silhouette(st, depth)
    sheet_px = np.repeat(np.repeat(sheet.any(0), 2, 0), 2, 1)
    assert (sil0 & sheet_px).sum() < 0.05 * sheet_px.sum(), "the constructed sheet must be unreachable"
    out, info = cover_visible(st, occ, ori, inputs, cols, g, grow_occupancy=dilate_occupancy(occ, 1),
                              reach_m=2 * GROWTH_REACH_M, device="cpu")
    assert info["branches"] > 10 and out.num_strands == st.num_strands + info["branches"]
    assert out.num_strands <= st.num_strands * 1.2 + 1
    sil1 = strand_silhouette(out, depth)
    assert (sil1 & sheet_px).sum() > 0.4 * sheet_px.sum()  # from under 5 %
    # the grown strands are kept as they were, branches start at their parents' roots
    np.testing.assert_array_equal(out.points[:st.num_points], st.points)
    roots = out.points[out.offsets[st.num_strands:-1]]
    parent_roots = st.points[st.offsets[:-1]]
    assert (np.abs(roots[:, None] - parent_roots[None]).max(-1).min(1) == 0).all()
    a = asset_metrics(out)
    assert a["valid_roots"] >= 0.995 and bust_sdf_reference(out.points).min() > 0


def test_growth_margin_stays_out_of_visible_non_hair(example_runs):
    """Growth's one-voxel margin is blocked in the columns the photo shows without hair:
    grown strands (the branches' bridges aside) keep out of those visible voxels, which the
    run without the fit enters."""
    from pipeline.fit import photo_columns
    from pipeline.fit.outline import growth_block

    fit, off = example_runs
    g = HairGrid(1)
    block = growth_block(photo_columns(fit.inputs, g), g)

    def share(st, n):
        pts = st.points[st.offsets[1]:st.offsets[n]]  # the root strand's first point aside
        i = np.clip(g.voxel_index(pts), 0, [g.W - 1, g.H - 1, g.D - 1])
        return float(block[i[:, 2], i[:, 1], i[:, 0]].mean())

    grown = fit.strands.num_strands - fit.report["fit"]["branches"]
    assert share(fit.strands, grown) < 0.002
    assert share(off.strands, off.strands.num_strands) > 5 * max(share(fit.strands, grown), 1e-4)


# ----------------------------------------------------------------------------- roots and tips
def _random_strands(seed, n=300):
    from kernels.strands import Strands

    g = HairGrid(1)
    rng = np.random.default_rng(seed)
    counts = rng.integers(2, 30, n)
    start = g.voxel_to_world(np.c_[rng.uniform(4, 124, n), rng.uniform(4, 124, n), rng.uniform(4, 92, n)])
    pts = np.concatenate([start[i] + np.cumsum(rng.normal(0, 0.01, (counts[i], 3)), 0) for i in range(n)])
    return Strands(pts.astype(np.float32), np.r_[0, np.cumsum(counts)].astype(np.int64))


def ref_on_skin(points, skin, depth, tol=0.0):
    """Per point: seen by the camera (depth) on a non-hair pixel (numpy, through the grid's
    own world -> pixel map)."""
    q = HairGrid(1).world_to_pixel(points.astype(np.float64), skin.shape[0])
    n = skin.shape[0]
    inside = (q[:, 0] >= 0) & (q[:, 0] < n) & (q[:, 1] >= 0) & (q[:, 1] < n)
    px = np.clip(np.floor(q[:, 0]).astype(int), 0, n - 1)
    py = np.clip(np.floor(q[:, 1]).astype(int), 0, n - 1)
    return inside & skin[py, px] & (q[:, 2] <= depth[py, px] + tol)


def test_tip_keep_matches_reference(device):
    from kernels.photo_trim import tip_keep

    st = _random_strands(4)
    rng = np.random.default_rng(5)
    skin = rng.random((256, 256)) < 0.4
    depth = rng.uniform(0, 96, (256, 256)).astype(np.float32)
    keep = tip_keep(torch.from_numpy(st.points).to(device), torch.from_numpy(st.offsets).to(device),
                    torch.from_numpy(skin).to(device), torch.from_numpy(depth).to(device)).cpu().numpy()
    bad = ref_on_skin(st.points, skin, depth)
    ref = []
    for a, b in zip(st.offsets[:-1], st.offsets[1:]):
        k = b - a
        while k > 1 and bad[a + k - 1]:
            k -= 1
        ref.append(k)
    np.testing.assert_array_equal(keep, ref)
    assert (keep < st.counts).sum() > 30  # the case cuts many strands
    # the same rule per point, with a tolerance (the rooting's)
    from kernels.photo_trim import on_skin

    pts = torch.from_numpy(st.points).to(device)
    for tol in (0.0, 1.0):
        got = on_skin(pts, torch.from_numpy(skin).to(device), torch.from_numpy(depth).to(device), tol=tol)
        np.testing.assert_array_equal(got.cpu().numpy(), ref_on_skin(st.points, skin, depth, tol))


def test_trim_to_mask_cuts_only_tips_on_visible_skin(bust_maps):
    from pipeline.fit.trim import MIN_POINTS, trim_to_mask

    st = _random_strands(6)
    depth, _ = bust_maps
    rng = np.random.default_rng(7)
    mask = rng.random((256, 256)) < 0.6
    out, info = trim_to_mask(st, _inputs(mask, bust_maps))
    bad = ref_on_skin(st.points, ~mask, depth)
    j = 0
    for s, (a, b) in enumerate(zip(st.offsets[:-1], st.offsets[1:])):
        k = b - a
        while k > 1 and bad[a + k - 1]:
            k -= 1
        want = st.points[a:a + k]
        if k < b - a:  # ends halfway to the first point cut
            want = np.concatenate([want, 0.5 * (st.points[a + k - 1:a + k] + st.points[a + k:a + k + 1])])
        if len(want) < MIN_POINTS:
            continue
        np.testing.assert_allclose(out.points[out.offsets[j]:out.offsets[j + 1]], want, atol=1e-6)
        j += 1
    assert j == out.num_strands == st.num_strands - info["dropped_strands"]
    assert info["trimmed_strands"] > 20 and info["trimmed_points"] >= info["trimmed_strands"]


@pytest.fixture(scope="module")
def hairline_photo():
    """A real portrait with a bare forehead under short hair (LFW test), preprocessed with
    its automatic mask, predicted and fitted."""
    from extras import shared_data

    from pipeline.job.run import fit_to_photo, predict
    from pipeline.photo.preprocess import preprocess

    path = shared_data("hairseg") / "lfw" / "test" / "lfw_Roger_King_0001.jpg"
    if not path.is_file():
        pytest.skip(f"needs the shared photo {path}")
    g = HairGrid(1)
    inputs = preprocess(str(path))
    occ, ori = predict(inputs, g, torch.device("cpu"))
    return inputs, fit_to_photo(occ, ori, inputs, g)


def test_roots_and_tips_keep_off_the_skin_the_camera_sees(hairline_photo):
    """On a real photo whose forehead shows under the hairline: leaving out the roots on
    seen skin and cutting the tips that run off the mask each raise the strands' silhouette
    precision against the mask (the rasterizer, with its own projection and depth test,
    judges), keep about the strand count, and cost almost no recall."""
    from pipeline.fit.report import strand_measures
    from pipeline.fit.trim import trim_to_mask
    from pipeline.job.run import grow

    inputs, fitted = hairline_photo
    g = HairGrid(1)
    kw = dict(grower="trace", n_strands=2000, seed=0, device="cpu", block=fitted.growth_block)
    plain = grow(fitted.orientation, fitted.occupancy, g, **kw)
    rooted = grow(fitted.orientation, fitted.occupancy, g, exclude_roots=fitted.skin_roots, **kw)
    assert rooted.num_strands >= 0.95 * plain.num_strands  # roots left out are chosen elsewhere
    skin = fitted.skin_roots
    assert skin(plain.points[plain.offsets[:-1]]).mean() > 0.05  # the reference scalp runs under the hairline
    assert not skin(rooted.points[rooted.offsets[:-1]]).any()
    trimmed, info = trim_to_mask(rooted, inputs)
    assert info["trimmed_strands"] > 0 and info["dropped_strands"] < 0.3 * rooted.num_strands
    m = [strand_measures(st, inputs, g)["silhouette"] for st in (plain, rooted, trimmed)]
    # the job grows the dropped strands again from new roots: about the count asked for
    from pipeline.job.run import cover_photo

    refilled = cover_photo(rooted, fitted, inputs, g, "cpu", 0, cover=False, grower="trace")
    assert fitted.counts["regrown_strands"] > 0.6 * info["dropped_strands"]
    assert refilled.num_strands >= 0.9 * rooted.num_strands > trimmed.num_strands
    assert not skin(refilled.points[refilled.offsets[:-1]]).any()
    assert m[1]["precision"] > m[0]["precision"] + 0.03, m
    assert m[2]["precision"] > m[1]["precision"] + 0.03, m
    assert m[2]["recall"] > m[0]["recall"] - 0.03, m
