"""IRHairNet training (coarse, then fine with the coarse part frozen) and evaluation.

One loop: Adam, StepLR (per optimizer step; default decay every 20 epochs' worth of
steps, gamma 0.5), AMP (float16 autocast + GradScaler, CUDA only), DDP when launched
under torchrun (gloo on CPU, nccl on CUDA), checkpoints with resume, tqdm progress and a
CSV log (TensorBoard too when installed).

Determinism (what makes resume exact): the model is initialised after
``torch.manual_seed(seed)``; the data order of epoch ``e`` is a permutation seeded by
``seed + e`` (split across ranks like DistributedSampler); the query points used at step
``t`` are a subset drawn by a generator seeded from ``(seed, t, rank)``. A resumed run
restores model, Adam, StepLR and RNG state and skips the batches already seen.

Dataset items are dicts with the keys of docs/ARCHITECTURE.md (tensors or arrays); the
loop reads ``gabor_theta_256`` (or ``dir2d_256``), ``mask_256``, ``bust_depth_256``,
``luminance_512`` (fine stage), ``depth_256``, ``points``, ``points_occ``, ``points_ori``.
"""
from __future__ import annotations

import csv
import math
import os
import time
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import numpy as np
import torch

from kernels.grid import HairGrid

from . import distributed as dist_utils
from .checkpoint import latest_checkpoint, load_checkpoint, save_checkpoint, set_step_schedule, unwrap
from .checkpoint import resume as resume_ckpt
from .irhairnet import IRHairNet, IRHairNetConfig, encode_sample, export_weights, load_irhairnet, predict_fields
from .losses import irhairnet_loss
from .luminance_aug import blur_luminance, degrade_luminance, luminance_hair_mask
from .metrics import field_metrics

__all__ = ["train_irhairnet", "evaluate_irhairnet", "collate_samples", "epoch_indices"]

_MAP_KEYS = ("gabor_theta_256", "dir2d_256", "mask_256", "bust_depth_256", "luminance_512", "depth_256")
_POINT_KEYS = ("points", "points_occ", "points_ori")


def _t(x) -> torch.Tensor:
    if isinstance(x, torch.Tensor):
        return x
    return torch.as_tensor(np.ascontiguousarray(x))


def collate_samples(samples: Sequence[dict]) -> dict:
    """Stack the 2D maps of a list of samples; point arrays stay per-sample lists (their
    counts may differ)."""
    if not samples:
        raise ValueError("empty batch")
    out = {}
    for k in _MAP_KEYS:
        if all(k in s for s in samples):
            out[k] = torch.stack([_t(s[k]) for s in samples])
    for k in _POINT_KEYS:
        missing = [i for i, s in enumerate(samples) if k not in s]
        if missing:
            raise ValueError(f"sample is missing key {k!r} (needed for training)")
        out[k] = [_t(s[k]) for s in samples]
    return out


def epoch_indices(n: int, epoch: int, seed: int, rank: int = 0, world: int = 1) -> List[int]:
    """This rank's sample order for an epoch (padded to a multiple of ``world``)."""
    g = torch.Generator().manual_seed(int(seed) + int(epoch))
    perm = torch.randperm(n, generator=g).tolist()
    total = int(math.ceil(n / world)) * world
    perm += perm[: total - n]
    return perm[rank:total:world]


def _subsample_points(batch, n_points, gen, device):
    pts, occ, ori = [], [], []
    for p, o, d in zip(batch["points"], batch["points_occ"], batch["points_ori"]):
        n = p.shape[0]
        if n == 0:
            raise ValueError("a sample has no query points")
        idx = torch.randperm(n, generator=gen)[:n_points] if n >= n_points else \
            torch.randint(0, n, (n_points,), generator=gen)
        pts.append(p[idx].float())
        occ.append(o[idx].float())
        ori.append(d[idx].float())
    return (torch.stack(pts).to(device), torch.stack(occ).to(device), torch.stack(ori).to(device))


#: columns of ``log_<stage>.csv``: ``sec_per_step`` is the step's own time (points,
#: inputs, forward, backward, update), ``sec_data`` the wait for the data loader before it
LOG_COLUMNS = ["step", "epoch", "lr", "loss", "loss_occ", "loss_ori", "sec_per_step", "sec_data"]


