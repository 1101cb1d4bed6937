"""GrowingNet: shapes, the overlap blend against a numpy reference, growth on analytic
fields (straight lines, circles), smoothness at patch borders, determinism, bad input."""
import numpy as np
import pytest
import torch

from kernels.grid import HairGrid
from kernels.strands import Strands
from nets.growingnet import GrowingNet, PatchEncoder, StepDecoder

GRID = HairGrid.default()
D, H, W = GRID.shape
DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])

# ---------------------------------------------------------------- analytic fields (voxel frame)
LINE_DIR = np.array([1.0, 0.45, 0.3]) / np.linalg.norm([1.0, 0.45, 0.3])  # voxel-frame direction
BOX_LO, BOX_HI = np.array([8.0, 16.0, 16.0]), np.array([56.0, 56.0, 48.0])  # (x, y, z) voxels
CIRC_C = np.array([92.0, 64.0])  # circle centre (vx, vy); axis along vz
R_IN, R_OUT, CZ_LO, CZ_HI = 6.0, 22.0, 24.0, 48.0


def voxel_centres():
    iz, iy, ix = np.meshgrid(np.arange(D), np.arange(H), np.arange(W), indexing="ij")
    return np.stack([ix, iy, iz], -1) + 0.5  # (D, H, W, 3) (vx, vy, vz)


def uniform_field():
    v = voxel_centres()
    occ = np.all((v >= BOX_LO) & (v < BOX_HI), axis=-1)
    ori = np.where(occ[..., None], GRID.direction_voxel_to_world(LINE_DIR)[None, None, None], 0.0)
    return ori.astype(np.float32), occ.astype(np.uint8)


def rot_field():
    v = voxel_centres()
    dx, dy = v[..., 0] - CIRC_C[0], v[..., 1] - CIRC_C[1]
    r = np.hypot(dx, dy)
    occ = (r >= R_IN) & (r < R_OUT) & (v[..., 2] >= CZ_LO) & (v[..., 2] < CZ_HI)
    t = np.stack([-dy, dx, np.zeros_like(dx)], -1) / np.maximum(r, 1e-9)[..., None]
    ori = np.where(occ[..., None], GRID.direction_voxel_to_world(t), 0.0)
    return ori.astype(np.float32), occ.astype(np.uint8)


def line_strands(rng, n=150):
    """Straight strands through the box along LINE_DIR (clipped to the box)."""
    out = []
    for _ in range(n):
        p = rng.uniform(BOX_LO + 1, BOX_HI - 1)
        ts = np.arange(-80, 80, 0.25)
        q = p[None] + ts[:, None] * LINE_DIR[None]
        q = q[np.all((q >= BOX_LO + 0.05) & (q <= BOX_HI - 0.05), axis=1)]
        if len(q) > 4:
            out.append(GRID.voxel_to_world(q))
    return Strands.from_list(out)


def circle_strands(rng, n=150):
    """Counter-clockwise (voxel frame) circular arcs inside the annulus."""
    out = []
    for _ in range(n):
        r = rng.uniform(R_IN + 0.7, R_OUT - 0.7)
        z = rng.uniform(CZ_LO + 0.5, CZ_HI - 0.5)
        a0 = rng.uniform(0, 2 * np.pi)
        a = a0 + np.arange(0, 1.5 * np.pi, 0.25 / r)
        q = np.stack([CIRC_C[0] + r * np.cos(a), CIRC_C[1] + r * np.sin(a), np.full_like(a, z)], -1)
        out.append(GRID.voxel_to_world(q))
    return Strands.from_list(out)


def analytic_items(seed=0):
    rng = np.random.default_rng(seed)
    uo, uc = uniform_field()
    ro, rc = rot_field()
    return [(line_strands(rng), uo, uc), (circle_strands(rng), ro, rc)]


def grow_seeds(rng, n_line=40, n_circ=40):
    p = rng.uniform(BOX_LO + 6, BOX_HI - 6, size=(n_line, 3))
    r = rng.uniform(R_IN + 3, R_OUT - 3, n_circ)
    a = rng.uniform(0, 2 * np.pi, n_circ)
    z = rng.uniform(CZ_LO + 3, CZ_HI - 3, n_circ)
    c = np.stack([CIRC_C[0] + r * np.cos(a), CIRC_C[1] + r * np.sin(a), z], -1)
    return GRID.voxel_to_world(p), GRID.voxel_to_world(c)


