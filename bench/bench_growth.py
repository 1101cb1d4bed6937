"""Strand growth benchmark (project issue 8): Warp tracer vs GrowingNet, as in the paper's
efficiency experiment (NeuralHDHair Table: traditional 10.57 s, GrowingNet 1.21 s,
GrowingNet w/o overlap 0.25 s; local sizes 4/8/16/32: 5.75/1.21/1.13/1.04 s, 10k strands).

    python bench/bench_growth.py --device cpu|cuda --json FILE [--quick] [--markdown FILE]
        [--counts 10000,50000,100000] [--runs 5] [--weights DIR] [--growers tracer,gn8,...]
        [--train-seconds S] [--save-trained FILE]

Fields: (a) a procedural hairstyle (fixed style and seed), voxelized and hole-filled;
(b) when ``DIR/irhairnet.pt`` exists, the fields IRHairNet predicts from that sample's
rendered inputs (``pipeline.data.dataset.build_sample`` without augmentation), thresholded at
the weights' calibrated ``occupancy_threshold`` as in ``pipeline.job.run`` (before GPU run 6
the bench used 0.5, so older tables count a few more voxels). On each field and
for each strand count, every grower starts from the same random occupied seeds
(``kernels.sampling.random_occupied_seeds``) and grows ``--steps`` steps of 1 voxel each
way; timings are one warm-up round then the median of ``--runs`` rounds in this process,
interleaved (each round runs every grower once, so load changes hit all growers alike;
CUDA is synchronised before every timer read).

Growers: the Warp tracer (``kernels.trace.trace_strands``, default rule with the
GrowingNet step: 1 voxel, ``--steps`` steps each way), GrowingNet local size 8 with and
without overlap, and local sizes 4, 16, 32 (with overlap). Trained weights are the
``growingnet*.pt`` files in ``DIR`` (matched by their config); configurations without
weights are timed with randomly initialised models (``"trained": false``). If no trained
local-size-8 overlapping model exists, one is trained here for ``--train-seconds`` on the
benchmark's own synthetic sample (``"trained_in_bench": true``). Fidelity (strand
precision / recall / F1, ``pipeline.metrics.strands.strand_fidelity``) against the sample's
ground-truth strands and against the traced strands is computed for trained growers (and
the tracer) at one strand count (``--fidelity-count``, default the first count).

Caveat: growth stops where a strand leaves the occupancy, so the work done (and the time)
depends on how long strands survive (random weights give short strands): the JSON records
the output points per grower, and a ``fixed_work`` timing per GrowingNet (encode + tables
+ ``2 x steps`` decodes of all seeds, every strand alive) that does not depend on the
weights.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import statistics
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
os.environ.setdefault("WARP_CACHE_PATH", str(ROOT / ".warp-cache"))
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import torch  # noqa: E402
import warp as wp  # noqa: E402

from bench.common import comma_list, cpu_model  # noqa: E402
from kernels.fill import fill_holes  # noqa: E402
from kernels.grid import HairGrid  # noqa: E402
from kernels.interop import init as warp_init  # noqa: E402
from kernels.sampling import random_occupied_seeds  # noqa: E402
from kernels.strands import Strands  # noqa: E402
from kernels.trace import trace_strands  # noqa: E402
from kernels.voxelize import voxelize  # noqa: E402
from nets.growingnet import GrowingNet, load_growingnet  # noqa: E402
from pipeline.data.synth import STYLES, generate  # noqa: E402
from pipeline.metrics.strands import strand_fidelity  # noqa: E402
from pipeline.paths import WEIGHTS_DIR  # noqa: E402

#: paper timings in seconds (10,000 strands, their GPU); key -> seconds
PAPER_SECONDS = {"tracer": 10.57, "gn8": 1.21, "gn8_no_overlap": 0.25,
                 "gn4": 5.75, "gn16": 1.13, "gn32": 1.04}
#: key -> (label, local_size, overlap); local_size None = the Warp tracer
GROWERS = {
    "tracer": ("Warp tracer (traditional)", None, None),
    "gn8": ("GrowingNet (local 8, overlap)", 8, True),
    "gn8_no_overlap": ("GrowingNet w/o overlap (local 8)", 8, False),
    "gn4": ("GrowingNet local 4", 4, True),
    "gn16": ("GrowingNet local 16", 16, True),
    "gn32": ("GrowingNet local 32", 32, True),
}
FIDELITY_KEY = "3mm_30deg"  # the F1 shown in the table (all thresholds are in the JSON)
QUICK = dict(n_strands=300, points_per_strand=40, counts=[64], runs=1, steps=12, train_seconds=0.0,
             train_steps_min=2, batch_points=256, n_orient=32)
FULL = dict(n_strands=10000, points_per_strand=100, counts=[10000, 50000, 100000], runs=5, steps=100,
            train_seconds=240.0, train_steps_min=5, batch_points=2048, n_orient=180)
MAX_COUNT = 1_000_000


# ----------------------------------------------------------------------------- environment

def environment(device: torch.device) -> dict:
    """Versions and hardware of this run."""
    env = {"device": str(device), "torch": torch.__version__, "warp": wp.config.version,
           "numpy": np.__version__, "python": platform.python_version(), "platform": platform.platform(),
           "cpu_model": cpu_model(), "cpu_count": os.cpu_count(), "torch_threads": torch.get_num_threads(),
           "load_avg_start": list(os.getloadavg()), "gpu_model": None}
    if device.type == "cuda":
        env["gpu_model"] = torch.cuda.get_device_name(device)
    env["device_name"] = env["gpu_model"] if device.type == "cuda" else env["cpu_model"]
    return env


def synchronize(device: torch.device) -> None:
    """Wait for queued GPU work (torch and Warp) before reading a timer."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)
        wp.synchronize_device(f"cuda:{device.index or 0}")


