"""Training GrowingNet from strand models.

Each training item gives strands (world metres) and their orientation field. Strands are
resampled to the growth step (``step_size`` voxels = ``step_size * grid.voxel_size``
metres) and every interior point ``x_n`` yields a pair ``(x_n -> x_{n+1}, x_n -> x_{n-1})``
in voxel coordinates. A step samples ``batch_points`` pairs of one item, encodes only the
smallest field crop holding the patches those points touch, and minimises the L1 loss of the blended next and previous
displacements (voxels). Adam with a step decay of the learning rate, atomic checkpoints
+ resume (``nets.checkpoint``), DDP under torchrun (``nets.distributed``), tqdm progress
and a CSV log ``log.csv`` in ``out_dir``.

Accepted items: a :class:`kernels.Strands` (voxelized here with
``kernels.voxelize.voxelize``), a tuple ``(strands, orientation, occupancy)``, or a dict
with ``strands_points``, ``strands_offsets`` and ``orientation`` (the project's training
sample format; ``occupancy`` is not needed for training).
"""
from __future__ import annotations

import csv
import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np
import torch

from kernels.grid import HairGrid
from kernels.strands import Strands
from nets import checkpoint as ckpt_mod
from nets import distributed as dist_mod
from nets.growingnet import GrowingNet, export_weights, load_growingnet

__all__ = ["TrainItem", "make_pairs", "prepare_item", "train_growingnet", "export_weights",
           "load_growingnet"]

LOG_FIELDS = ("step", "loss", "loss_next", "loss_prev", "lr", "seconds")


@dataclass
class TrainItem:
    """A prepared item: padded network input ``field (3, Dp, Hp, Wp)`` and pairs
    ``x, nxt, prv (N, 3)`` in voxel coordinates."""

    field: torch.Tensor
    x: torch.Tensor
    nxt: torch.Tensor
    prv: torch.Tensor


def make_pairs(strands: Strands, grid: HairGrid, step_size: float):
    """Resample ``strands`` to ``step_size`` voxels and return interior-point pairs
    ``(x, next, prev)``, each ``(N, 3) float32`` voxel coordinates, all inside the grid."""
    if not isinstance(strands, Strands):
        raise ValueError(f"strands must be kernels.Strands, got {type(strands).__name__}")
    strands.check_finite("training strands")
    rs = strands.resample(step=float(step_size) * grid.voxel_size)
    if rs.num_points == 0:
        z = np.zeros((0, 3), np.float32)
        return z, z, z
    v = grid.world_to_voxel(rs.points.astype(np.float64)).astype(np.float32)
    counts = rs.counts
    j = np.arange(rs.num_points) - np.repeat(rs.offsets[:-1], counts)
    n = np.repeat(counts, counts)
    i = np.nonzero((j >= 1) & (j <= n - 2))[0]
    x, nxt, prv = v[i], v[i + 1], v[i - 1]
    ok = grid.contains_voxel(x) & grid.contains_voxel(nxt) & grid.contains_voxel(prv)
    return x[ok], nxt[ok], prv[ok]


def _item_parts(item, grid: HairGrid, device):
    if isinstance(item, Strands):
        from kernels.voxelize import voxelize

        return item, voxelize(item, grid, device=device).orientation
    if isinstance(item, dict):
        for k in ("strands_points", "strands_offsets", "orientation"):
            if k not in item:
                raise ValueError(f"training item lacks {k!r}")
        pts = item["strands_points"]
        offs = item["strands_offsets"]
        pts = pts.cpu().numpy() if isinstance(pts, torch.Tensor) else np.asarray(pts)
        offs = offs.cpu().numpy() if isinstance(offs, torch.Tensor) else np.asarray(offs)
        return Strands(pts, offs), item["orientation"]
    if isinstance(item, (tuple, list)) and len(item) in (2, 3):
        return item[0], item[1]
    raise ValueError("a training item must be Strands, (strands, orientation, occupancy) or a "
                     f"sample dict; got {type(item).__name__}")


def prepare_item(item, model: GrowingNet, grid: HairGrid, device=None) -> TrainItem:
    """Item -> :class:`TrainItem` on ``device`` (see the module docstring for item forms)."""
    device = torch.device(device or "cpu")
    strands, orientation = _item_parts(item, grid, device)
    o = orientation
    if isinstance(o, np.ndarray):
        o = torch.from_numpy(np.ascontiguousarray(o))
    if not isinstance(o, torch.Tensor) or tuple(o.shape) != tuple(grid.shape) + (3,):
        raise ValueError(f"orientation must be {tuple(grid.shape) + (3,)}, got "
                         f"{tuple(getattr(o, 'shape', ()))}")
    field = model.prepare_field(o.to(device=device, dtype=torch.float32))
    x, nxt, prv = make_pairs(strands, grid, model.step_size)
    if len(x) == 0:
        raise ValueError("training item has no strand with three or more points at the growth step")
    t = lambda a: torch.from_numpy(a).to(device)
    return TrainItem(field.to(device), t(x), t(nxt), t(prv))


def _write_csv_atomic(path: Path, rows) -> None:
    with ckpt_mod.atomic_file(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=LOG_FIELDS)
        w.writeheader()
        w.writerows(rows)


def _read_csv(path: Path, before_step: int):
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        return [r for r in csv.DictReader(f) if r.get("step", "").isdigit() and int(r["step"]) < before_step]