# ---------------------------------------------------------------- numpy reference helpers
def _lrelu(x):
    return np.where(x > 0, x, 0.01 * x)


def np_decoder(dec: StepDecoder, z, u):
    """numpy MLP (131, 128, 64, 32, 3) with LeakyReLU(0.01) between layers."""
    h = np.concatenate([z, u], -1).astype(np.float64)
    layers = [(l.weight.detach().cpu().double().numpy(), l.bias.detach().cpu().double().numpy())
              for l in dec.layers]
    for k, (Wt, b) in enumerate(layers):
        h = h @ Wt.T + b
        if k < len(layers) - 1:
            h = _lrelu(h)
    return h


def np_patch(field_dhw3, centre, d):
    """The d^3 patch (3, d, d, d) centred at voxel coordinate ``centre`` (x, y, z), zero
    outside the field."""
    lo = (np.asarray(centre) - d / 2).astype(int)  # (x, y, z)
    D, H, W = field_dhw3.shape[:3]
    out = np.zeros((3, d, d, d), np.float32)
    for kz in range(d):
        for ky in range(d):
            for kx in range(d):
                x, y, z = lo[0] + kx, lo[1] + ky, lo[2] + kz
                if 0 <= x < W and 0 <= y < H and 0 <= z < D:
                    out[:, kz, ky, kx] = field_dhw3[z, y, x]
    return out


