"""Scalp-rooted, collision-aware growth for both growers.

Every strand starts at a root on the covered scalp (:mod:`pipeline.groom.scalp`) and
grows root -> tip through the predicted volume; the bust's SDF grid
(``pipeline.data.synth_ops.bust_sdf_grid``) is the collider during growth, so no point is
ever left inside the head (points closer than ``offset`` to the surface are pushed out
along the gradient and directions into the body slide along it). The two growers differ
only in how a step's displacement is made:

- ``trace``: :func:`kernels.rooted_trace.trace_from_roots` (one Warp thread per root;
  field direction, half-voxel steps);
- ``net``: GrowingNet's learned step (:meth:`nets.growingnet.GrowingNet` forward decoder;
  after the first field step its inverse where the forward step points back against the
  previous direction), in a
  torch loop over the live strands with the same rules as the tracer (bridge along the
  SDF gradient from the scalp to the hair layer, turn stop, occupancy stop), Warp
  collider lookups and pushes per step.

Roots whose bridge never reaches the volume give no strand (counted in
``GrowthInfo.unreached``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np
import torch

from kernels.grid import HairGrid
from kernels.strands import Strands

#: metres every grown point keeps from the bust surface
COLLISION_OFFSET_M = 0.001
#: metres a root may bridge along its normal to reach the hair layer (default; a run
#: uses the gap :func:`pipeline.groom.scalp.covered_scalp_roots` chose)
MAX_GAP_M = 0.03
#: growth stops at a turn sharper than this (degrees) inside the volume
STOP_ANGLE_DEG = 60.0
#: field magnitude below which a point counts as outside the predicted field
MIN_FIELD = 0.3


@dataclass
class GrowthInfo:
    """Rooting facts of one growth: roots placed, roots whose strand never reached the
    hair volume, the covered share of the scalp and the scalp-to-hair gap allowed."""

    roots: int
    unreached: int
    covered_scalp_fraction: float
    gap_m: float = MAX_GAP_M


def bust_collider(device) -> "object":
    """The bust's :class:`kernels.sdf_grid.SdfGridTable` on ``device`` (cached per device)."""
    return _collider(str(torch.device(device)))


_colliders = {}


def _collider(dev: str):
    if dev not in _colliders:
        from kernels.sdf_grid import SdfGridTable
        from pipeline.data.synth_ops import bust_sdf_grid

        g = bust_sdf_grid()
        _colliders[dev] = SdfGridTable(g.table, g.lo, g.h, g.margin, torch.device(dev))
    return _colliders[dev]


def _csr(points: torch.Tensor, counts: torch.Tensor, keep: torch.Tensor) -> Strands:
    point_keep = torch.repeat_interleave(keep, counts)
    pts = points[point_keep].cpu().numpy().astype(np.float32)
    c = counts[keep].cpu().numpy().astype(np.int64)
    return Strands(pts, np.concatenate([[0], np.cumsum(c)]).astype(np.int64))


def grow_from_roots(orientation, occupancy, grid: HairGrid, roots, normals, *, grower: str,
                    reach_m: float, net=None, device=None, collider=None, max_gap: float = MAX_GAP_M):
    """Grow one strand per root (module docstring) -> ``(Strands, reached (K,) bool)``.

    ``orientation`` (D,H,W,3) / ``occupancy`` (D,H,W) of ``grid`` (the run's dilated
    occupancy), roots/normals (K,3) world, ``reach_m`` the longest strand in metres;
    ``net`` the GrowingNet for ``grower="net"``; ``collider`` an SDF grid table (default
    the reference bust's, :func:`bust_collider`); ``max_gap`` metres a root may bridge
    along its normal before reaching the volume."""
    dev = torch.device(device) if device is not None else orientation.device
    collider = bust_collider(dev) if collider is None else collider
    if grower == "trace":
        from kernels.rooted_trace import trace_from_roots

        step = 0.5
        pts, counts, entered = trace_from_roots(
            orientation.to(dev), occupancy.to(dev), roots, normals, grid, collider, step=step,
            max_steps=int(math.ceil(reach_m / (step * grid.voxel_size))), stop_angle=STOP_ANGLE_DEG,
            min_field=MIN_FIELD, offset=COLLISION_OFFSET_M, bridge_steps=int(math.ceil(max_gap / (step * grid.voxel_size))))
    elif grower == "net":
        if net is None:
            raise ValueError("grower 'net' needs the GrowingNet")
        pts, counts, entered = _grow_net(net, orientation, occupancy, grid, roots, normals, collider, reach_m,
                                         max_gap)
    else:
        raise ValueError(f"unknown grower {grower!r}")
    return _csr(pts, counts, entered), entered.cpu().numpy()


#: growth steps between the CUDA loop's checks whether any strand still grows (its only
#: host synchronisation)
CHECK_EVERY_CUDA = 8