def _make_loader(dataset, indices, batch_size, num_workers):
    from torch.utils.data import DataLoader

    return DataLoader(dataset, batch_size=batch_size, sampler=indices, num_workers=num_workers,
                      collate_fn=collate_samples, drop_last=False,
                      persistent_workers=False, pin_memory=False)


def _tb_writer(path):
    try:
        from torch.utils.tensorboard import SummaryWriter  # needs the tensorboard package
    except Exception:
        return None
    try:
        return SummaryWriter(str(path))
    except Exception:
        return None


def _prune_old(ckpt_dir: Path, keep: int):
    files = sorted(ckpt_dir.glob("step_*.pt"))
    for f in files[:-keep] if keep > 0 else []:
        try:
            f.unlink()
        except OSError:
            pass


def train_irhairnet(dataset, out_dir, *, config: Optional[IRHairNetConfig] = None, stage: str = "coarse",
                    steps: int = 1000, batch_size: int = 1, lr: float = 1e-4,
                    lr_decay_every: Optional[int] = None, lr_gamma: float = 0.5, amp: bool = True,
                    device=None, resume: bool = True, log_every: int = 10, ckpt_every: int = 500,
                    num_workers: int = 0, n_points: int = 8192, init_weights=None, seed: int = 0,
                    balance="auto", tau: float = 5.0, orientation_source: str = "gabor",
                    keep_checkpoints: int = 2, progress: bool = True, luminance_blur: float = 0.0) -> dict:
    """Train IRHairNet for ``steps`` optimizer steps in total (resume continues to it).

    ``stage="coarse"`` trains the U-Net + decoders; ``stage="fine"`` freezes them and
    trains the hourglass + fine MLPs, initialised from ``init_weights`` (exported weights
    or a checkpoint) or ``out_dir/irhairnet_coarse.pt``. ``lr_decay_every`` is in steps
    (default: 20 epochs); a resumed run follows this call's ``lr`` and ``lr_decay_every`` (the
    checkpoint's interval when it is not given), not the values it was started with.
    Writes ``out_dir/checkpoints_<stage>/``, ``out_dir/log_<stage>.csv`` and the exported
    fp16 weights ``out_dir/irhairnet_<stage>.pt`` (rank 0).
    ``luminance_blur`` (fine stage; px of the luminance map, default 0 = off): blur each
    sample's luminance input by a Gaussian sigma drawn in ``[0, luminance_blur]``
    (:func:`nets.luminance_aug.degrade_luminance`; the hair mask is ``mask_256`` upsampled).
    Returns ``{"model", "history" (list of per-step dicts), "step", "weights"}``."""
    if stage not in ("coarse", "fine"):
        raise ValueError(f"stage must be 'coarse' or 'fine', got {stage!r}")
    luminance_blur = float(luminance_blur)
    if not (math.isfinite(luminance_blur) and luminance_blur >= 0):
        raise ValueError(f"luminance_blur must be finite and >= 0, got {luminance_blur}")
    if luminance_blur > 0 and stage != "fine":
        raise ValueError("luminance_blur applies to the fine stage only (the coarse stage reads no luminance)")
    for name, v in (("steps", steps), ("batch_size", batch_size), ("n_points", n_points),
                    ("log_every", log_every), ("ckpt_every", ckpt_every)):
        if int(v) < 1:
            raise ValueError(f"{name} must be >= 1, got {v}")
    if len(dataset) == 0:
        raise ValueError("the dataset is empty")
    out_dir = Path(out_dir)
    info = dist_utils.init_distributed(device)
    dev, rank, world = info.device, info.rank, info.world_size
    main = rank == 0
    ckpt_dir = out_dir / f"checkpoints_{stage}"
    if main:
        ckpt_dir.mkdir(parents=True, exist_ok=True)

    # ---- model (identical init on every rank; DDP also broadcasts rank 0's weights)
    existing = latest_checkpoint(ckpt_dir) if resume else None
    ck = load_checkpoint(existing) if existing is not None else None
    if ck is not None and ck.get("config"):
        ck_cfg = IRHairNetConfig.from_dict(ck["config"])
        if config is not None and config != ck_cfg:
            raise ValueError(f"config differs from the checkpoint in {ckpt_dir}; pass resume=False "
                             "or a fresh out_dir")
        config = ck_cfg
    torch.manual_seed(seed)
    if config is None and init_weights is not None:
        config = load_irhairnet(init_weights).config
    model = IRHairNet(config or IRHairNetConfig())
    config = model.config
    if stage == "fine" and ck is None:
        src = Path(init_weights) if init_weights is not None else out_dir / "irhairnet_coarse.pt"
        if not src.is_file():
            raise ValueError(f"the fine stage needs trained coarse weights: {src} not found "
                             "(train stage 'coarse' first or pass init_weights)")
        pre = load_irhairnet(src)
        if pre.config != config:
            raise ValueError(f"config of {src} differs from the requested config")
        model.load_state_dict(pre.state_dict())
    elif init_weights is not None and ck is None:
        model.load_state_dict(load_irhairnet(init_weights).state_dict())
    model.set_stage(stage)
    model.to(dev)
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.Adam(params, lr=lr)
    n_local = len(epoch_indices(len(dataset), 0, seed, rank, world))
    steps_per_epoch = max(1, math.ceil(n_local / batch_size))
    decay = int(lr_decay_every) if lr_decay_every is not None else 20 * steps_per_epoch
    if decay < 1:
        raise ValueError(f"lr_decay_every must be >= 1, got {lr_decay_every}")
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=decay, gamma=lr_gamma)
    use_amp = bool(amp) and dev.type == "cuda"
    scaler = torch.amp.GradScaler("cuda", enabled=use_amp)
    step = 0
    if ck is not None:
        resume_ckpt(existing, model, opt, sched, scaler=scaler if use_amp else None, map_location=dev)
        step = int(ck["step"])
        # the lr (and the interval, when given) of this call win over the checkpoint's; the
        # default interval depends on the dataset size, so a resumed run keeps its own
        set_step_schedule(opt, sched, lr, decay if lr_decay_every is not None else sched.step_size,
                          lr_gamma, step)
    ddp = dist_utils.wrap_ddp(model, dev)
    model.train()

    # ---- logging
    log_path = out_dir / f"log_{stage}.csv"
    log_file = writer = tb = None
    if main:
        new = not log_path.exists() or step == 0
        if not new:
            with open(log_path, newline="") as f:
                if next(csv.reader(f), None) != LOG_COLUMNS:  # an older log layout: keep it aside
                    os.replace(log_path, log_path.with_suffix(".old.csv"))
                    new = True
        log_file = open(log_path, "w" if new else "a", newline="")
        writer = csv.writer(log_file)
        if new:
            writer.writerow(LOG_COLUMNS)
        tb = _tb_writer(out_dir / "tb")
    bar = None
    if main and progress:
        from tqdm import tqdm

        bar = tqdm(total=steps, initial=step, desc=f"irhairnet {stage}", dynamic_ncols=True)
    history = []
    grid = HairGrid.default()
    try:
        while step < steps:
            epoch, skip = divmod(step, steps_per_epoch)
            idx = epoch_indices(len(dataset), epoch, seed, rank, world)[skip * batch_size:]
            t_ready = time.perf_counter()
            for batch in _make_loader(dataset, idx, batch_size, num_workers):
                if step >= steps:
                    break
                t0 = time.perf_counter()
                t_data = t0 - t_ready  # waiting for the loader (0 when it keeps up)
                gen = torch.Generator().manual_seed(int(seed) * 1_000_003 + step * 8191 + rank)
                pts, occ, ori = _subsample_points(batch, n_points, gen, dev)
                inputs = {k: v.to(dev) for k, v in
                          encode_sample(batch, orientation_source, fine=model.uses_fine).items()}
                if luminance_blur > 0 and "luminance" in inputs:
                    lum = inputs["luminance"]
                    m = luminance_hair_mask(batch["mask_256"].to(dev), lum.shape[-1])
                    inputs["luminance"] = degrade_luminance(lum, m, luminance_blur, gen)
                depth = batch["depth_256"].to(dev).float()
                with torch.autocast("cuda", dtype=torch.float16, enabled=use_amp):
                    out = ddp(inputs, pts)
                losses = irhairnet_loss(out, pts, occ, ori, depth, grid, tau=tau, balance=balance)
                opt.zero_grad(set_to_none=True)
                scaler.scale(losses["loss"]).backward()
                scaler.step(opt)
                scaler.update()
                sched.step()
                step += 1
                vals = {k: float(dist_utils.all_reduce_mean(v.detach()).item()) for k, v in losses.items()}
                rec = {"step": step, "epoch": epoch, "lr": opt.param_groups[0]["lr"], **vals,
                       "sec_per_step": time.perf_counter() - t0, "sec_data": t_data}
                history.append(rec)
                if main:
                    if step % log_every == 0 or step == steps:
                        writer.writerow([rec[k] for k in LOG_COLUMNS])
                        log_file.flush()
                        if tb is not None:
                            for k in ("loss", "loss_occ", "loss_ori", "lr"):
                                tb.add_scalar(f"{stage}/{k}", rec[k], step)
                    if bar is not None:
                        bar.update(1)
                        bar.set_postfix(loss=f"{vals['loss']:.4f}", lr=f"{rec['lr']:.2e}")
                    if step % ckpt_every == 0 or step == steps:
                        save_checkpoint(ckpt_dir / f"step_{step:07d}.pt", model, opt, sched, step=step,
                                        epoch=step // steps_per_epoch, config=config.to_dict(),
                                        extra={"stage": stage}, scaler=scaler if use_amp else None)
                        _prune_old(ckpt_dir, keep_checkpoints)
                t_ready = time.perf_counter()
        weights = None
        if main:
            weights = export_weights(model, out_dir / f"irhairnet_{stage}.pt", fp16=True)
        dist_utils.barrier()
    finally:
        if bar is not None:
            bar.close()
        if log_file is not None:
            log_file.close()
        if tb is not None:
            tb.close()
    return {"model": model, "history": history, "step": step, "weights": weights}


