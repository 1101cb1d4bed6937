"""Where IRHairNet's orientation error comes from, per held-out sample.

    python scripts/orientation_breakdown.py --data HELD [--weights weights/irhairnet.pt] [--json FILE]
        [--flip-average]

Over the ground-truth hair voxels of each sample (predicted as ``pipeline.job.run`` does:
Gabor input, mask + bust columns, the fine module when the weights are in the fine stage,
averaged with the mirrored inputs' prediction with ``--flip-average``), prints the
orientation L2 (the model-card metric), the
sign-agnostic L2 ``min(|o - o^|, |o + o^|)``, the fraction of voxels whose predicted
direction points backwards (cosine < 0), and the L2 split into voxels near the visible
surface (within ``tau`` = 5 voxels behind the hair depth map, the loss's visibility band)
and hidden ones. A voxel column's depth is the front-most of its 2x2 pixels of
``depth_256``.

It also measures how noisy the ground truth itself is: the sample's strands split into
two halves (even and odd strands), each voxelized on its own; ``gt_half_split_l2`` is the
orientation L2 between the two halves' fields on the voxels both occupy. If the halves
had independent noise of equal size, the 10k-strand GT would be off its noise-free
field by about half that number: a floor no predictor can go below on average.

``gt_smoothed_l2_s1`` / ``_s2`` measure how much of the ground truth is voxel-scale
detail: the orientation L2 between the ground truth and its own Gaussian blur (sigma 1 or
2 voxels, occupancy-masked, renormalised) on the hair voxels. A predictor that recovers
the field only up to that blur scores about this much even with everything else right.
A yardstick, not a floor: where hair is a thin shell a blur mixes in directions from
across it, and a network can do better.

``input_angle_error_deg`` is the median undirected angle between the network's Gabor
input (``gabor_theta_256``) and the true projected strand direction (``dir2d_256``) over
the hair mask: how noisy the 2-D input is.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from kernels.grid import HairGrid  # noqa: E402
from kernels.strands import Strands  # noqa: E402
from kernels.voxelize import voxelize  # noqa: E402
from nets.irhairnet import load_irhairnet, predict_fields  # noqa: E402
from nets.train_irhairnet import _MAP_KEYS, _sample_columns, _t, encode_sample  # noqa: E402
from pipeline.data.dataset import load_sample, sample_meta  # noqa: E402
from pipeline.metrics.image import angle_between_maps  # noqa: E402
from pipeline.paths import WEIGHTS_DIR  # noqa: E402


def half_split_l2(points, offsets, grid: HairGrid) -> float:
    """Orientation L2 between the voxel fields of the even and the odd strands of
    ``(points (P, 3) world m, offsets (S+1,))``, on the voxels both halves occupy (NaN if
    none)."""
    strands = Strands(points, offsets)
    fields = []
    for half in (0, 1):
        vf = voxelize(strands.subset(np.arange(half, strands.num_strands, 2)), grid)
        fields.append((torch.as_tensor(vf.occupancy).bool(), torch.as_tensor(vf.orientation).float()))
    both = fields[0][0] & fields[1][0]
    if not both.any():
        return float("nan")
    return float((fields[0][1][both] - fields[1][1][both]).norm(dim=-1).mean())


def _gaussian_blur3d(x: torch.Tensor, sigma: float) -> torch.Tensor:
    """(C, D, H, W) -> same, separable Gaussian of ``sigma`` voxels, truncated at 4 sigma,
    zero outside the grid."""
    r = int(4.0 * sigma + 0.5)
    t = torch.arange(-r, r + 1, dtype=torch.float64)
    k = torch.exp(-0.5 * (t / sigma) ** 2)
    k = (k / k.sum()).to(x.dtype)
    y = x[:, None]  # (C, 1, D, H, W): each channel on its own
    for axis in range(3):
        shape = [1, 1, 1, 1, 1]
        shape[2 + axis] = 2 * r + 1
        pad = [0, 0, 0]
        pad[axis] = r
        y = F.conv3d(y, k.view(shape), padding=tuple(pad))
    return y[:, 0]


def smoothed_gt_l2(orientation, occupancy, sigma: float) -> float:
    """Orientation L2 between ``orientation`` (D, H, W, 3) and its occupancy-masked
    Gaussian blur of ``sigma`` voxels (renormalised to unit length), over the voxels where
    ``occupancy`` (D, H, W) >= 0.5 (NaN if none)."""
    occ = torch.as_tensor(occupancy).float() >= 0.5
    ori = torch.as_tensor(orientation).float()
    if not occ.any():
        return float("nan")
    blurred = _gaussian_blur3d((ori * occ[..., None]).permute(3, 0, 1, 2).contiguous(), sigma).permute(1, 2, 3, 0)
    return float((F.normalize(blurred[occ], dim=-1) - ori[occ]).norm(dim=-1).mean())


def input_angle_error_deg(theta, dir2d, mask) -> float:
    """Median undirected angle (deg) between an orientation map ``theta`` (S, S) radians
    (as :func:`nets.irhairnet.direction_from_theta` reads it) and directions ``dir2d``
    (S, S, 2), over ``mask`` pixels where ``dir2d`` is non-zero (NaN if none)."""
    d = np.asarray(dir2d, np.float64)
    m = np.asarray(mask).astype(bool) & (np.linalg.norm(d, axis=-1) > 0.5)
    return angle_between_maps(theta, np.arctan2(d[..., 1], d[..., 0]), m, median=True)


def breakdown(model, sample, grid: HairGrid, tau: float = 5.0, flip_average: bool = False) -> dict:
    """Orientation error statistics of one sample (see the module docstring)."""
    gt_occ = _t(sample["occupancy"]).bool()
    gt_ori = _t(sample["orientation"]).float()
    batch = {k: _t(v).unsqueeze(0) for k, v in sample.items() if k in _MAP_KEYS}
    fine = model.uses_fine  # the fine module when the weights have a trained one, as pipeline.job.run
    inputs = encode_sample(batch, "gabor", fine=fine)
    _, ori = predict_fields(model, inputs, grid, fine=fine, mask_orientation=False,
                            column_mask=_sample_columns(sample, grid), flip_average=flip_average)
    p, q = ori[gt_occ].float(), gt_ori[gt_occ]
    d = (p - q).norm(dim=-1)
    d_unsigned = torch.minimum(d, (p + q).norm(dim=-1))
    cos = (F.normalize(p, dim=-1) * q).sum(-1)
    depth = _t(sample["depth_256"]).float()
    front = -F.max_pool2d(-depth[None, None], 2)[0, 0]  # (H, W) front-most depth per column
    z = torch.arange(grid.D, dtype=torch.float32).view(-1, 1, 1) + 0.5
    visible = ((z - front[None]) < tau)[gt_occ]
    return {
        "hair_voxels": int(gt_occ.sum()),
        "orientation_l2": float(d.mean()),
        "l2_sign_agnostic": float(d_unsigned.mean()),
        "flipped_fraction": float((cos < 0).float().mean()),
        "l2_visible": float(d[visible].mean()) if visible.any() else float("nan"),
        "l2_hidden": float(d[~visible].mean()) if (~visible).any() else float("nan"),
        "visible_fraction": float(visible.float().mean()),
        "gt_half_split_l2": half_split_l2(sample["strands_points"], sample["strands_offsets"], grid),
        "gt_smoothed_l2_s1": smoothed_gt_l2(gt_ori, gt_occ, 1.0),
        "gt_smoothed_l2_s2": smoothed_gt_l2(gt_ori, gt_occ, 2.0),
        "input_angle_error_deg": input_angle_error_deg(sample["gabor_theta_256"], sample["dir2d_256"],
                                                       sample["mask_256"]),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="folder of sample_*.npz files")
    ap.add_argument("--weights", default=str(WEIGHTS_DIR / "irhairnet.pt"))
    ap.add_argument("--json", default=None)
    ap.add_argument("--flip-average", action="store_true",
                    help="average with the mirrored inputs' prediction (pipeline.job.run --flip-average)")
    a = ap.parse_args(argv)
    files = sorted(Path(a.data).glob("sample_*.npz"))
    if not files:
        ap.error(f"no sample_*.npz files in {a.data}")
    grid = HairGrid.default()
    model = load_irhairnet(a.weights, "cpu").eval()
    rows = []
    for f in files:
        s = load_sample(f)
        row = {"sample": f.name, "style": sample_meta(s).get("style"),
               **breakdown(model, s, grid, flip_average=a.flip_average)}
        rows.append(row)
        print(json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in row.items()}))
    keys = [k for k in rows[0] if isinstance(rows[0][k], float)]
    mean = {k: sum(r[k] for r in rows) / len(rows) for k in keys}
    print(json.dumps({"mean": {k: round(v, 3) for k, v in mean.items()}}))
    if a.json:
        from pipeline.io.atomic import atomic_write

        with atomic_write(a.json, "w") as fh:
            json.dump({"samples": rows, "mean": mean}, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