def np_next_point(model, field, x, backward=False):
    """Reference next point: trilinear blend over the 8 surrounding patch centres (or the
    single containing tile), each patch encoded from its own cut-out."""
    d = model.local_size
    dec = model.G_inv if backward else model.G
    if model.overlap:
        s = d // 2
        i0 = np.clip(np.floor(x / s).astype(int), 0, np.array(field.shape[2::-1]) // s - 1)
        t = x / s - i0
        cs, ws = [], []
        for cz in (0, 1):
            for cy in (0, 1):
                for cx in (0, 1):
                    off = np.array([cx, cy, cz])
                    cs.append((i0 + off) * s)
                    ws.append(np.prod(np.where(off == 1, t, 1 - t)))
    else:
        cs = [np.floor(x / d) * d + d / 2]
        ws = [1.0]
    patches = torch.from_numpy(np.stack([np_patch(field, c, d) for c in cs]))
    z = model.encoder(patches.to(next(model.parameters()).device)).detach().cpu().numpy()
    out = np.zeros(3)
    for j, (c, w) in enumerate(zip(cs, ws)):
        u = (2.0 / d) * (x - c)
        o = np_decoder(dec, z[j], u)
        out += w * (c + (d / 2) * (u + o))  # blend decoded positions
    return out


# ---------------------------------------------------------------- shapes and equivalences
@pytest.mark.parametrize("d", [4, 8, 16, 32])
def test_encoder_decoder_shapes(d):
    torch.manual_seed(0)
    enc = PatchEncoder(d)
    z = enc(torch.randn(5, 3, d, d, d))
    assert z.shape == (5, 128)
    dec = StepDecoder()
    assert dec(z, torch.randn(5, 3)).shape == (5, 3)
    assert [l.in_features for l in dec.layers] == [131, 128, 64, 32]
    assert [c.out_channels for c in enc.convs] == [16, 32, 64, 128]
    for ov in (True, False):
        m = GrowingNet(d, ov)
        lat = m.lattice_shape(GRID.shape)
        expect = tuple(n // (d // 2) + 1 for n in GRID.shape) if ov else tuple(n // d for n in GRID.shape)
        assert lat == expect


@pytest.fixture(scope="module")
def rand_field():
    rng = np.random.default_rng(3)
    f = rng.normal(size=(32, 40, 48, 3)).astype(np.float32)  # a small (D, H, W) field
    f /= np.linalg.norm(f, axis=-1, keepdims=True)
    occ = np.zeros(f.shape[:3], np.uint8)
    occ[4:28, 4:36, 4:44] = 1
    return f * occ[..., None], occ


@pytest.mark.parametrize("d,overlap", [(4, True), (8, True), (8, False)])
def test_encode_field_equals_per_patch(rand_field, device, d, overlap):
    torch.manual_seed(1)
    m = GrowingNet(d, overlap).to(device)
    f = torch.from_numpy(rand_field[0]).to(device)
    # cuDNN's default TF32 convolutions round to 10 mantissa bits (seen 2.8e-5 on an H200)
    with torch.no_grad(), torch.backends.cudnn.flags(enabled=True, allow_tf32=False):
        lat_z, lat = m.encode_field(f, max_voxels=60_000)  # forces several slabs
        assert lat_z.shape == (int(np.prod(lat)), 128)
        idx = torch.tensor([0, 17, lat_z.shape[0] // 2, lat_z.shape[0] - 1], device=device)
        ref = m.encoder(m.extract_patches(m.prepare_field(f), lat, idx))
    torch.testing.assert_close(lat_z[idx], ref, atol=2e-5, rtol=1e-4)


@pytest.mark.parametrize("overlap", [True, False])
def test_blend_matches_numpy_reference(rand_field, device, overlap):
    torch.manual_seed(2)
    m = GrowingNet(8, overlap).to(device)
    f = rand_field[0]
    rng = np.random.default_rng(5)
    x = rng.uniform([0, 0, 0], [48, 40, 32], size=(6, 3))
    x[0] = [24.0, 16.0, 8.0]  # exactly on patch centres / borders
    for backward in (False, True):
        got = m.step_points(torch.from_numpy(f).to(device), torch.from_numpy(x).float(), backward)
        ref = np.stack([np_next_point(m, f, xi, backward) for xi in x])
        np.testing.assert_allclose(got.cpu().numpy(), ref, atol=1e-4)
    # the training forward (field crop, unfolded first layer) gives the same displacement
    lat = m.lattice_shape(f.shape[:3])
    xt = torch.from_numpy(x).float().to(device)
    idx3, w, u = m.corners3(xt, lat)
    crop, local, _ = m.crop_for(m.prepare_field(torch.from_numpy(f).to(device)), idx3)
    with torch.no_grad():
        dn, dp = m(crop, local, w, u)
    ref_n = np.stack([np_next_point(m, f, xi) for xi in x]) - x
    np.testing.assert_allclose(dn.cpu().numpy(), ref_n, atol=1e-4)


def test_blend_weights_are_trilinear():
    m = GrowingNet(8, True)
    lat = m.lattice_shape(GRID.shape)
    x = torch.tensor([[5.0, 6.0, 7.0], [0.2, 127.9, 95.5]])
    idx3, w, u = m.corners3(x, lat)
    np.testing.assert_allclose(w.sum(1).numpy(), 1.0, atol=1e-6)
    centres = idx3.float() * 4
    np.testing.assert_allclose((w[..., None] * centres).sum(1).numpy(), x.numpy(), atol=1e-5)
    assert float(u.abs().max()) <= 1.0 + 1e-6


# ---------------------------------------------------------------- growth
def test_grow_assembles_both_branches_root_first():
    torch.manual_seed(4)
    m = GrowingNet(8, True)
    uo, uc = uniform_field()
    seeds_v = np.array([[30.0, 30.0, 30.0], [20.5, 40.2, 25.0], [54.0, 30.0, 30.0]])
    got = m.grow(uo, uc, GRID.voxel_to_world(seeds_v), GRID, steps=4, prune=False, min_points=1)
    assert got.num_strands == 3
    of = torch.from_numpy(uo)
    for k, sv in enumerate(seeds_v):
        branches = []
        for backward in (False, True):
            pts, x = [], torch.tensor(sv[None], dtype=torch.float32)
            for _ in range(4):
                x = m.step_points(of, x, backward)
                i = np.floor(x[0].numpy()).astype(int)
                inside = (i >= 0).all() and (i < [W, H, D]).all() and uc[i[2], i[1], i[0]]
                if not inside:
                    break
                pts.append(x[0].numpy().astype(np.float64))
            branches.append(pts)
        ref_v = np.array(branches[1][::-1] + [sv] + branches[0]).reshape(-1, 3)
        np.testing.assert_allclose(GRID.world_to_voxel(got[k].astype(np.float64)), ref_v, atol=2e-3)


def test_grow_bad_input():
    m = GrowingNet(8, True)
    uo, uc = uniform_field()
    s = GRID.voxel_to_world(np.array([[30.0, 30.0, 30.0]]))
    with pytest.raises(ValueError, match="orientation"):
        m.grow(uo[:, :, :64], uc, s, GRID)
    with pytest.raises(ValueError, match="occupancy"):
        m.grow(uo, uc[None], s, GRID)
    with pytest.raises(ValueError, match="seeds"):
        m.grow(uo, uc, np.array([[np.nan, 0.0, 0.0]]), GRID)
    with pytest.raises(ValueError, match="seeds"):
        m.grow(uo, uc, np.zeros((4, 2)), GRID)
    with pytest.raises(ValueError, match="steps"):
        m.grow(uo, uc, s, GRID, steps=-1)
    with pytest.raises(ValueError, match="step_size"):
        m.grow(uo, uc, s, GRID, step_size=0.0)
    with pytest.raises(ValueError, match="buffer"):
        m.grow(uo, uc, np.zeros((10**6, 3)), GRID, steps=10**4)
    with pytest.raises(ValueError, match="local_size"):
        GrowingNet(5)
    assert m.grow(uo, uc, np.zeros((0, 3)), GRID).num_strands == 0


TRAIN = dict(local_size=8, steps=150, batch_points=512, lr=3e-3, lr_decay_every=50,
             log_every=50, ckpt_every=10**6, progress=False, seed=0)
GROW_STEPS = 15
LINE_TOL, CIRCLE_TOL = 0.75, 3.0  # voxels: max distance to the analytic curve


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    from nets.train_growingnet import train_growingnet

    items = analytic_items()
    return {ov: train_growingnet(items, tmp_path_factory.mktemp(f"g{int(ov)}"), overlap=ov, **TRAIN)
            for ov in (True, False)}


@pytest.fixture(scope="module")
def grown(trained):
    rng = np.random.default_rng(1)
    sl, sc = grow_seeds(rng)
    uo, uc = uniform_field()
    ro, rc = rot_field()
    out = {}
    for ov, m in trained.items():
        out[ov] = (m.grow(uo, uc, sl, GRID, steps=GROW_STEPS, prune=False, min_points=1),
                   m.grow(ro, rc, sc, GRID, steps=GROW_STEPS, prune=False, min_points=1))
    return sl, sc, out


def test_trained_strands_follow_analytic_curves(grown):
    sl, sc, out = grown
    lines, circles = out[True]
    assert lines.num_strands == len(sl) and circles.num_strands == len(sc)
    assert np.median(lines.counts) > GROW_STEPS and np.median(circles.counts) > GROW_STEPS
    for s, seed in zip(lines, GRID.world_to_voxel(sl)):
        q = GRID.world_to_voxel(s.astype(np.float64)) - seed
        perp = q - (q @ LINE_DIR)[:, None] * LINE_DIR
        assert np.linalg.norm(perp, axis=1).max() < LINE_TOL
        # root first = backward branch first: points advance along +LINE_DIR
        assert np.all(np.diff(q @ LINE_DIR) > 0.5)
    for s, seed in zip(circles, GRID.world_to_voxel(sc)):
        v = GRID.world_to_voxel(s.astype(np.float64))
        r = np.hypot(v[:, 0] - CIRC_C[0], v[:, 1] - CIRC_C[1])
        r0 = np.hypot(seed[0] - CIRC_C[0], seed[1] - CIRC_C[1])
        dev = np.hypot(r - r0, v[:, 2] - seed[2])
        assert dev.max() < CIRCLE_TOL


def border_inside_ratio(strands, d=8):
    """Mean turning angle where a segment crosses a d-voxel tile border / elsewhere."""
    b, i = [], []
    for s in strands:
        v = GRID.world_to_voxel(s.astype(np.float64))
        if len(v) < 3:
            continue
        seg = np.diff(v, axis=0)
        seg /= np.linalg.norm(seg, axis=1, keepdims=True)
        ang = np.arccos(np.clip((seg[1:] * seg[:-1]).sum(1), -1, 1))
        tile = np.floor(v / d)
        cross = np.any(tile[1:] != tile[:-1], axis=1)  # segment k crosses a border
        at = cross[1:] | cross[:-1]
        b.extend(ang[at])
        i.extend(ang[~at])
    return np.mean(b) / np.mean(i)


def test_overlap_smoother_at_patch_borders(grown):
    _, _, out = grown
    r_ov = border_inside_ratio(out[True][1])
    r_no = border_inside_ratio(out[False][1])
    assert r_ov < r_no, (r_ov, r_no)


def test_grow_deterministic(trained):
    m = trained[True]
    ro, rc = rot_field()
    _, sc = grow_seeds(np.random.default_rng(9), 0, 20)
    a = m.grow(ro, rc, sc, GRID, steps=10)
    b = m.grow(torch.from_numpy(ro), torch.from_numpy(rc), torch.from_numpy(sc), GRID, steps=10)
    assert a.equals(b)