def train_growingnet(data, out_dir, *, local_size: int = 8, overlap: bool = True,
                     step_size: float = 1.0, steps: int = 20000, batch_points: int = 4096,
                     lr: float = 1e-4, lr_decay: float = 0.5, lr_decay_every: Optional[int] = None,
                     device=None, resume: bool = True, log_every: int = 100,
                     ckpt_every: int = 1000, seed: int = 0, grid: Optional[HairGrid] = None,
                     cache_items: int = 4, progress: bool = True) -> GrowingNet:
    """Train a GrowingNet; returns the (unwrapped) model.

    Args:
        data: a sequence (list or torch ``Dataset``) of items (see module docstring).
        out_dir: checkpoints ``step_XXXXXXX.pt`` + ``latest.pt``, ``log.csv`` and the
            exported ``growingnet.pt`` (fp16) land here.
        steps: total optimisation steps (resuming continues up to this count).
        batch_points: pairs per step (per process under DDP).
        lr, lr_decay, lr_decay_every: Adam learning rate multiplied by ``lr_decay`` every
            ``lr_decay_every`` steps (default: a quarter of ``steps``). A resumed run follows
            the values of this call (``lr * lr_decay ** (step // lr_decay_every)``), not the
            checkpoint's; without ``lr_decay_every`` it keeps the checkpoint's interval.
        resume: continue from ``out_dir/latest.pt`` when present (config must match).
    """
    n_items = len(data)
    if n_items == 0:
        raise ValueError("training data is empty")
    for name, v in (("steps", steps), ("batch_points", batch_points), ("log_every", log_every),
                    ("ckpt_every", ckpt_every)):
        if int(v) < 1:
            raise ValueError(f"{name} must be >= 1, got {v}")
    if not (lr > 0 and 0 < lr_decay <= 1):
        raise ValueError(f"need lr > 0 and 0 < lr_decay <= 1, got {lr}, {lr_decay}")
    grid = grid or HairGrid.default()
    out = Path(out_dir)
    info = dist_mod.init_distributed(device)
    dev = info.device
    main = info.rank == 0
    if main:
        out.mkdir(parents=True, exist_ok=True)
    dist_mod.barrier()

    torch.manual_seed(int(seed) + info.rank)
    model = GrowingNet(local_size=local_size, overlap=overlap, step_size=step_size).to(dev)
    net = dist_mod.wrap_ddp(model, dev)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    every = int(lr_decay_every) if lr_decay_every else max(1, int(steps) // 4)
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=every, gamma=lr_decay)
    start = 0
    if resume and ckpt_mod.latest_checkpoint(out) is not None:
        c = ckpt_mod.load_checkpoint(ckpt_mod.latest_checkpoint(out), map_location="cpu")
        if c.get("config") != model.config:
            raise ckpt_mod.CheckpointError(
                f"checkpoint in {out} has config {c.get('config')}, expected {model.config}")
        c = ckpt_mod.resume(out, model, opt, sched, map_location=dev)
        start = int(c["step"])
        # the lr (and the interval, when given) of this call win over the checkpoint's; the
        # default interval depends on ``steps``, so a resumed run keeps its own
        ckpt_mod.set_step_schedule(opt, sched, lr, every if lr_decay_every else sched.step_size,
                                   lr_decay, start)
    log_path = out / "log.csv"
    rows = _read_csv(log_path, start + 1) if main else []

    cache: "OrderedDict[int, TrainItem]" = OrderedDict()

    def get(i: int) -> TrainItem:
        if i in cache:
            cache.move_to_end(i)
            return cache[i]
        it = prepare_item(data[i], model, grid, dev)
        cache[i] = it
        if len(cache) > max(1, cache_items):
            cache.popitem(last=False)
        return it

    lattice = model.lattice_shape(grid.shape)
    bar = None
    if progress and main:
        from tqdm import tqdm

        bar = tqdm(total=int(steps), initial=start, desc="growingnet", unit="step")
    t0 = time.time()
    acc = torch.zeros(3)
    n_acc = 0
    model.train()
    for step in range(start, int(steps)):
        i = int(torch.randint(n_items, (1,)).item())
        it = get(i)
        sel = torch.randint(it.x.shape[0], (int(batch_points),)).to(dev)
        x, nxt, prv = it.x[sel], it.nxt[sel], it.prv[sel]
        idx3, w, u = model.corners3(x, lattice)
        crop, local, _ = model.crop_for(it.field, idx3)
        dn, dp = net(crop, local, w, u)
        ln = (dn - (nxt - x)).abs().mean()
        lp = (dp - (prv - x)).abs().mean()
        loss = ln + lp
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        acc += torch.stack([loss.detach(), ln.detach(), lp.detach()]).cpu()
        n_acc += 1
        done = step + 1
        if done % int(log_every) == 0 or done == int(steps):
            m = dist_mod.all_reduce_mean(acc.to(dev) / n_acc).cpu()
            if main:
                rows.append({"step": done, "loss": f"{m[0].item():.6g}", "loss_next": f"{m[1].item():.6g}",
                             "loss_prev": f"{m[2].item():.6g}", "lr": f"{opt.param_groups[0]['lr']:.6g}",
                             "seconds": f"{time.time() - t0:.3f}"})
                _write_csv_atomic(log_path, rows)
                if bar is not None:
                    bar.set_postfix(loss=f"{m[0].item():.4f}")
            acc.zero_()
            n_acc = 0
        if main and (done % int(ckpt_every) == 0 or done == int(steps)):
            ckpt_mod.save_checkpoint(out / f"step_{done:07d}.pt", model, opt, sched, step=done,
                                     config=model.config)
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    if main:
        export_weights(model, out / "growingnet.pt", fp16=True)
    dist_mod.barrier()
    model.eval()
    return model
