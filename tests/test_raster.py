"""kernels.raster: mesh ray casts vs a numpy ray-triangle reference; strand z-buffer,
directed 2-D tangents and shading vs hand-computed values."""
import numpy as np
import pytest
import torch
import trimesh
import warp as wp

from kernels.grid import HairGrid
from kernels.raster import rasterize_strands, render_mesh_depth, shade_mesh

G = HairGrid.default()


def _numpy_ray_depth(vertices, faces, grid, size):
    """Moller-Trumbore, rays toward -z through every pixel centre -> (depth vz, mask)."""
    xy = grid.pixel_centers_world(size).reshape(-1, 2)
    tri = vertices[faces]
    v0, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    d = np.array([0.0, 0.0, -1.0])
    h = np.cross(d, e2)
    a = (e1 * h).sum(-1)
    best = np.full(len(xy), np.inf)
    o = np.concatenate([xy, np.full((len(xy), 1), 5.0)], 1)
    for i in range(0, len(o), 2048):
        s = o[i:i + 2048, None] - v0[None]
        with np.errstate(divide="ignore", invalid="ignore"):
            f = 1.0 / a
            u = f * (s * h).sum(-1)
            q = np.cross(s, e1)
            v = f * (q * d).sum(-1)
            t = f * (q * e2).sum(-1)
            ok = (np.abs(a) > 1e-12) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
        best[i:i + 2048] = np.where(ok, t, np.inf).min(1)
    hit = np.isfinite(best)
    z = 5.0 - best
    vz = grid.world_to_voxel(np.stack([np.zeros_like(z), np.full_like(z, 1.5), z], 1))[:, 2]
    mask = hit & (vz < grid.D)
    return np.where(mask, vz, grid.D).reshape(size, size), mask.reshape(size, size)


@pytest.fixture(scope="module")
def known_mesh():
    a = trimesh.creation.icosphere(subdivisions=2, radius=0.09)
    a.apply_translation([-0.05, 1.62, 0.02])
    b = trimesh.creation.box(extents=[0.3, 0.12, 0.05])
    b.apply_translation([0.05, 1.42, -0.1])
    m = trimesh.util.concatenate([a, b])
    return np.asarray(m.vertices), np.asarray(m.faces)


def test_mesh_depth_matches_numpy_ray_casts(known_mesh, device):
    v, f = known_mesh
    dev = "cpu" if device == "cpu" else "cuda:0"
    mesh = wp.Mesh(points=wp.array(v.astype(np.float32), dtype=wp.vec3, device=dev),
                   indices=wp.array(f.astype(np.int32).reshape(-1), dtype=wp.int32, device=dev))
    depth, mask, normal = render_mesh_depth(mesh, G, 128)
    ref_d, ref_m = _numpy_ray_depth(v, f, G, 128)
    depth, mask, normal = depth.cpu().numpy(), mask.cpu().numpy(), normal.cpu().numpy()
    assert ref_m.sum() > 1000
    assert (mask != ref_m).sum() <= 4  # edge rays may round either way
    both = mask & ref_m
    np.testing.assert_allclose(depth[both], ref_d[both], atol=2e-3)
    assert np.all(depth[~mask] == G.D)
    np.testing.assert_allclose(np.linalg.norm(normal[mask], axis=1), 1.0, atol=1e-4)
    assert np.all(normal[mask][:, 2] >= 0)
    # the box's front face (z = -0.075) is flat: normal +z, depth from the grid transform
    px = G.world_to_pixel(np.array([0.1, 1.42, -0.075]), 128).astype(int)
    np.testing.assert_allclose(normal[px[1], px[0]], [0, 0, 1], atol=1e-5)
    np.testing.assert_allclose(depth[px[1], px[0]], G.world_to_voxel(np.array([0, 0, -0.075]))[2], atol=1e-3)
    shade = shade_mesh(torch.from_numpy(normal), torch.from_numpy(mask), light_dir=(0, 0, 1), ambient=0.2).numpy()
    np.testing.assert_allclose(shade[mask], 0.2 + 0.8 * normal[mask][:, 2], atol=1e-5)
    assert np.all(shade[~mask] == 0)


def _strands(lines):
    pts = np.concatenate(lines).astype(np.float32)
    off = np.concatenate([[0], np.cumsum([len(l) for l in lines])])
    return pts, off


def _line(a, b, n=12):
    t = np.linspace(0, 1, n)[:, None]
    return np.asarray(a) + t * (np.asarray(b) - np.asarray(a))