@torch.no_grad()
def _sample_columns(s, grid: HairGrid):
    from .irhairnet import column_mask_for

    return column_mask_for(_t(s["mask_256"]) > 0, grid, occluder_depth=_t(s["bust_depth_256"]))


def evaluate_irhairnet(model: IRHairNet, dataset, grid: Optional[HairGrid] = None, *, fine: Optional[bool] = None,
                       device=None, max_samples: Optional[int] = None, chunk: Optional[int] = None,
                       threshold: Optional[float] = None, orientation_source: str = "gabor",
                       columns: bool = True, flip_average: bool = False, luminance_blur: float = 0.0) -> Dict:
    """Dense field metrics averaged over the dataset (GT ``occupancy``/``orientation`` at
    HairGrid x1). Returns ``{"coarse": {precision, recall, iou, orientation_l2},
    "fine": {...} (when evaluated), "n_samples"}``, plain floats. ``fine=None`` evaluates
    the fine module when the model has one and is in the fine stage. ``threshold``
    defaults to the model's calibrated ``occupancy_threshold``; ``columns`` restricts the
    prediction to the hair mask's voxel columns, as ``pipeline.job.run`` does; ``flip_average``
    averages with the mirrored inputs' prediction (``pipeline.run(flip_average=True)``);
    ``luminance_blur`` (px of the 512 luminance map, default 0 = off) blurs every sample's
    luminance input by that one Gaussian sigma and stretches it again
    (:func:`nets.luminance_aug.blur_luminance`), to see how much the fine module leans on
    strand texture that a photo's luminance lacks. The result records ``flip_average`` and
    ``luminance_blur``."""
    luminance_blur = float(luminance_blur)
    if not (math.isfinite(luminance_blur) and luminance_blur >= 0):
        raise ValueError(f"luminance_blur must be finite and >= 0, got {luminance_blur}")
    model = unwrap(model)
    threshold = float(model.occupancy_threshold if threshold is None else threshold)
    grid = grid or HairGrid.default()
    dev = torch.device(device) if device is not None else next(model.parameters()).device
    model.to(dev)
    if fine is None:
        fine = model.config.fine and model.stage == "fine"
    modes = [("coarse", False)] + ([("fine", True)] if fine else [])
    n = len(dataset) if max_samples is None else min(len(dataset), int(max_samples))
    if n == 0:
        raise ValueError("nothing to evaluate: the dataset is empty")
    sums = {m: {} for m, _ in modes}
    for i in range(n):
        s = dataset[i]
        gt_occ, gt_ori = _t(s["occupancy"]).to(dev), _t(s["orientation"]).to(dev).float()
        if tuple(gt_occ.shape) != grid.shape:
            raise ValueError(f"GT occupancy shape {tuple(gt_occ.shape)} does not match grid {grid.shape}")
        batch = {k: _t(v).unsqueeze(0) for k, v in s.items() if k in _MAP_KEYS}
        inputs = encode_sample(batch, orientation_source, fine=fine)
        if luminance_blur > 0 and "luminance" in inputs:
            lum = inputs["luminance"]
            inputs["luminance"] = blur_luminance(lum, luminance_hair_mask(batch["mask_256"], lum.shape[-1]),
                                                 luminance_blur)
        for name, use_fine in modes:
            occ, ori = predict_fields(model, inputs, grid, chunk=chunk, device=dev, fine=use_fine,
                                      mask_orientation=False, threshold=threshold,
                                      column_mask=_sample_columns(s, grid) if columns else None,
                                      flip_average=flip_average)
            m = field_metrics(occ, ori, gt_occ, gt_ori, threshold)
            for k, v in m.items():
                sums[name][k] = sums[name].get(k, 0.0) + v
    res = {name: {k: float(v / n) for k, v in d.items()} for name, d in sums.items()}
    res["n_samples"] = n
    res["flip_average"] = bool(flip_average)
    res["luminance_blur"] = luminance_blur
    return res


