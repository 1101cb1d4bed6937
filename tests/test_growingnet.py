"""GrowingNet: shapes, the overlap blend against a numpy reference, growth on analytic
fields (straight lines, circles), smoothness at patch borders, determinism, bad input."""
import numpy as np
import pytest
import torch

from kernels.grid import HairGrid
from kernels.strands import Strands
from nets.growingnet import GrowingNet, PatchEncoder, StepDecoder, export_weights, load_growingnet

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
