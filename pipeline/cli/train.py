"""``hdhair train ...`` and ``hdhair eval ...``: the trainers of ``nets`` on the command line
(IRHairNet, GrowingNet, the hair segmenter). ``register(subparsers)`` adds the ``train`` and ``eval`` groups.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

__all__ = ["register"]


def _group(subparsers, name: str, help_text: str):
    """The sub-command action of the ``name`` parser (created when missing)."""
    parser = subparsers.choices.get(name)
    if parser is None:
        parser = subparsers.add_parser(name, help=help_text, description=help_text)
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action
    return parser.add_subparsers(dest=f"{name}_target", metavar="TARGET", parser_class=type(parser))


def _dataset(path):
    from pipeline.data.dataset import HairDataset  # lazy: the dataset pulls in the data tooling

    if not Path(path).is_dir():
        raise ValueError(f"--data {path}: not a folder")
    return HairDataset(path)


def _cmd_train(args) -> int:
    from nets.irhairnet import IRHairNetConfig
    from nets.train_irhairnet import train_irhairnet

    ds = _dataset(args.data)
    res = train_irhairnet(ds, args.out, config=IRHairNetConfig.preset(args.config, vifu=not args.no_vifu),
                          stage=args.stage,
                          steps=args.steps, batch_size=args.batch, lr=args.lr, device=args.device,
                          resume=args.resume, init_weights=args.init, n_points=args.points,
                          num_workers=args.workers, log_every=args.log_every, ckpt_every=args.ckpt_every,
                          lr_decay_every=args.lr_decay_every, luminance_blur=args.luminance_blur)
    if res["weights"] is not None:
        last = res["history"][-1]["loss"] if res["history"] else float("nan")
        print(f"trained IRHairNet ({args.stage}) to step {res['step']}, last loss {last:.5f}; "
              f"weights: {res['weights']}")
    return 0


def _cmd_eval(args) -> int:
    import torch

    from nets.irhairnet import load_irhairnet
    from nets.train_irhairnet import evaluate_irhairnet

    device = args.device or ("cuda" if torch.cuda.is_available() else "cpu")
    model = load_irhairnet(args.weights, device)
    res = evaluate_irhairnet(model, _dataset(args.data), max_samples=args.max_samples, device=device,
                             flip_average=args.flip_average, luminance_blur=args.luminance_blur)
    if args.json:
        _write_json_file(args.json, res)
    print(json.dumps(res, indent=2))
    return 0


def _register_irhairnet(subparsers) -> None:
    """Add ``train irhairnet`` and ``eval irhairnet``."""
    t = _group(subparsers, "train", "train a network").add_parser(
        "irhairnet", help="train IRHairNet (coarse, then fine)",
        description="Train IRHairNet on a folder of training samples (pipeline.data.dataset). "
                    "Resumes from OUT/checkpoints_<stage>/ with --resume.")
    t.add_argument("--data", required=True, help="folder of sample_*.npz files")
    t.add_argument("--out", required=True, help="output folder (checkpoints, log, weights)")
    t.add_argument("--stage", choices=("coarse", "fine"), default="coarse")
    t.add_argument("--steps", type=int, default=1000)
    t.add_argument("--batch", type=int, default=1)
    t.add_argument("--config", choices=("tiny", "small", "full"), default="full")
    t.add_argument("--no-vifu", action="store_true",
                   help="the paper's w/o-VIFu ablation: a plain bridge that ignores depth")
    t.add_argument("--device", default=None, help="cpu or cuda (default: cuda when available)")
    t.add_argument("--resume", action="store_true", help="continue from the latest checkpoint")
    t.add_argument("--init", default=None, help="weights to start from (fine stage: the coarse weights; "
                                                "default OUT/irhairnet_coarse.pt)")
    t.add_argument("--lr", type=float, default=1e-4)
    t.add_argument("--lr-decay-every", type=int, default=None, help="steps between lr halvings "
                                                                    "(default 20 epochs)")
    t.add_argument("--points", type=int, default=8192, help="query points per sample per step")
    t.add_argument("--workers", type=int, default=0, help="DataLoader workers")
    t.add_argument("--log-every", type=int, default=10)
    t.add_argument("--ckpt-every", type=int, default=500)
    t.add_argument("--luminance-blur", type=float, default=0.0, metavar="SIGMA",
                   help="fine stage: blur each sample's luminance input by a Gaussian sigma drawn in "
                        "[0, SIGMA] px of the 512 map (default 0, off; nets.luminance_aug)")
    t.set_defaults(func=_cmd_train)

    e = _group(subparsers, "eval", "evaluate a network").add_parser(
        "irhairnet", help="occupancy precision/recall/IoU and orientation L2 of IRHairNet",
        description="Dense field metrics of IRHairNet weights on a folder of samples.")
    e.add_argument("--data", required=True, help="folder of sample_*.npz files")
    e.add_argument("--weights", required=True, help="exported IRHairNet weights (.pt)")
    e.add_argument("--json", default=None, help="also write the metrics to this JSON file")
    e.add_argument("--device", default=None)
    e.add_argument("--max-samples", type=int, default=None)
    e.add_argument("--flip-average", action="store_true",
                   help="average each prediction with the mirrored inputs' (pipeline.job.run --flip-average)")
    e.add_argument("--luminance-blur", type=float, default=0.0, metavar="SIGMA",
                   help="blur every sample's luminance input by this Gaussian sigma (px of the 512 map) "
                        "before predicting: how much the fine module leans on strand texture (default 0)")
    e.set_defaults(func=_cmd_eval)


class _StrandItems:
    """Training samples of a folder as GrowingNet items (strands + orientation field)."""

    def __init__(self, root, limit=None):
        from pipeline.data.dataset import HairDataset

        self.ds = HairDataset(root, keys=("orientation",))
        self.files = self.ds.files[:limit] if limit else self.ds.files

    def __len__(self):
        return len(self.files)

    def __getitem__(self, i):
        import numpy as np

        with np.load(self.files[i], allow_pickle=False) as z:
            return {"strands_points": z["strands_points"], "strands_offsets": z["strands_offsets"],
                    "orientation": z["orientation"].astype(np.float32)}


def _cmd_train_growingnet(args) -> int:
    from nets.train_growingnet import train_growingnet

    if not Path(args.data).is_dir():
        raise ValueError(f"--data {args.data}: not a folder")
    items = _StrandItems(args.data, args.max_samples)
    if len(items) == 0:
        raise ValueError(f"--data {args.data}: no sample_*.npz files")
    train_growingnet(items, args.out, local_size=args.local_size, overlap=not args.no_overlap,
                     step_size=args.step_size, steps=args.steps, batch_points=args.batch_points,
                     lr=args.lr, device=args.device, resume=args.resume, log_every=args.log_every,
                     ckpt_every=args.ckpt_every)
    print(f"trained GrowingNet (local size {args.local_size}) to step {args.steps}; "
          f"weights: {Path(args.out) / 'growingnet.pt'}")
    return 0


def _register_growingnet(subparsers) -> None:
    """Add ``train growingnet``."""
    t = _group(subparsers, "train", "train a network").add_parser(
        "growingnet", help="train GrowingNet on the strands of training samples",
        description="Train GrowingNet (next/previous point L1) from the strands and orientation "
                    "fields of a folder of training samples. Resumes from OUT/latest.pt with --resume.")
    t.add_argument("--data", required=True, help="folder of sample_*.npz files")
    t.add_argument("--out", required=True, help="output folder (checkpoints, log, growingnet.pt)")
    t.add_argument("--steps", type=int, default=20000)
    t.add_argument("--local-size", type=int, default=8, choices=(4, 8, 16, 32))
    t.add_argument("--no-overlap", action="store_true", help="train without overlapping patches")
    t.add_argument("--step-size", type=float, default=1.0, help="growth step in voxels")
    t.add_argument("--batch-points", type=int, default=4096)
    t.add_argument("--lr", type=float, default=1e-4)
    t.add_argument("--device", default=None)
    t.add_argument("--resume", action="store_true")
    t.add_argument("--max-samples", type=int, default=None)
    t.add_argument("--log-every", type=int, default=100)
    t.add_argument("--ckpt-every", type=int, default=1000)
    t.set_defaults(func=_cmd_train_growingnet)


def _write_json_file(path, obj) -> None:
    from pipeline.io.atomic import atomic_write

    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(out, "w") as f:
        f.write(json.dumps(obj, indent=2, allow_nan=False) + "\n")


def _cmd_train_hairseg(args) -> int:
    from nets.hairseg import HairSegConfig
    from nets.train_hairseg import train_hairseg

    if not Path(args.data).exists():
        raise ValueError(f"--data {args.data}: no such folder or file")
    config = HairSegConfig.preset(args.config)
    res = train_hairseg(args.data, args.out, steps=args.steps, time_limit_s=args.time_limit,
                        batch_size=args.batch, lr=args.lr, device=args.device, resume=args.resume,
                        size=args.size, config=config, log_every=args.log_every, ckpt_every=args.ckpt_every,
                        num_workers=args.workers, seed=args.seed, schedule=args.schedule,
                        warmup=args.warmup, init=args.init, balance=args.balance, augment=args.augment,
                        eval_every=args.eval_every, val_every=args.val_every)
    print(f"trained the hair segmenter to step {res['step']} (stopped by {res['stopped']}; best held-out "
          f"IoU {res['best_val_iou']:.4f}); weights: {res['weights']}")
    return 0


def _cmd_eval_hairseg(args) -> int:
    from nets.hairseg import MIN_PART, load_hairseg
    from nets.train_hairseg import evaluate_hairseg
    from pipeline.paths import HAIRSEG_WEIGHTS

    if not Path(args.data).exists():
        raise ValueError(f"--data {args.data}: no such folder or file")
    try:
        model = load_hairseg(args.weights or HAIRSEG_WEIGHTS, args.device or "cpu")
    except FileNotFoundError as e:
        raise ValueError(str(e)) from None
    min_part = MIN_PART if args.min_part is None else args.min_part
    res = evaluate_hairseg(model, args.data, split=args.split, device=args.device or "cpu", flip=args.flip,
                           min_part=min_part)
    res["weights"] = str(args.weights or HAIRSEG_WEIGHTS)
    res["data"] = str(args.data)
    if args.json:
        _write_json_file(args.json, res)
    print(json.dumps(res, indent=2))
    return 0


def _register_hairseg(subparsers) -> None:
    """Add ``train hairseg`` and ``eval hairseg``."""
    t = _group(subparsers, "train", "train a network").add_parser(
        "hairseg", help="train the hair segmenter on photos with hair masks",
        description="Train the hair segmenter (nets.hairseg) on NAME.jpg + NAME_hair.png pairs (a folder "
                    "tree with */train splits, one split folder, or a packed .npz). Resumable with --resume "
                    "(OUT/checkpoints/latest.pt); stops at --steps or after --time-limit seconds.")
    t.add_argument("--data", required=True, help="photos with hair masks (folder tree, split folder or .npz)")
    t.add_argument("--out", required=True, help="output folder (checkpoints, log.csv, hairseg.pt)")
    t.add_argument("--steps", type=int, default=20000, help="total optimizer steps (default 20000)")
    t.add_argument("--time-limit", type=float, default=None, metavar="S", help="stop after S seconds")
    t.add_argument("--batch", type=int, default=32)
    t.add_argument("--lr", type=float, default=2e-3)
    t.add_argument("--size", type=int, default=None, help="network input px (multiple of 32)")
    t.add_argument("--config", choices=("full", "wide", "tiny"), default="wide")
    t.add_argument("--device", default=None, help="cpu or cuda (default: cuda when available)")
    t.add_argument("--resume", action="store_true", help="continue from the latest checkpoint")
    t.add_argument("--workers", type=int, default=0, help="DataLoader workers")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--log-every", type=int, default=50)
    t.add_argument("--ckpt-every", type=int, default=1000)
    t.add_argument("--schedule", choices=("steps", "time"), default="steps",
                   help="cosine learning rate over --steps, or over --time-limit (one time-boxed run)")
    t.add_argument("--warmup", type=int, default=None, help="warm-up steps (default min(500, steps/10))")
    t.add_argument("--init", default=None, metavar="WEIGHTS",
                   help="fine-tune from exported hairseg weights (e.g. weights/hairseg.pt); fresh runs only")
    t.add_argument("--balance", type=float, default=0.0,
                   help="source weighting: 0 draws every source folder equally often, 1 every photo (default 0)")
    t.add_argument("--augment", choices=("full", "light", "none"), default="full",
                   help="augmentation strength (light: near the letterbox fit, for a last fine-tuning phase)")
    t.add_argument("--eval-every", type=int, default=1000, help="score the held-out photos every N steps")
    t.add_argument("--val-every", type=int, default=20,
                   help="hold out every N-th photo for that score (default 20; 0 holds out none)")
    t.set_defaults(func=_cmd_train_hairseg)

    e = _group(subparsers, "eval", "evaluate a network").add_parser(
        "hairseg", help="hair IoU / precision / recall of the segmenter",
        description="Mean hair IoU, precision and recall of segmenter weights on photos with hair masks, "
                    "each scored in the photo's own pixels.")
    e.add_argument("--data", required=True, help="photos with hair masks (folder tree, split folder or .npz)")
    e.add_argument("--split", default="test", help="split folder name inside a tree (default test)")
    e.add_argument("--weights", default=None, help="hairseg weights (default: weights/hairseg.pt)")
    e.add_argument("--json", default=None, help="also write the metrics to this JSON file")
    e.add_argument("--device", default=None)
    e.add_argument("--flip", action="store_true", help="average with the mirrored photo's prediction")
    e.add_argument("--min-part", type=float, default=None,
                   help="drop hair parts smaller than this fraction of the photo (default: nets.hairseg.MIN_PART; "
                        "0 keeps every part)")
    e.set_defaults(func=_cmd_eval_hairseg)


def register(subparsers) -> None:
    """Add the ``train`` and ``eval`` groups and every trainer's commands."""
    _register_irhairnet(subparsers)
    _register_growingnet(subparsers)
    _register_hairseg(subparsers)