@torch.no_grad()
def calibrate_threshold(model: IRHairNet, dataset, grid: Optional[HairGrid] = None, *, device=None,
                        max_samples: int = 8, thresholds=None, orientation_source: str = "gabor",
                        chunk: Optional[int] = None, flip_average: bool = False) -> Dict:
    """Pick the occupancy threshold with the best mean IoU on ``dataset`` (training
    samples; the sampled-point loss does not give calibrated dense probabilities), for the
    probabilities ``pipeline.job.run`` thresholds (``flip_average``: mirrored-photo averaging).
    Sets ``model.occupancy_threshold`` and returns ``{"threshold", "iou", "table"}``."""
    from .metrics import occupancy_metrics

    model = unwrap(model)
    grid = grid or HairGrid.default()
    dev = torch.device(device) if device is not None else next(model.parameters()).device
    ts = [round(x, 3) for x in (thresholds if thresholds is not None else
                                [0.05 * k for k in range(1, 20)])]
    n = min(len(dataset), int(max_samples))
    if n == 0:
        raise ValueError("nothing to calibrate on: the dataset is empty")
    acc = {t: 0.0 for t in ts}
    prec = {t: 0.0 for t in ts}
    for i in range(n):
        s = dataset[i]
        gt = _t(s["occupancy"]).to(dev)
        batch = {k: _t(v).unsqueeze(0) for k, v in s.items() if k in _MAP_KEYS}
        inputs = encode_sample(batch, orientation_source, fine=model.uses_fine)
        occ, _ = predict_fields(model, inputs, grid, chunk=chunk, device=dev, mask_orientation=False,
                                threshold=0.5, column_mask=_sample_columns(s, grid),
                                flip_average=flip_average)
        for t in ts:
            m = occupancy_metrics(occ, gt, t)
            acc[t] += m["iou"] / n
            prec[t] += m["precision"] / n
    best = max(ts, key=lambda t: acc[t])
    model.occupancy_threshold = float(best)
    return {"threshold": float(best), "iou": acc[best], "flip_average": bool(flip_average),
            "table": [{"threshold": t, "iou": acc[t], "precision": prec[t]} for t in ts]}