def _grow_net(net, orientation, occupancy, grid: HairGrid, roots, normals, collider, reach_m: float,
              max_gap: float, compact: Optional[bool] = None):
    """GrowingNet's rooted growth loop -> ``(points (N,3), counts (K,), entered (K,))``.

    ``compact`` (default: on CPU): every step works on the strands still growing only (the
    live set is gathered, a host synchronisation per step); without it (the CUDA default)
    every step runs on all strands with the stopped ones masked, both decoders are
    evaluated everywhere, and the loop checks for an end every :data:`CHECK_EVERY_CUDA`
    steps only, so nothing inside the loop waits for the device. Both give the same strands."""
    from kernels.field import sample_field

    dev = net.encoder.convs[0].weight.device
    compact = dev.type == "cpu" if compact is None else bool(compact)
    ori = orientation.to(dev, torch.float32).contiguous()
    occ = (occupancy.to(dev) != 0).reshape(-1)
    D, H, W = grid.shape
    dims = torch.tensor([W, H, D], device=dev)
    s = grid.voxel_size
    flip = torch.tensor([1.0, -1.0, -1.0], device=dev)  # world <-> voxel axis signs
    step = net.step_size * s
    steps = int(math.ceil(reach_m / step))
    bridge = int(math.ceil(max_gap / step))
    cos_stop = math.cos(math.radians(STOP_ANGLE_DEG))

    def inside(p):
        i = torch.floor(grid.world_to_voxel(p)).long()
        ok = ((i >= 0) & (i < dims)).all(-1)
        i = torch.minimum(torch.clamp(i, min=0), dims - 1)
        return ok & occ[(i[:, 2] * H + i[:, 1]) * W + i[:, 0]]

    r = torch.as_tensor(np.asarray(roots), dtype=torch.float32, device=dev)
    prev = torch.nn.functional.normalize(torch.as_tensor(np.asarray(normals), dtype=torch.float32, device=dev), dim=1)
    K = r.shape[0]
    buf = torch.empty(steps + 1, K, 3, device=dev)
    buf[0] = r
    pos = r.clone()
    count = torch.ones(K, dtype=torch.long, device=dev)
    entered = torch.zeros(K, dtype=torch.bool, device=dev)
    started = torch.zeros(K, dtype=torch.bool, device=dev)  # has taken a field step
    outside = torch.zeros(K, dtype=torch.long, device=dev)

    def step_rule(p, pv, ent, st, out_count, d, d_back):
        """One step of the strands at ``p`` (heading ``pv``, entered/started flags, steps
        outside): ``d`` the forward decoder's displacement, ``d_back()`` the inverse one's
        (rows ``back`` or all). -> (q, du, ins, has, go)."""
        back = st & ((d * pv).sum(1) < 0)
        d = d_back(d, back)
        f = sample_field(ori, p, grid)
        has = f.norm(dim=1) >= MIN_FIELD
        dist, g = collider.query(p)
        g = torch.nn.functional.normalize(g, dim=1)
        g = torch.where(g.norm(dim=1, keepdim=True) > 0, g, pv)
        d = torch.where(has[:, None], d, step * g)
        du = torch.nn.functional.normalize(d, dim=1)
        stop = (ent & ~has) | (st & has & ((du * pv).sum(1) < cos_stop))
        near = dist < COLLISION_OFFSET_M + step
        dn = (d * g).sum(1, keepdim=True)
        slide = near[:, None] & (dn < 0)
        d = torch.where(slide, d - dn * g, d)
        q = collider.push(p + d, COLLISION_OFFSET_M, iters=8)
        ins = inside(q)
        out_now = ~ins
        stop = stop | (ent & out_now) | (~ent & out_now & (out_count + 1 > bridge))
        return q, du, ins, has, ~stop, out_now

    with torch.inference_mode():
        lat_z, lat = net.encode_field(ori)
        tf, wf, tb, wb = net._tables(lat_z, lat)
        if compact:
            live = torch.arange(K, device=dev)
            for t in range(1, steps + 1):
                if live.numel() == 0:
                    break
                p, pv, ent = pos[live], prev[live], entered[live]
                xv = grid.world_to_voxel(p)

                def d_back(d, back, xv=xv):
                    if bool(back.any()):
                        bi = torch.nonzero(back).reshape(-1)
                        d[bi] = net._decode(xv[bi], tb, wb, net.G_inv, lat) * flip * s
                    return d

                d = net._decode(xv, tf, wf, net.G, lat) * flip * s
                q, du, ins, has, go, out_now = step_rule(p, pv, ent, started[live], outside[live], d, d_back)
                gi = live[go]
                outside[gi] += (~ent[go] & out_now[go]).long()
                entered[gi] |= ins[go]
                started[gi] |= has[go]
                buf[t, gi] = q[go]
                count[gi] += 1
                prev[gi] = du[go]  # the heading before the collision response
                pos[gi] = q[go]
                live = gi
        else:
            alive = torch.ones(K, dtype=torch.bool, device=dev)
            for t in range(1, steps + 1):
                if (t - 1) % CHECK_EVERY_CUDA == 0 and t > 1 and not bool(alive.any()):
                    break
                xv = grid.world_to_voxel(pos)
                d = net._decode(xv, tf, wf, net.G, lat) * flip * s
                db = net._decode(xv, tb, wb, net.G_inv, lat) * flip * s
                q, du, ins, has, go, out_now = step_rule(
                    pos, prev, entered, started, outside, d, lambda d, back: torch.where(back[:, None], db, d))
                go = go & alive
                outside += (go & ~entered & out_now).long()
                entered |= go & ins
                started |= go & has
                buf[t] = q  # read only up to each strand's count
                count += go.long()
                prev = torch.where(go[:, None], du, prev)
                pos = torch.where(go[:, None], q, pos)
                alive = go
    order = torch.arange(steps + 1, device=dev)[None, :] < count[:, None]
    pts = buf.permute(1, 0, 2)[order]
    return pts, count, entered
