"""Field metrics of predicted vs GT hair (paper section 8): occupancy precision, recall,
IoU, and orientation L2 (mean L2 norm of the difference on GT-occupied voxels)."""
from __future__ import annotations

from typing import Dict

import torch

__all__ = ["occupancy_metrics", "orientation_l2", "field_metrics"]


def _check(a, b, what):
    if tuple(a.shape) != tuple(b.shape):
        raise ValueError(f"{what}: prediction shape {tuple(a.shape)} != GT shape {tuple(b.shape)}")


def occupancy_metrics(pred_occ: torch.Tensor, gt_occ: torch.Tensor, threshold: float = 0.5) -> Dict[str, float]:
    """``pred_occ`` probabilities (or 0/1), ``gt_occ`` 0/1, same shape. Predicted occupied =
    ``pred >= threshold``. Precision/recall/IoU are 1.0 when their denominator is 0 (both
    empty)."""
    pred_occ, gt_occ = torch.as_tensor(pred_occ), torch.as_tensor(gt_occ)
    _check(pred_occ, gt_occ, "occupancy")
    p = pred_occ.float() >= threshold
    g = gt_occ.float() >= 0.5
    tp = (p & g).sum().item()
    fp = (p & ~g).sum().item()
    fn = (~p & g).sum().item()
    return {
        "precision": tp / (tp + fp) if tp + fp else 1.0,
        "recall": tp / (tp + fn) if tp + fn else 1.0,
        "iou": tp / (tp + fp + fn) if tp + fp + fn else 1.0,
    }


def orientation_l2(pred_ori: torch.Tensor, gt_ori: torch.Tensor, gt_occ: torch.Tensor) -> float:
    """Mean ``|O - O^|_2`` over GT-occupied voxels; (..., 3) fields, (...) occupancy. NaN if
    no voxel is occupied."""
    pred_ori, gt_ori, gt_occ = torch.as_tensor(pred_ori), torch.as_tensor(gt_ori), torch.as_tensor(gt_occ)
    _check(pred_ori, gt_ori, "orientation")
    if tuple(gt_occ.shape) != tuple(gt_ori.shape[:-1]):
        raise ValueError(f"occupancy shape {tuple(gt_occ.shape)} does not match orientation {tuple(gt_ori.shape)}")
    m = gt_occ.float() >= 0.5
    if not m.any():
        return float("nan")
    d = (pred_ori.float()[m] - gt_ori.float()[m]).norm(dim=-1)
    return float(d.double().mean().item())


def field_metrics(pred_occ, pred_ori, gt_occ, gt_ori, threshold: float = 0.5) -> Dict[str, float]:
    """All four metrics as plain floats."""
    out = occupancy_metrics(pred_occ, gt_occ, threshold)
    out["orientation_l2"] = orientation_l2(pred_ori, gt_ori, gt_occ)
    return out