@pytest.fixture(scope="module")
def hand_made():
    """Non-overlapping straight strands with known directions (world metres)."""
    lines = [
        _line([-0.20, 1.85, 0.00], [-0.20, 1.60, 0.05]),  # straight down, toward camera
        _line([-0.10, 1.30, 0.00], [0.10, 1.45, -0.05]),  # up-right
        _line([0.25, 1.80, 0.10], [0.05, 1.75, 0.10]),  # left, slightly down
        _line([0.20, 1.30, -0.1], [0.30, 1.60, 0.0], n=40),  # steep up-right
    ]
    return lines


def test_dir2d_matches_projected_tangents(hand_made, device):
    pts, off = _strands(hand_made)
    R = rasterize_strands(torch.from_numpy(pts).to(device), torch.from_numpy(off).to(device), G, 256)
    sid, d2, mask = R.strand_id.cpu().numpy(), R.dir2d.cpu().numpy(), R.mask.cpu().numpy()
    assert R.mask.device.type == torch.device(device).type
    np.testing.assert_array_equal(mask, sid >= 0)
    for i, l in enumerate(hand_made):
        t = (l[-1] - l[0])[:2]
        t = t / np.linalg.norm(t)
        sel = sid == i
        assert sel.sum() > 20
        np.testing.assert_allclose(d2[sel], np.broadcast_to(t, d2[sel].shape), atol=1e-5)
        # every vertex's pixel is covered by its strand
        px = np.floor(G.world_to_pixel(l, 256)[:, :2]).astype(int)
        assert np.all(sid[px[:, 1], px[:, 0]] == i)
        # covered pixels lie on the projected line; depth is the line's vz there
        yy, xx = np.nonzero(sel)
        c = np.stack([xx + 0.5, yy + 0.5], 1)
        a, b = G.world_to_pixel(l[0], 256), G.world_to_pixel(l[-1], 256)
        ab = b[:2] - a[:2]
        s = np.clip(((c - a[:2]) @ ab) / (ab @ ab), 0, 1)
        dist = np.linalg.norm(a[:2] + s[:, None] * ab - c, axis=1)
        assert dist.max() < 0.5 * np.sqrt(2) + 0.26
        vz = a[2] + s * (b[2] - a[2])
        slope = abs(b[2] - a[2]) / np.linalg.norm(ab)
        np.testing.assert_allclose(R.depth.cpu().numpy()[sel], vz, atol=slope * 1.0 + 1e-4)
    assert np.all(d2[~mask] == 0) and np.all(R.depth.cpu().numpy()[~mask] == G.D)


def test_front_most_strand_wins_and_ties(device):
    front = _line([-0.1, 1.6, 0.05], [0.1, 1.6, 0.05])  # horizontal, nearer the camera
    back = _line([0.0, 1.7, -0.05], [0.0, 1.5, -0.05])  # vertical, behind
    dup = back.copy()
    pts, off = _strands([back, front, dup])
    R = rasterize_strands(pts, off, G, 256, device=device)
    sid = R.strand_id.cpu().numpy()
    cx, cy = np.floor(G.world_to_pixel(np.array([0.0, 1.6, 0.0]), 256)[:2]).astype(int)
    assert sid[cy, cx] == 1
    np.testing.assert_allclose(R.depth.cpu().numpy()[cy, cx], G.world_to_voxel(np.array([0, 0, 0.05]))[2], atol=1e-4)
    # identical strands 0 and 2: the lower id wins everywhere
    assert (sid == 0).sum() > 50 and (sid == 2).sum() == 0
    d2 = R.dir2d.cpu().numpy()
    np.testing.assert_allclose(d2[cy, cx], [1, 0], atol=1e-6)
    np.testing.assert_allclose(d2[cy - 10, cx], [0, -1], atol=1e-6)


def test_occluder_hides_hair_behind(device):
    a = _line([-0.1, 1.6, 0.05], [0.1, 1.6, 0.05])  # in front of the occluder
    b = _line([-0.1, 1.5, -0.05], [0.1, 1.5, -0.05])  # behind it
    occ = np.full((256, 256), float(G.D), np.float32)
    occ[:, 100:160] = G.world_to_voxel(np.array([0, 0, 0.0]))[2]
    R0 = rasterize_strands(*_strands([a, b]), G, 256, device=device)
    R = rasterize_strands(*_strands([a, b]), G, 256, occluder_depth=occ, device=device)
    sid0, sid = R0.strand_id.cpu().numpy(), R.strand_id.cpu().numpy()
    np.testing.assert_array_equal(sid[sid0 == 0], 0)
    hidden = (sid0 == 1) & (np.arange(256)[None, :] >= 100) & (np.arange(256)[None, :] < 160)
    assert hidden.sum() > 50 and np.all(sid[hidden] == -1)
    assert np.all(R.depth.cpu().numpy()[hidden] == G.D) and not R.mask.cpu().numpy()[hidden].any()
    keep = (sid0 == 1) & ~hidden
    np.testing.assert_array_equal(sid[keep], 1)


