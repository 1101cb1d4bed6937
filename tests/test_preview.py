"""Preview pictures: the photo overlay hides strand parts behind the bust."""
from types import SimpleNamespace

import numpy as np

from kernels.grid import HairGrid
from kernels.strands import Strands
from pipeline.data.bust import bust_depth_map, bust_sdf_reference
from pipeline.job.preview import overlay_on_photo, visible_points

GRID = HairGrid.default()


def _ray_hidden(points, step=0.5e-3, reach=0.4):
    """Reference: a point is hidden when the ray toward the camera (+z world) enters the bust."""
    t = np.arange(step, reach, step)
    ray = points[:, None, :] + t[None, :, None] * np.array([0.0, 0.0, 1.0])
    return (bust_sdf_reference(ray.reshape(-1, 3)).reshape(len(points), -1) < 0).any(axis=1)


def test_visible_points_match_ray_casts():
    depth, _ = bust_depth_map(256)
    rng = np.random.default_rng(0)
    lo, hi = GRID.origin, GRID.origin + GRID.extent
    p = lo + rng.random((3000, 3)) * (hi - lo)
    # keep points outside the bust and clear of the 1-voxel tolerance band and of silhouette pixels
    d = bust_sdf_reference(p)
    p = p[d > 2 * GRID.voxel_size]
    hidden = _ray_hidden(p)
    vis = visible_points(p, depth, GRID)
    q = GRID.world_to_pixel(p, 256)
    ix, iy = np.floor(q[:, 0]).astype(int), np.floor(q[:, 1]).astype(int)
    pad = np.pad(depth, 1, mode="edge")
    nb = np.stack([pad[iy + 1 + dy, ix + 1 + dx] for dy in (-1, 0, 1) for dx in (-1, 0, 1)])
    clear = (nb.max(0) - nb.min(0)) < 1.0  # the bust depth is smooth around the pixel
    assert clear.sum() > 1500 and hidden[clear].sum() > 100 and (~hidden[clear]).sum() > 100
    np.testing.assert_array_equal(vis[clear], ~hidden[clear])


def test_overlay_draws_only_the_visible_part():
    depth, mask = bust_depth_map(256)
    photo = np.zeros((256, 256, 3), np.uint8)
    inputs = SimpleNamespace(photo=photo, bust_depth_256=depth, to_photo=lambda q: np.asarray(q))
    # a vertical strand across the face, first in front of it, then behind the head
    iy, ix = np.nonzero(mask & (depth < GRID.D / 2))
    c = (ix[len(ix) // 2], iy[len(iy) // 2])
    front_z = depth[c[1], c[0]] - 4.0
    back_z = depth[c[1], c[0]] + 30.0
    ys = np.linspace(c[1] - 10, c[1] + 10, 21)

    def strand(z):
        q = np.stack([np.full_like(ys, c[0] + 0.5), ys, np.full_like(ys, z)], axis=1)
        return Strands.from_lengths(GRID.pixel_to_world(q, 256).astype(np.float32), np.array([len(ys)]))

    front = overlay_on_photo(strand(front_z), inputs)
    back = overlay_on_photo(strand(back_z), inputs)
    assert (front.sum(axis=2) > 0).sum() >= 15  # drawn
    assert (back.sum(axis=2) > 0).sum() == 0  # hidden behind the head: nothing drawn
    assert not inputs.photo.any()  # the input photo is left untouched