# ----------------------------------------------------------------------------- fields
def synthetic_field(style: str, seed: int, n_strands: int, pps: int, grid: HairGrid, device) -> dict:
    """Procedural hairstyle -> voxelized + hole-filled fields on ``device``."""
    t0 = time.perf_counter()
    gt = generate(style, seed=seed, n_strands=n_strands, points_per_strand=pps)
    pts, off = gt.to_torch(device)
    vf = voxelize((pts, off), grid)
    ori, occ = fill_holes(vf.orientation, vf.occupancy)
    return {"source": f"pipeline.data.synth.generate({style!r}, seed={seed}) -> voxelize + fill_holes",
            "gt": gt, "orientation": ori, "occupancy": occ, "build_s": time.perf_counter() - t0}


def irhairnet_field(path: pathlib.Path, gt: Strands, seed: int, grid: HairGrid, device,
                    n_orient: int = 180) -> dict:
    """Fields IRHairNet predicts from the rendered inputs (Gabor bank of ``n_orient``
    angles) of the synthetic sample."""
    from nets.irhairnet import encode_sample, load_irhairnet, predict_fields
    from pipeline.data.dataset import build_sample

    t0 = time.perf_counter()
    model = load_irhairnet(path, device)
    sample = build_sample(gt, grid=grid, seed=seed, augment=False, n_near=1, n_uniform=1,
                          n_orient=n_orient)
    occ_p, ori = predict_fields(model, encode_sample(sample), grid, device=device)
    # occupancy at the calibrated threshold, as pipeline.job.run; predict_fields already zeroes
    # the orientation below it
    occ = (occ_p > model.occupancy_threshold).to(torch.uint8)
    return {"source": f"IRHairNet {path} on the synthetic sample's rendered inputs (gabor), "
                      f"occupancy > {model.occupancy_threshold:g}",
            "gt": gt, "orientation": ori.contiguous(), "occupancy": occ.contiguous(),
            "build_s": time.perf_counter() - t0}


# ----------------------------------------------------------------------------- models
def find_weights(weights_dir: pathlib.Path):
    """``{(local_size, overlap): (path, model)}`` for every loadable ``growingnet*.pt``."""
    found, errors = {}, {}
    if weights_dir.is_dir():
        for p in sorted(weights_dir.glob("growingnet*.pt")):
            try:
                m = load_growingnet(p, "cpu")
            except (ValueError, FileNotFoundError) as exc:
                errors[str(p)] = str(exc)
                continue
            found.setdefault((m.local_size, m.overlap), (p, m))
    return found, errors


