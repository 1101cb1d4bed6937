"""IRHairNet benchmark: full-resolution forward time and peak memory, training step time.

    python bench/bench_irhairnet.py --device cpu|cuda --json FILE [--config full|small|tiny] [--runs 3]

Measures, in one process, medians of ``--runs`` runs after a warm-up:
- ``encode``: the coarse U-Net (+ hourglass) forward on one 256/512 input;
- ``dense_x1``: ``predict_fields`` over all 96x128x128 voxel centres, and the same
  restricted to the voxel columns of a realistic hair mask (what ``pipeline.job.run`` does);
- ``train_step``: one optimizer step (coarse stage, batch 1, 8192 query points; AMP on CUDA)
  per sample;
and peak memory (CUDA: ``torch.cuda.max_memory_allocated``; CPU: the process's max RSS).
"""
from __future__ import annotations

import argparse
import json
import platform
import resource
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from kernels.grid import HairGrid  # noqa: E402
from nets.irhairnet import IRHairNet, IRHairNetConfig, column_mask_for, encode_inputs, predict_fields  # noqa: E402
from nets.losses import irhairnet_loss  # noqa: E402


def _sync(dev):
    if dev.type == "cuda":
        torch.cuda.synchronize(dev)


def _timed(fn, dev, runs):
    fn()
    _sync(dev)
    out = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        _sync(dev)
        out.append(time.perf_counter() - t0)
    return {"median_s": statistics.median(out), "runs_s": out}


def _peak(dev):
    if dev.type == "cuda":
        return torch.cuda.max_memory_allocated(dev) / 2 ** 20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def synthetic_inputs(dev, seed=0):
    """A head-sized blob of orientation inside a round hair mask, plus a bust depth map."""
    g = torch.Generator().manual_seed(seed)
    yy, xx = torch.meshgrid(torch.arange(256.0), torch.arange(256.0), indexing="ij")
    mask = ((xx - 128) ** 2 / 40 ** 2 + (yy - 70) ** 2 / 45 ** 2) < 1
    ang = torch.atan2(yy - 70, xx - 128) + 0.3 * torch.randn(256, 256, generator=g)
    d = torch.stack([torch.cos(ang), torch.sin(ang)], -1) * mask[..., None]
    bust = torch.full((256, 256), 96.0)
    bust[150:, 60:196] = 40.0
    lum = torch.rand(512, 512, generator=g)
    ins = encode_inputs(d, bust, mask=mask, luminance=lum)
    return {k: v.to(dev) for k, v in ins.items()}, mask


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--json", default=None)
    ap.add_argument("--config", default="full", choices=("full", "small", "tiny"))
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--skip-dense", action="store_true", help="skip the all-voxel prediction (slow on CPU)")
    a = ap.parse_args(argv)
    dev = torch.device(a.device)
    torch.manual_seed(0)
    cfg = IRHairNetConfig.preset(a.config)
    model = IRHairNet(cfg).to(dev).eval()
    grid = HairGrid.default()
    ins, mask = synthetic_inputs(dev)
    cols = column_mask_for(mask, grid)
    res = {"device": str(dev), "device_name": torch.cuda.get_device_name(dev) if dev.type == "cuda" else platform.processor() or platform.machine(),
           "torch": torch.__version__, "config": a.config,
           "parameters_M": sum(p.numel() for p in model.parameters()) / 1e6,
           "grid": list(grid.shape), "mask_columns": int(cols.sum())}
    with torch.no_grad():
        res["encode"] = _timed(lambda: model.encode(ins), dev, a.runs)
        res["dense_x1_masked_columns"] = _timed(
            lambda: predict_fields(model, ins, grid, device=dev, column_mask=cols), dev, a.runs)
        if not a.skip_dense:
            res["dense_x1_all_voxels"] = _timed(lambda: predict_fields(model, ins, grid, device=dev), dev,
                                                max(1, a.runs // 2))
    res["peak_memory_inference_MiB"] = _peak(dev)
    # training step (coarse stage)
    model.train()
    model.set_stage("coarse")
    opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=1e-4)
    use_amp = dev.type == "cuda"
    scaler = torch.amp.GradScaler("cuda", enabled=use_amp)
    pts = (grid.origin + torch.rand(1, 8192, 3, dtype=torch.float64).numpy() * grid.extent)
    pts = torch.as_tensor(pts, dtype=torch.float32, device=dev)
    occ = (torch.rand(1, 8192, device=dev) > 0.7).float()
    ori = torch.nn.functional.normalize(torch.randn(1, 8192, 3, device=dev), dim=-1)
    depth = torch.full((1, 256, 256), 60.0, device=dev)

    def step():
        with torch.autocast("cuda", dtype=torch.float16, enabled=use_amp):
            out = model(ins, pts)
        loss = irhairnet_loss(out, pts, occ, ori, depth, grid)["loss"]
        opt.zero_grad(set_to_none=True)
        scaler.scale(loss).backward()
        scaler.step(opt)
        scaler.update()

    if dev.type == "cuda":
        torch.cuda.reset_peak_memory_stats(dev)
    res["train_step_per_sample"] = _timed(step, dev, a.runs)
    res["peak_memory_train_MiB"] = _peak(dev)
    text = json.dumps(res, indent=2)
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
