"""``hdhair train growingnet`` (CLI glue for nets.train_growingnet)."""
from __future__ import annotations

from pathlib import Path


class _StrandItems:
    """Training samples of a folder as GrowingNet items (strands + orientation field)."""

    def __init__(self, root, limit=None):
        from pipeline.dataset import HairDataset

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


def register(subparsers) -> None:
    """Add ``train growingnet``."""
    from pipeline.train_cli import _group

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