def train_in_bench(field: dict, grid: HairGrid, device, seconds: float, min_steps: int,
                   batch_points: int, seed: int) -> tuple:
    """Train a local-8 overlapping GrowingNet for about ``seconds`` on the field's sample.

    A short calibration run sets the step count; the second call resumes it."""
    from nets.train_growingnet import train_growingnet

    item = (field["gt"], field["orientation"], field["occupancy"])
    kw = dict(local_size=8, overlap=True, step_size=1.0, batch_points=batch_points, lr=1e-3,
              lr_decay=1.0, device=device, log_every=1, seed=seed, grid=grid, progress=False)
    with tempfile.TemporaryDirectory(prefix="bench_growth_train_") as tmp:
        t0 = time.perf_counter()
        model = train_growingnet([item], tmp, steps=min_steps, ckpt_every=min_steps, **kw)
        calib = time.perf_counter() - t0
        per_step = calib / min_steps
        steps = min_steps + max(0, int((seconds - calib) / max(per_step, 1e-6)))
        if steps > min_steps:
            model = train_growingnet([item], tmp, steps=steps, ckpt_every=steps, resume=True, **kw)
        log = (pathlib.Path(tmp) / "log.csv").read_text().splitlines()
    last = dict(zip(log[0].split(","), log[-1].split(",")))
    info = {"steps": steps, "seconds": time.perf_counter() - t0, "batch_points": batch_points, "lr": 1e-3,
            "final_loss": float(last["loss"]), "first_loss": float(dict(zip(log[0].split(","),
                                                                           log[1].split(",")))["loss"]),
            "data": "the benchmark's own synthetic sample (train = evaluation sample)"}
    return model.eval(), info


def build_models(keys, weights_dir: pathlib.Path, field: dict, grid: HairGrid, device, cfg: dict,
                 seed: int):
    """GrowingNet per grower key and a JSON description of where each came from."""
    found, errors = find_weights(weights_dir)
    models, desc = {}, {}
    for k in keys:
        _, ls, ov = GROWERS[k]
        if ls is None:
            continue
        if (ls, ov) in found:
            p, m = found[(ls, ov)]
            models[k] = m.to(device).eval()
            desc[k] = {"local_size": ls, "overlap": ov, "trained": True, "weights": str(p),
                       "trained_in_bench": False, "step_size": m.step_size}
        elif k == "gn8":
            m, info = train_in_bench(field, grid, device, cfg["train_seconds"], cfg["train_steps_min"],
                                     cfg["batch_points"], seed)
            models[k] = m
            desc[k] = {"local_size": ls, "overlap": ov, "trained": True, "weights": None,
                       "trained_in_bench": True, "training": info, "step_size": m.step_size}
        else:
            torch.manual_seed(seed + ls + (0 if ov else 1000))
            models[k] = GrowingNet(local_size=ls, overlap=ov, step_size=1.0).to(device).eval()
            desc[k] = {"local_size": ls, "overlap": ov, "trained": False, "weights": None,
                       "trained_in_bench": False, "step_size": 1.0}
    return models, desc, errors


# ----------------------------------------------------------------------------- benchmark
def fixed_work(model: GrowingNet, orientation, seeds_voxel: torch.Tensor, steps: int):
    """A callable doing the work of a full growth with every strand alive: encode the
    field, build the per-patch tables, then ``steps`` decodes of G and of G_inv for all
    ``K`` points (points are not moved, so the cost does not depend on the weights)."""

    def fn():
        lat_z, lat = model.encode_field(orientation)
        tf, wf, tb, wb = model._tables(lat_z, lat)
        for _ in range(steps):
            model._decode(seeds_voxel, tf, wf, model.G, lat)
            model._decode(seeds_voxel, tb, wb, model.G_inv, lat)

    return fn


def _fidelity(pred: Strands, ref: Strands, device) -> dict:
    return strand_fidelity(pred, ref, device=device)


def _timed(fn, device):
    synchronize(device)
    t0 = time.perf_counter()
    out = fn()
    synchronize(device)
    return out, time.perf_counter() - t0


