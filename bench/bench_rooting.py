"""Scalp-rooting speed: root selection and rooted growth, before and after the parallel
root selection, on one portrait.

    python bench/bench_rooting.py [--image PHOTO] [--strands 10000] [--repeats 3]
        [--growers net,trace] [--device cpu|cuda] [--json OUT]

The photo (default: the shipped example portrait) is preprocessed and IRHairNet predicts
its fields once; then, per repeat and interleaved (so both see the same machine load):

- ``roots``: :func:`pipeline.groom.scalp.covered_scalp_roots` (after: Warp surface
  snapping, one extra candidate draw, parallel dart throwing) against :func:`roots_fps`
  (before: the numpy projection loop, a full redraw, the one-thread farthest-point
  kernel ``kernels.roots.farthest_point_sampling``), same occupancy, ``n`` and seed;
- ``grow_<grower>``: :func:`pipeline.job.run.grow` with ``rooting="scalp"``, after and
  with the root selection swapped for :func:`roots_fps` (before), and with
  ``rooting="volume"`` (no rooting: what rooting costs).

Seconds (wall, and the process's CPU seconds over all threads, which a busy machine
inflates less) are medians over ``--repeats``; the JSON also has every repeat, the root spread
(nearest-neighbour distance over the mean spacing) of both selections and the load
average.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
os.environ.setdefault("WARP_CACHE_PATH", str(ROOT / ".warp-cache"))
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import torch  # noqa: E402


def roots_fps(occupancy, grid, n: int, seed: int = 0, oversample: int = 4, lift: float = 0.0005):
    """The root selection before the parallel one (same contract as
    :func:`pipeline.groom.scalp.covered_scalp_roots`): candidates projected by the numpy
    loop of :func:`pipeline.data.bust._project_to_surface`, redrawn in full when too few
    are covered, ``n`` of them by the one-thread farthest-point kernel."""
    from kernels.roots import covered_roots, farthest_point_sampling
    from pipeline.data import bust
    from pipeline.groom.scalp import GAPS_M, MIN_COVERED, scalp_mesh

    v, f = scalp_mesh()

    def candidates(m, s):
        p = bust._project_to_surface(bust.sample_triangles(v[f], m, np.random.default_rng(s)))
        p = p[bust.in_scalp(p)]
        return p, np.asarray(bust.bust_sdf_gradient(p), np.float64)

    p, nr = candidates(max(20000, 2 * n), seed)
    gap, c = GAPS_M[-1], None
    for g in GAPS_M:
        cg = covered_roots(occupancy, p, nr, grid, g).cpu().numpy()
        if cg.any():
            gap, c = g, cg
        if cg.mean() >= MIN_COVERED:
            break
    frac = float(c.mean())
    if c.sum() < oversample * n:
        p, nr = candidates(int(np.ceil(1.1 * oversample * n / frac)), seed)
        c = covered_roots(occupancy, p, nr, grid, gap).cpu().numpy()
    p, nr = p[c], nr[c]
    idx = farthest_point_sampling(p, min(n, len(p)), int(np.argmax(p[:, 1])))
    return (p[idx] + lift * nr[idx]).astype(np.float32), nr[idx].astype(np.float32), frac, gap


def spread(roots: np.ndarray, frac: float) -> dict:
    """Nearest-neighbour distance of the roots over the mean spacing sqrt(covered area / n)."""
    from scipy.spatial import cKDTree

    from pipeline.groom.scalp import scalp_area

    nn = cKDTree(roots).query(roots, k=2)[0][:, 1]
    s = np.sqrt(frac * scalp_area() / len(roots))
    return {"nn_min": float(nn.min() / s), "nn_mean": float(nn.mean() / s)}


def timed(fn, cpu: dict = None, key: str = None):
    """``(wall seconds, fn())``; the process CPU seconds (all threads) go to ``cpu[key]``."""
    t, c = time.perf_counter(), time.process_time()
    out = fn()
    if cpu is not None:
        cpu.setdefault(key, []).append(time.process_time() - c)
    return time.perf_counter() - t, out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--image", default=None, help="portrait photo (default: the shipped example)")
    ap.add_argument("--mask", default=None, help="its hair mask (default: automatic)")
    ap.add_argument("--strands", type=int, default=10000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--growers", default="net,trace")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    import pipeline.groom.scalp as scalp
    from kernels.grid import HairGrid
    from kernels.interop import init
    from pipeline.job.run import dilate_occupancy, grow, predict
    from pipeline.paths import EXAMPLE_IMAGE
    from pipeline.photo.preprocess import preprocess

    init()
    dev = torch.device(a.device)
    grid = HairGrid(1)
    image = a.image or str(EXAMPLE_IMAGE)
    t_fields, (occ, ori) = timed(lambda: predict(preprocess(image, mask=a.mask), grid, dev))
    occ_d = dilate_occupancy(occ, 1)  # what the scalp rooting sees inside grow()
    after_fn = scalp.covered_scalp_roots
    growers = [g for g in a.growers.split(",") if g]
    # compile every kernel once, outside the timings
    after_fn(occ_d, grid, 64, 0), roots_fps(occ_d, grid, 64, 0)
    for g in growers:
        grow(ori, occ, grid, grower=g, n_strands=64, seed=0, device=dev, rooting="scalp")
        grow(ori, occ, grid, grower=g, n_strands=64, seed=0, device=dev, rooting="volume")
    reps = {"roots_before": [], "roots_after": []}
    for g in growers:
        reps.update({f"grow_{g}_scalp_before": [], f"grow_{g}_scalp_after": [], f"grow_{g}_volume": []})
    spreads, cpu = {}, {}
    load = [list(os.getloadavg())]
    for r in range(a.repeats):
        t, before = timed(lambda: roots_fps(occ_d, grid, a.strands, 0), cpu, "roots_before")
        reps["roots_before"].append(t)
        t, after = timed(lambda: after_fn(occ_d, grid, a.strands, 0), cpu, "roots_after")
        reps["roots_after"].append(t)
        if r == 0:
            spreads = {"before": spread(before[0], before[2]), "after": spread(after[0], after[2])}
        for g in growers:
            def run(rooting, fn=after_fn):
                scalp.covered_scalp_roots = fn
                try:
                    return grow(ori, occ, grid, grower=g, n_strands=a.strands, seed=0, device=dev, rooting=rooting)
                finally:
                    scalp.covered_scalp_roots = after_fn
            for k, fn in ((f"grow_{g}_scalp_before", lambda: run("scalp", roots_fps)),
                          (f"grow_{g}_scalp_after", lambda: run("scalp")), (f"grow_{g}_volume", lambda: run("volume"))):
                reps[k].append(timed(fn, cpu, k)[0])
        load.append(list(os.getloadavg()))
        print(json.dumps({k: round(v[-1], 3) for k, v in reps.items()}), flush=True)
    med = {k: float(np.median(v)) for k, v in reps.items()}
    med_cpu = {k: float(np.median(v)) for k, v in cpu.items()}
    out = {"bench": "rooting", "device": str(dev), "cpu_count": os.cpu_count(), "platform": platform.platform(),
           "torch_threads": torch.get_num_threads(), "image": pathlib.Path(image).name, "strands": a.strands,
           "repeats": a.repeats, "fields_s": t_fields, "median_s": med, "median_cpu_s": med_cpu,
           "speedup_roots": med["roots_before"] / med["roots_after"],
           "speedup_roots_cpu": med_cpu["roots_before"] / med_cpu["roots_after"],
           "root_spread": spreads, "load_avg": load, "runs_s": reps, "runs_cpu_s": cpu,
           "command": "python bench/bench_rooting.py " + " ".join(sys.argv[1:] if argv is None else argv)}
    text = json.dumps(out, indent=2)
    if a.json:
        pathlib.Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        pathlib.Path(a.json).write_text(text)
    print(json.dumps({"median_s": med, "median_cpu_s": med_cpu, "speedup_roots": out["speedup_roots"],
                      "root_spread": spreads}, indent=2))
    return out


if __name__ == "__main__":
    main()
