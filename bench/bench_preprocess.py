"""Benchmark: preprocess() on a 1024x1024 photo (the astronaut upscaled), median of runs.

Usage: python bench/bench_preprocess.py [--runs 5] [--fine-size 512] [--json FILE]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time

import cv2
import numpy as np
import skimage.data
import torch


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--size", type=int, default=1024)
    ap.add_argument("--fine-size", type=int, default=512)
    ap.add_argument("--json", default=None, help="write the results to this JSON file")
    a = ap.parse_args(argv)

    from pipeline.photo.face import detect_faces
    from pipeline.photo.hairmask import auto_hair_mask
    from pipeline.photo.orientation import pooled_orientation_map
    from pipeline.photo.preprocess import preprocess

    photo = cv2.resize(skimage.data.astronaut(), (a.size, a.size), interpolation=cv2.INTER_CUBIC)
    r = preprocess(photo, fine_size=a.fine_size)  # warm-up: caches, bust depth, Warp modules
    times, stages = [], {"detect_faces": [], "auto_hair_mask": [], "pooled_orientation_map_512_to_256": []}
    for _ in range(a.runs):
        t = time.perf_counter()
        preprocess(photo, fine_size=a.fine_size)
        times.append(time.perf_counter() - t)
        t = time.perf_counter(); faces = detect_faces(photo); stages["detect_faces"].append(time.perf_counter() - t)
        t = time.perf_counter(); auto_hair_mask(photo, faces[0]); stages["auto_hair_mask"].append(time.perf_counter() - t)
        if a.fine_size == 512:  # the 2x image the network's orientation input is filtered at
            t = time.perf_counter(); pooled_orientation_map(r.image_fine, r.mask_256, r.mask_fine)
            stages["pooled_orientation_map_512_to_256"].append(time.perf_counter() - t)
    out = {
        "benchmark": "preprocess", "photo": f"{a.size}x{a.size}", "fine_size": a.fine_size, "runs": a.runs,
        "median_s": float(np.median(times)), "min_s": float(np.min(times)), "times_s": [float(x) for x in times],
        "stage_median_s": {k: float(np.median(v)) for k, v in stages.items() if v},
        "target_s": 3.0, "cpu_count": os.cpu_count(), "torch_threads": torch.get_num_threads(),
        "load_avg": list(os.getloadavg()), "machine": platform.processor() or platform.machine(),
    }
    print(json.dumps(out, indent=2))
    if a.json:
        d = os.path.dirname(os.path.abspath(a.json))
        fd, tmp = tempfile.mkstemp(dir=d, suffix=".json")
        with os.fdopen(fd, "w") as f:
            json.dump(out, f, indent=2)
        os.replace(tmp, a.json)


if __name__ == "__main__":
    main()