def bench_field(name: str, field: dict, keys, models: dict, desc: dict, grid: HairGrid, device,
                counts, runs: int, steps: int, fid_count: int, seed: int, fixed_runs: int) -> dict:
    """Time every grower on one field. Runs are interleaved (round r times every grower
    once) so that a change of machine load hits all growers alike."""
    ori, occ = field["orientation"], field["occupancy"]
    res = {"source": field["source"], "build_s": field["build_s"],
           "occupied_voxels": int((occ != 0).sum()), "counts": {}}
    if res["occupied_voxels"] == 0:
        res["skipped"] = "the field has no occupied voxel"
        return res
    for n in counts:
        seeds = random_occupied_seeds(occ, grid, n, seed)
        x0 = grid.world_to_voxel(seeds).float()
        fns, fixed = {}, {}
        for k in keys:
            if GROWERS[k][1] is None:
                fns[k] = lambda: trace_strands(ori, occ, seeds, grid, step=1.0, max_steps=steps)
            else:
                m = models[k]
                fns[k] = lambda m=m: m.grow(ori, occ, seeds, grid, steps=steps)
                if fixed_runs > 0:
                    fixed[k] = fixed_work(m, ori, x0, steps)
        outs, warm = {}, {}
        ts = {k: [] for k in keys}
        fts = {k: [] for k in fixed}
        with torch.no_grad():
            for k in keys:  # warm-up round (compilation, allocator, caches)
                outs[k], warm[k] = _timed(fns[k], device)
            for _ in range(runs):
                for k in keys:
                    outs[k], t = _timed(fns[k], device)
                    ts[k].append(t)
            for _ in range(fixed_runs):  # already warm: same models and code as the growth
                for k in fixed:
                    fts[k].append(_timed(fixed[k], device)[1])
        row = {"seeds_seed": seed, "interleaved": True, "growers": {}}
        for k in keys:
            med, out = statistics.median(ts[k]), outs[k]
            r = row["growers"][k] = {"median_s": med, "runs_s": ts[k], "warmup_s": warm[k],
                                     "strands_per_s": n / med if med > 0 else float("inf"),
                                     "num_strands": out.num_strands, "num_points": out.num_points,
                                     "trained": desc.get(k, {}).get("trained", True)}
            msg = (f"[{name}] n={n} {k}: median {med:.4f} s ({n / med:.0f} strands/s), "
                   f"{out.num_strands} strands, {out.num_points} points")
            if k in fts:
                fmed = statistics.median(fts[k])
                r["fixed_work"] = {"median_s": fmed, "runs_s": fts[k], "strands_per_s": n / fmed,
                                   "point_steps": 2 * steps * n}
                msg += f"; fixed work (all alive, 2x{steps} steps) {fmed:.4f} s"
            print(msg, flush=True)
        if n == fid_count:
            tracer = outs.get("tracer")
            for k, out in outs.items():
                r = row["growers"][k]
                if not r["trained"]:
                    continue
                r["fidelity_vs_gt"] = _fidelity(out, field["gt"], device)
                if tracer is not None and k != "tracer":
                    r["fidelity_vs_tracer"] = _fidelity(out, tracer, device)
        res["counts"][str(n)] = row
    return res


# ----------------------------------------------------------------------------- report
def _f1(r: dict, key: str) -> str:
    f = r.get(key)
    return f"{f[FIDELITY_KEY]['f1']:.3f}" if f else "-"