def test_luminance_kajiya_kay_and_ao(device):
    light = np.array([0.3, 0.5, 1.0])
    L = light / np.linalg.norm(light)
    Hh = (L + [0, 0, 1]) / np.linalg.norm(L + [0, 0, 1])
    s0 = _line([-0.2, 1.8, 0.0], [-0.05, 1.6, 0.1])
    T = (s0[-1] - s0[0]) / np.linalg.norm(s0[-1] - s0[0])
    kw = dict(light_dir=light, ambient=0.2, k_diffuse=0.5, k_specular=0.3, shininess=8.0)
    R = rasterize_strands(*_strands([s0]), G, 256, albedo_var=0.0, ao_strength=0.0, device=device, **kw)
    tl, th = T @ L, T @ Hh
    expect = 0.2 + 0.5 * np.sqrt(1 - tl ** 2) + 0.3 * np.sqrt(1 - th ** 2) ** 8
    lum, m = R.luminance.cpu().numpy(), R.mask.cpu().numpy()
    np.testing.assert_allclose(lum[m], min(expect, 1.0), atol=1e-5)
    assert np.all(lum[~m] == 0)
    # AO: a strand 6 voxels behind a neighbour 1 px away is darkened by ao_strength
    front = _line([0.0, 1.8, 0.0], [0.0, 1.6, 0.0])
    behind = _line([0.003, 1.8, -6 * G.voxel_size], [0.003, 1.6, -6 * G.voxel_size])
    R = rasterize_strands(*_strands([front, behind]), G, 256, albedo_var=0.0, ao_strength=0.5,
                          ao_depth=3.0, ao_radius_vox=2.0, device=device, **kw)
    lum, sid = R.luminance.cpu().numpy(), R.strand_id.cpu().numpy()
    a, b = lum[sid == 0], lum[sid == 1]
    assert len(a) and len(b)
    np.testing.assert_allclose(b, 0.5 * a.mean(), atol=1e-5)
    # albedo variation: values in [1 - var, 1] x shading, deterministic per seed
    many = [_line([x, 1.8, 0.0], [x, 1.6, 0.0]) for x in np.linspace(-0.3, 0.3, 40)]
    R1 = rasterize_strands(*_strands(many), G, 256, albedo_var=0.3, ao_strength=0.0, seed=3, device=device)
    R2 = rasterize_strands(*_strands(many), G, 256, albedo_var=0.3, ao_strength=0.0, seed=3, device=device)
    assert torch.equal(R1.luminance, R2.luminance)
    per = [R1.luminance[R1.strand_id == i].mean().item() for i in range(40)]
    assert np.std(per) > 0.01 and 0 <= min(per) and max(per) <= 1


def test_bad_input():
    pts, off = _strands([_line([0, 1.6, 0], [0, 1.5, 0])])
    with pytest.raises(ValueError, match="offsets"):
        rasterize_strands(pts, off[:-1], G, 256)
    with pytest.raises(ValueError, match="points"):
        rasterize_strands(pts[:, :2], off, G, 256)
    with pytest.raises(ValueError, match="NaN"):
        rasterize_strands(np.full_like(pts, np.nan), off, G, 256)
    with pytest.raises(ValueError, match="commensurate"):
        rasterize_strands(pts, off, G, 300)
    with pytest.raises(ValueError, match="width_px"):
        rasterize_strands(pts, off, G, 256, width_px=0)
    empty = rasterize_strands(np.zeros((0, 3), np.float32), np.zeros(1, np.int64), G, 256)
    assert not empty.mask.any() and (empty.strand_id == -1).all()


@pytest.mark.parametrize("width_px", [1.0, 2.5])
def test_row_bands_match_one_launch(monkeypatch, width_px):
    """The CPU splat passes run as row bands on threads; every output equals the single
    launch's bit for bit (a procedural long style, with an occluder)."""
    import kernels.raster as raster
    from pipeline.data.bust import bust_depth_map
    from pipeline.data.synth import generate

    s = generate("long_wavy", seed=3, n_strands=1500, points_per_strand=40)
    occluder = bust_depth_map(256, G)[0]
    out = {}
    for bands in (1, 4):
        monkeypatch.setattr(raster, "CPU_BANDS", bands)
        monkeypatch.setattr(raster.os, "cpu_count", lambda: 4)
        assert len(raster._row_bands(256, "cpu")) == bands
        out[bands] = rasterize_strands(s.points, s.offsets, G, 256, width_px=width_px, occluder_depth=occluder)
    assert out[1].mask.sum() > 5000
    for name in out[1]._fields:
        assert torch.equal(getattr(out[1], name), getattr(out[4], name)), name
