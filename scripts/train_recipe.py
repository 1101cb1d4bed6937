"""The training recipe behind the shipped weights, in resumable, time-boxed stages.

Each stage fits a time-boxed call on a GPU box (``--time-limit``) and can be re-run: data
generation skips finished samples, training resumes from its latest checkpoint and stops
cleanly at ``--time-limit`` seconds (checkpoint + exported weights written).

    python scripts/train_recipe.py data    --out DATA --count 600 --seed 1000 --workers 14 --device cuda [--styles all --render photo]
    python scripts/train_recipe.py data    --out HELD --count 16  --seed 9000 --workers 14 --device cuda
    python scripts/train_recipe.py coarse  --data DATA --run RUN --time-limit 480 --batch 4 --preload [--init weights/irhairnet.pt]
    python scripts/train_recipe.py fine    --data DATA --run RUN --time-limit 240 --batch 4 --preload
    python scripts/train_recipe.py growing --data DATA --run RUN --time-limit 240
    python scripts/train_recipe.py calibrate --data DATA --run RUN --which fine
    python scripts/train_recipe.py eval    --data HELD --run RUN --json RUN/eval.json
    python scripts/train_recipe.py export  --run RUN --out weights

The CPU variant (``--config tiny``, small counts) runs the same code; CI exercises it
for a few steps in ``tests/test_train_recipe.py``.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: Sample keys IRHairNet training reads (the dense fields are not needed there).
IRHAIRNET_KEYS = ("mask_256", "gabor_theta_256", "dir2d_256", "bust_depth_256", "depth_256",
                  "luminance_512", "points", "points_occ", "points_ori")


def _data_worker(args_tuple):
    out, count, seed, shard, n, n_strands, device, deadline, light, styles, render = args_tuple
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import cv2
    import torch

    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    from pipeline.data.dataset import build_dataset

    build_dataset(out, count, seed=seed, shard=(shard, n), progress=False, n_strands=n_strands,
                  device=device, deadline=deadline, light=light, styles=styles, render=render)


def cmd_data(a) -> None:
    """Build ``--count`` samples with ``--workers`` processes (each a shard); with
    ``--time-limit`` no sample is started after that many seconds (re-run to resume)."""
    import multiprocessing as mp

    from pipeline.cli.synth import parse_styles

    try:  # before anything is written: a bad name is one clear error
        styles = parse_styles(a.styles)
    except ValueError as e:
        raise SystemExit(f"train_recipe data: {e}") from None
    Path(a.out).mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    n_before = len(list(Path(a.out).glob("sample_*.npz")))
    deadline = None if a.time_limit is None else t0 + float(a.time_limit)
    jobs = [(a.out, a.count, a.seed, i, a.workers, a.n_strands, a.device, deadline, a.light, styles, a.render)
            for i in range(a.workers)]
    ctx = mp.get_context("spawn")
    with ctx.Pool(a.workers) as pool:
        pool.map(_data_worker, jobs)
    n = len(list(Path(a.out).glob("sample_*.npz")))
    dt = time.time() - t0
    print(json.dumps({"stage": "data", "samples": n, "of": a.count, "built_now": n - n_before,
                      "seconds": round(dt, 1),
                      "samples_per_minute": round(60 * (n - n_before) / max(dt, 1e-9), 1)}))


def _time_boxed(train_chunk, current_step, chunk, time_limit, max_steps):
    """Call ``train_chunk(target_step)`` in chunks until the time or step budget ends.
    The first chunk always runs; a later one only when 1.3 times the last chunk's time is
    left. Returns ``(step, stopped_by)``, ``stopped_by`` "max-steps" or "time-limit"."""
    t0 = time.time()
    step = current_step
    per_chunk = None
    while step < max_steps:
        left = time_limit - (time.time() - t0)
        if per_chunk is not None and left < 1.3 * per_chunk:
            return step, "time-limit"
        target = min(max_steps, step + chunk)
        c0 = time.time()
        step = train_chunk(target)
        per_chunk = time.time() - c0
    return step, "max-steps"


def _latest_step(ckpt_dir: Path) -> int:
    from nets.checkpoint import latest_checkpoint, load_checkpoint

    p = latest_checkpoint(ckpt_dir) if ckpt_dir.is_dir() else None
    return int(load_checkpoint(p)["step"]) if p is not None else 0


def cmd_irhairnet(a, stage: str) -> None:
    from nets.irhairnet import IRHairNetConfig
    from nets.train_irhairnet import train_irhairnet
    from pipeline.data.dataset import HairDataset

    run = Path(a.run)
    run.mkdir(parents=True, exist_ok=True)
    step0 = _latest_step(run / f"checkpoints_{stage}")
    cfg = IRHairNetConfig.preset(a.config, vifu=not a.no_vifu)
    log = []
    cache = {} if a.preload else None  # kept across chunks: each sample is read once

    def chunk(target):
        ds = HairDataset(a.data, keys=IRHAIRNET_KEYS, cache=cache)  # re-listed: samples still being built join
        if cache is not None:
            t_load = time.time()
            held = ds.preload(threads=max(1, a.workers))
            print(json.dumps({"stage": "preload", "samples": len(ds), "megabytes": round(held / 1e6, 1),
                              "seconds": round(time.time() - t_load, 1)}), flush=True)
        res = train_irhairnet(ds, run, config=cfg, stage=stage, steps=target, batch_size=a.batch,
                              lr=a.lr, lr_decay_every=a.lr_decay_every, device=a.device, resume=True,
                              log_every=10, ckpt_every=10 ** 9,
                              num_workers=0 if cache is not None else a.workers,
                              n_points=a.points, progress=False, init_weights=a.init,
                              luminance_blur=getattr(a, "luminance_blur", 0.0))
        if res["history"]:
            log.append(res["history"][-1])
        return res["step"]

    t0 = time.time()
    step, stopped_by = _time_boxed(chunk, step0, a.chunk, a.time_limit, a.max_steps)
    print(json.dumps({"stage": stage, "from_step": step0, "to_step": step, "stopped_by": stopped_by,
                      "seconds": round(time.time() - t0, 1), "last": log[-1] if log else None}))


def cmd_growing(a) -> None:
    from nets.train_growingnet import train_growingnet
    from pipeline.cli.train import _StrandItems

    items = _StrandItems(a.data, a.max_samples)
    run = Path(a.run) / "growingnet"
    t0 = time.time()
    step0 = _latest_step(run)

    def chunk(target):
        train_growingnet(items, run, local_size=a.local_size, overlap=True, step_size=1.0, steps=target,
                         batch_points=a.batch_points, lr=a.lr, lr_decay_every=a.lr_decay_every,
                         device=a.device, resume=True, log_every=50, ckpt_every=10 ** 9, progress=False)
        return target

    step, stopped_by = _time_boxed(chunk, step0, a.chunk, a.time_limit, a.max_steps)
    print(json.dumps({"stage": "growing", "from_step": step0, "to_step": step, "stopped_by": stopped_by,
                      "seconds": round(time.time() - t0, 1)}))


def cmd_eval(a) -> None:
    import torch

    from nets.irhairnet import load_irhairnet
    from nets.train_irhairnet import evaluate_irhairnet
    from pipeline.data.dataset import HairDataset

    run = Path(a.run)
    dev = a.device or ("cuda" if torch.cuda.is_available() else "cpu")
    ds = HairDataset(a.data)
    res = {}
    for name in ("irhairnet_coarse.pt", "irhairnet_fine.pt"):
        p = run / name
        if p.is_file():
            m = load_irhairnet(p, dev)
            for fine in ((False, True) if name.endswith("fine.pt") else (False,)):
                res[f"{name[:-3]}{'_with_fine' if fine else ''}"] = evaluate_irhairnet(
                    m, ds, fine=fine, max_samples=a.max_samples, device=dev)
    text = json.dumps(res, indent=2)
    if a.json:
        from pipeline.io.atomic import atomic_write

        with atomic_write(a.json, "w") as f:
            f.write(text + "\n")
    print(text)


def cmd_calibrate(a) -> None:
    """Choose the occupancy threshold (best IoU on training samples) and store it in the
    exported weights ``RUN/irhairnet_<stage>.pt``."""
    import torch

    from nets.irhairnet import export_weights, load_irhairnet
    from nets.train_irhairnet import calibrate_threshold
    from pipeline.data.dataset import HairDataset

    dev = a.device or ("cuda" if torch.cuda.is_available() else "cpu")
    path = Path(a.run) / f"irhairnet_{a.which}.pt"
    model = load_irhairnet(path, dev)
    ds = HairDataset(a.data, keys=IRHAIRNET_KEYS + ("occupancy",))
    res = calibrate_threshold(model, ds, device=dev, max_samples=a.max_samples,
                              flip_average=a.flip_average)
    export_weights(model, path, fp16=True)
    print(json.dumps({"stage": "calibrate", "weights": str(path), **res}))


def cmd_export(a) -> None:
    """Copy the trained weights to ``--out`` under the names ``pipeline.job.run`` loads."""
    run, out = Path(a.run), Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    src = run / "irhairnet_fine.pt"
    if not src.is_file():
        src = run / "irhairnet_coarse.pt"
    pairs = [(src, out / "irhairnet.pt"), (run / "growingnet" / "growingnet.pt", out / "growingnet.pt")]
    for s, d in pairs:
        if not s.is_file():
            raise SystemExit(f"missing {s}")
        tmp = d.with_suffix(".tmp")
        shutil.copyfile(s, tmp)
        os.replace(tmp, d)
        print(f"{s} -> {d} ({d.stat().st_size / 1e6:.1f} MB)")


def main(argv=None) -> int:
    from pipeline.paths import WEIGHTS_DIR

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="stage", required=True)
    d = sub.add_parser("data")
    d.add_argument("--out", required=True)
    d.add_argument("--count", type=int, required=True)
    d.add_argument("--seed", type=int, default=1000)
    d.add_argument("--workers", type=int, default=2)
    d.add_argument("--n-strands", type=int, default=10000)
    d.add_argument("--device", default=None)
    d.add_argument("--time-limit", type=float, default=None,
                   help="seconds after which no new sample is started")
    from pipeline.data.dataset import LIGHT_MODES, RENDER_MODES

    d.add_argument("--light", choices=LIGHT_MODES, default="fixed",
                   help="render light: fixed (dataset version 3) or random per sample "
                        "(pipeline.data.dataset.draw_light)")
    d.add_argument("--styles", default="base",
                   help="style families, sample k gets styles[k %% len]: base (the 7 of dataset version 3), "
                        "all (the 12), or a comma list (as `hdhair synth --styles`)")
    d.add_argument("--render", choices=RENDER_MODES, default="plain",
                   help="plain (dataset version 3) or photo (photo-like renders, pipeline.data.synth_render)")
    for name in ("coarse", "fine"):
        t = sub.add_parser(name)
        t.add_argument("--data", required=True)
        t.add_argument("--run", required=True)
        t.add_argument("--config", default="full", choices=("tiny", "small", "full"))
        t.add_argument("--batch", type=int, default=4)
        t.add_argument("--points", type=int, default=8192)
        t.add_argument("--lr", type=float, default=1e-4)
        t.add_argument("--lr-decay-every", type=int, default=1500)
        t.add_argument("--time-limit", type=float, default=480,
                       help="seconds (default 480, one device call); the first chunk always runs, a "
                            "later one only if it fits; the output's stopped_by says which budget ended")
        t.add_argument("--max-steps", type=int, default=100000)
        t.add_argument("--chunk", type=int, default=200)
        t.add_argument("--workers", type=int, default=6,
                       help="data-loader processes (with --preload: threads that read the samples)")
        t.add_argument("--preload", action="store_true",
                       help="hold the samples in memory (read once, by --workers threads) and train "
                            "with no loader processes: on the H100 the steps ran 0.08 s while the "
                            "loader processes were idle and about 0.18 s while they were reading")
        t.add_argument("--device", default=None)
        t.add_argument("--no-vifu", action="store_true",
                       help="the paper's w/o-VIFu ablation: a plain bridge that ignores depth")
        t.add_argument("--init", default=None,
                       help="exported IRHairNet weights to start from when RUN has no checkpoint "
                            "yet (e.g. continue the shipped weights on a fresh machine)")
        if name == "fine":
            t.add_argument("--luminance-blur", type=float, default=0.0, metavar="SIGMA",
                           help="blur each sample's luminance input by a Gaussian sigma drawn in "
                                "[0, SIGMA] px of the 512 map (nets.luminance_aug; default 0, off): "
                                "the example photo shows no single strands, training renders do")
    g = sub.add_parser("growing")
    g.add_argument("--data", required=True)
    g.add_argument("--run", required=True)
    g.add_argument("--local-size", type=int, default=8)
    g.add_argument("--batch-points", type=int, default=8192)
    g.add_argument("--lr", type=float, default=1e-3)
    g.add_argument("--lr-decay-every", type=int, default=3000)
    g.add_argument("--time-limit", type=float, default=240)
    g.add_argument("--max-steps", type=int, default=100000)
    g.add_argument("--chunk", type=int, default=500)
    g.add_argument("--max-samples", type=int, default=None)
    g.add_argument("--device", default=None)
    e = sub.add_parser("eval")
    e.add_argument("--data", required=True)
    e.add_argument("--run", required=True)
    e.add_argument("--json", default=None)
    e.add_argument("--max-samples", type=int, default=None)
    e.add_argument("--device", default=None)
    c = sub.add_parser("calibrate")
    c.add_argument("--data", required=True)
    c.add_argument("--run", required=True)
    c.add_argument("--which", default="fine", choices=("coarse", "fine"))
    c.add_argument("--max-samples", type=int, default=6)
    c.add_argument("--device", default=None)
    c.add_argument("--flip-average", action="store_true",
                   help="calibrate mirrored-photo-averaged probabilities (pipeline.job.run --flip-average)")
    x = sub.add_parser("export")
    x.add_argument("--run", required=True)
    x.add_argument("--out", default=str(WEIGHTS_DIR))
    a = p.parse_args(argv)
    if getattr(a, "time_limit", None) is not None and not a.time_limit > 0:
        p.error(f"--time-limit must be > 0 seconds, got {a.time_limit}")
    if a.stage == "data":
        cmd_data(a)
    elif a.stage in ("coarse", "fine"):
        cmd_irhairnet(a, a.stage)
    elif a.stage == "growing":
        cmd_growing(a)
    elif a.stage == "eval":
        cmd_eval(a)
    elif a.stage == "calibrate":
        cmd_calibrate(a)
    else:
        cmd_export(a)
    return 0


if __name__ == "__main__":
    sys.exit(main())