def markdown(result: dict) -> str:
    """The Markdown tables (one per field) beside the paper's numbers."""
    env, st = result["environment"], result["settings"]
    lines = [f"# Strand growth benchmark ({env['device']}: {env['device_name']})", "",
             f"`{result['command']}`; torch {env['torch']}, warp {env['warp']}, {env['cpu_count']} CPU cores, "
             f"load average at start {env['load_avg_start'][0]:.1f}. Style `{st['style']}` seed {st['seed']} "
             f"({st['n_strands']} strands x {st['points_per_strand']} points), {st['steps']} steps of 1 voxel "
             f"each way, 1 warm-up + median of {st['runs']} interleaved rounds. Paper: 10,000 strands on their GPU. "
             f"F1 = strand F1 at {FIDELITY_KEY.replace('_', ', ')} at {st['fidelity_count']} strands "
             "(trained growers only; `*` = untrained random weights, timing only). `grow`: the real growth "
             "(strands stop leaving the occupancy, so the work depends on the weights: see mean points); "
             "`fixed-work`: the same encoder + tables + 2 x steps decodes with every strand alive "
             "(weights-independent, the comparable cost).", ""]
    counts = [str(c) for c in st["counts"]]
    for fname, f in result["fields"].items():
        lines.append(f"## Field: {fname}")
        lines.append("")
        occ = f"; {f['occupied_voxels']} occupied voxels" if "occupied_voxels" in f else ""
        lines.append(f"{f.get('source', '')}{occ}.")
        lines.append("")
        if "skipped" in f:
            lines += [f"Skipped: {f['skipped']}", ""]
            continue
        head = ["method", "paper 10k (s)"]
        for c in counts:
            head += [f"{c}: grow s (strands/s)", f"{c}: fixed-work s"]
        head += ["mean pts/strand", "F1 vs GT", "F1 vs tracer"]
        lines.append("| " + " | ".join(head) + " |")
        lines.append("|" + "---|" * len(head))
        fc = str(st["fidelity_count"])
        for k in st["growers"]:
            label = GROWERS[k][0]
            trained = result["models"].get(k, {}).get("trained", True)
            cells = [label + ("" if trained else " *"),
                     f"{PAPER_SECONDS[k]:.2f}" if k in PAPER_SECONDS else "-"]
            for c in counts:
                r = f["counts"].get(c, {}).get("growers", {}).get(k)
                cells.append(f"{r['median_s']:.3f} ({r['strands_per_s']:,.0f})" if r else "-")
                fw = (r or {}).get("fixed_work")
                cells.append(f"{fw['median_s']:.3f}" if fw else "-")
            r = f["counts"].get(fc, f["counts"].get(counts[0], {})).get("growers", {}).get(k, {})
            pts = r["num_points"] / max(1, r["num_strands"]) if r else 0
            cells += [f"{pts:.1f}", _f1(r, "fidelity_vs_gt"), _f1(r, "fidelity_vs_tracer")]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    m8 = result["models"].get("gn8", {})
    if m8.get("trained_in_bench"):
        t = m8["training"]
        lines += [f"GrowingNet (local 8) was trained inside the benchmark for {t['steps']} steps "
                  f"({t['seconds']:.0f} s, L1 loss {t['first_loss']:.3f} -> {t['final_loss']:.3f} voxels) on "
                  "the evaluation sample itself: its fidelity is an optimistic, barely trained reference.", ""]
    return "\n".join(lines)


def _atomic_write(path: pathlib.Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=str(path.parent))
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _counts(text: str):
    try:
        vals = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--counts must be comma-separated integers, got {text!r}")
    if not vals or any(v < 1 or v > MAX_COUNT for v in vals):
        raise argparse.ArgumentTypeError(f"--counts must be integers in [1, {MAX_COUNT}], got {text!r}")
    return vals


def _growers(text: str):
    return comma_list(text, GROWERS, "grower(s)")


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    ap.add_argument("--json", required=True, help="output JSON file")
    ap.add_argument("--markdown", default=None, help="also write the Markdown table to this file")
    ap.add_argument("--quick", action="store_true", help="tiny sizes (smoke test)")
    ap.add_argument("--counts", type=_counts, default=None, help="strand counts, e.g. 10000,50000,100000")
    ap.add_argument("--runs", type=int, default=None, help="timed runs per grower (median reported)")
    ap.add_argument("--steps", type=int, default=None, help="growth steps per direction")
    ap.add_argument("--fixed-runs", type=int, default=None,
                    help="timed runs of the fixed-work GrowingNet timing (0 = skip; default min(runs, 2))")
    ap.add_argument("--weights", default=str(WEIGHTS_DIR), help="folder with growingnet*.pt, irhairnet.pt")
    ap.add_argument("--growers", type=_growers, default=list(GROWERS))
    ap.add_argument("--style", default="shoulder", choices=list(STYLES))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--train-seconds", type=float, default=None, help="in-bench training budget")
    ap.add_argument("--fidelity-count", type=int, default=None, help="strand count for fidelity")
    ap.add_argument("--no-irhairnet", action="store_true", help="skip the IRHairNet field")
    ap.add_argument("--save-trained", default=None,
                    help="export a GrowingNet trained in the bench to this .pt (reuse it via --weights)")
    a = ap.parse_args(argv)
    if a.runs is not None and not 1 <= a.runs <= 100:
        ap.error(f"--runs must be in [1, 100], got {a.runs}")
    if a.fixed_runs is not None and not 0 <= a.fixed_runs <= 100:
        ap.error(f"--fixed-runs must be in [0, 100], got {a.fixed_runs}")
    if a.steps is not None and not 1 <= a.steps <= 10000:
        ap.error(f"--steps must be in [1, 10000], got {a.steps}")
    if a.train_seconds is not None and not (0 <= a.train_seconds <= 86400):
        ap.error(f"--train-seconds must be in [0, 86400], got {a.train_seconds}")
    if a.device == "cuda" and not torch.cuda.is_available():
        ap.error("--device cuda but torch sees no CUDA device")
    return a


