"""IRHairNet losses (paper eq. for W_p, L_ori, L_occ).

Visibility weight: ``W_p = 10 if Z(p) - D(p) < tau else 1`` with ``tau = 5`` voxels, where
``Z(p)`` is the point's depth vz (HairGrid x1 voxel units) and ``D(p)`` the hair depth map
(``depth_256``, vz of the visible surface, ``D`` where empty) at the point's pixel
(nearest pixel, index ``floor(px), floor(py)``; points outside the image use the border).
So points in front of / within tau voxels behind the visible surface weigh 10.

``L_ori = sum_p W_p * occ_p * |O_p - O^_p|_1 / max(1, sum_p occ_p)`` (GT-occupied points;
normalised by their count so the scale does not depend on the batch size).

``L_occ = -sum_p W_p * (lambda * y_p * log s(x_p) + (1 - lambda) * (1 - y_p) * log(1 - s(x_p))) / N``
with logits ``x_p``, GT ``y_p`` in {0,1} and class balance ``lambda``: a number, or
"auto" = the fraction of *negative* points in each sample (clamped to [0.05, 0.95]), so
the rarer class gets the larger weight. Computed with log-sigmoid (stable).
"""
from __future__ import annotations

from typing import Dict, Optional, Union

import torch
import torch.nn.functional as F

from kernels.grid import HairGrid

__all__ = ["visibility_weights", "orientation_loss", "occupancy_loss", "irhairnet_loss"]


def visibility_weights(points: torch.Tensor, hair_depth: torch.Tensor, grid: Optional[HairGrid] = None,
                       tau: float = 5.0, visible_weight: float = 10.0) -> torch.Tensor:
    """``W_p`` (B, N) for world points (B, N, 3) and hair depth maps (B, S, S) in vz units."""
    if points.dim() != 3 or points.shape[-1] != 3:
        raise ValueError(f"points must be (B, N, 3), got {tuple(points.shape)}")
    if hair_depth.dim() == 2:
        hair_depth = hair_depth.unsqueeze(0)
    if hair_depth.dim() != 3 or hair_depth.shape[0] != points.shape[0] or hair_depth.shape[1] != hair_depth.shape[2]:
        raise ValueError(f"hair_depth must be (B, S, S) matching points, got {tuple(hair_depth.shape)}")
    grid = HairGrid(1) if grid is None else grid.at_scale(1)
    size = hair_depth.shape[-1]
    q = grid.world_to_pixel(points.float(), size)  # (B, N, 3): px, py, vz (x1 voxels)
    px = q[..., 0].floor().long().clamp(0, size - 1)
    py = q[..., 1].floor().long().clamp(0, size - 1)
    b = torch.arange(points.shape[0], device=points.device)[:, None]
    dp = hair_depth.float()[b, py, px]
    return torch.where(q[..., 2] - dp < tau, torch.full_like(dp, visible_weight), torch.ones_like(dp))


def orientation_loss(pred: torch.Tensor, target: torch.Tensor, occ: torch.Tensor,
                     weights: Optional[torch.Tensor] = None) -> torch.Tensor:
    """Weighted L1 over GT-occupied points: pred/target (B, N, 3), occ (B, N) in {0, 1}."""
    occ = occ.float()
    w = occ if weights is None else weights * occ
    l1 = (pred.float() - target.float()).abs().sum(-1)
    return (w * l1).sum() / occ.sum().clamp_min(1.0)


def occupancy_loss(logits: torch.Tensor, target: torch.Tensor, weights: Optional[torch.Tensor] = None,
                   balance: Union[float, str] = "auto") -> torch.Tensor:
    """Weighted, class-balanced BCE on logits (B, N) vs target (B, N) in {0, 1}."""
    y = target.float()
    x = logits.float()
    if balance == "auto":
        lam = (1.0 - y.mean(dim=-1, keepdim=True)).clamp(0.05, 0.95)
    else:
        lam = float(balance)
        if not 0.0 <= lam <= 1.0:
            raise ValueError(f"class balance lambda must be in [0, 1], got {lam}")
    ll = lam * y * F.logsigmoid(x) + (1.0 - lam) * (1.0 - y) * F.logsigmoid(-x)
    if weights is not None:
        ll = ll * weights
    return -ll.mean()


def irhairnet_loss(out: Dict[str, torch.Tensor], points: torch.Tensor, points_occ: torch.Tensor,
                   points_ori: torch.Tensor, hair_depth: torch.Tensor, grid: Optional[HairGrid] = None,
                   tau: float = 5.0, balance: Union[float, str] = "auto", ori_weight: float = 1.0,
                   occ_weight: float = 1.0) -> Dict[str, torch.Tensor]:
    """Total loss of a model output dict (``occ_logit``, ``orientation``): returns
    ``{"loss", "loss_occ", "loss_ori"}``."""
    w = visibility_weights(points, hair_depth, grid, tau)
    l_occ = occupancy_loss(out["occ_logit"], points_occ, w, balance)
    l_ori = orientation_loss(out["orientation"], points_ori, points_occ, w)
    return {"loss": occ_weight * l_occ + ori_weight * l_ori, "loss_occ": l_occ, "loss_ori": l_ori}