def main(argv=None) -> dict:
    a = parse_args(argv)
    warp_init()
    cfg = dict(QUICK if a.quick else FULL)
    for k in ("counts", "runs", "steps", "train_seconds", "fixed_runs"):
        v = getattr(a, k, None)
        if v is not None:
            cfg[k] = v
    cfg.setdefault("fixed_runs", min(cfg["runs"], 2))
    fid_count = a.fidelity_count if a.fidelity_count is not None else cfg["counts"][0]
    if fid_count not in cfg["counts"]:
        raise SystemExit(f"--fidelity-count {fid_count} is not one of --counts {cfg['counts']}")
    device = torch.device(a.device)
    grid = HairGrid.default()
    weights = pathlib.Path(a.weights)
    keys = list(a.growers)
    result = {"benchmark": "growth", "quick": bool(a.quick),
              "command": "python bench/bench_growth.py " + " ".join(sys.argv[1:] if argv is None else argv),
              "environment": environment(device),
              "settings": {"style": a.style, "seed": a.seed, "n_strands": cfg["n_strands"],
                           "points_per_strand": cfg["points_per_strand"], "counts": cfg["counts"],
                           "runs": cfg["runs"], "fixed_runs": cfg["fixed_runs"], "warmup_runs": 1,
                           "steps": cfg["steps"], "step_voxels": 1.0,
                           "growers": keys, "fidelity_count": fid_count, "fidelity_table_key": FIDELITY_KEY,
                           "tracer": {"rule": "default", "step_voxels": 1.0, "max_steps": cfg["steps"],
                                      "integrator": "euler"},
                           "growingnet": {"steps": cfg["steps"], "both_ways": True, "prune": True}},
              "paper_seconds": PAPER_SECONDS, "paper_setting": "10,000 strands, paper's GPU"}
    print(f"building the synthetic field ({a.style}, seed {a.seed})", flush=True)
    syn = synthetic_field(a.style, a.seed, cfg["n_strands"], cfg["points_per_strand"], grid, device)
    models, desc, errors = build_models(keys, weights, syn, grid, device, cfg, a.seed)
    result["models"] = desc
    if a.save_trained and desc.get("gn8", {}).get("trained_in_bench"):
        from nets.growingnet import export_weights

        export_weights(models["gn8"], a.save_trained, fp16=False)
        desc["gn8"]["saved_to"] = str(a.save_trained)
    if errors:
        result["weights_errors"] = errors
    fields = {"synthetic": syn}
    irh = weights / "irhairnet.pt"
    skipped = {}
    if a.no_irhairnet:
        skipped["irhairnet"] = "disabled (--no-irhairnet)"
    elif irh.is_file():
        fields["irhairnet"] = irhairnet_field(irh, syn["gt"], a.seed, grid, device, cfg["n_orient"])
    else:
        skipped["irhairnet"] = f"no {irh}"
    result["fields"] = {}
    for name, f in fields.items():
        result["fields"][name] = bench_field(name, f, keys, models, desc, grid, device, cfg["counts"],
                                             cfg["runs"], cfg["steps"], fid_count, a.seed, cfg["fixed_runs"])
    for name, why in skipped.items():
        result["fields"][name] = {"source": "IRHairNet prediction", "skipped": why}
    result["environment"]["load_avg_end"] = list(os.getloadavg())
    md = markdown(result)
    result["markdown"] = md
    _atomic_write(pathlib.Path(a.json), json.dumps(result, indent=1))
    if a.markdown:
        _atomic_write(pathlib.Path(a.markdown), md + "\n")
    print(md, flush=True)
    return result


if __name__ == "__main__":
    main()
