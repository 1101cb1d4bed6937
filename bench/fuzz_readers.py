"""Byte-mutation fuzzing of every strand reader: each input must give a StrandFileError
or valid strands with finite points and attributes, within 5 s.

Seeds: files written by ``save_strands`` (with widths, guide, group_id and colour) in
every readable format, plus other tools' files (``shared/data/peer-hair``) where present.
Mutation families (one per input, seeded): ``flip`` (1-8 bit flips), ``truncate`` (cut,
sometimes with junk after), ``count`` (a 4-byte word, or a number of a text file, set to
a huge or negative integer), ``nonfinite`` (a float set to NaN/inf, or a number of a text
file to ``nan``/``inf``), ``junk`` (a span overwritten or inserted with random bytes).

    python bench/fuzz_readers.py --seconds 600 --json docs/bench/fuzz_readers.json
    python bench/fuzz_readers.py --counts 40000 --formats .data,.hair

Each input is read by a worker subprocess (restarted when it dies), so a segfault is
counted, not fatal; an input over the time limit kills the worker and is counted "over
5 s", as is an answer that comes later than 5 s. The worker runs with
``HDHAIR_NATIVE_TIMEOUT=3`` (:data:`NATIVE_TIMEOUT_S`): the USD/Alembic readers stop a
child that runs longer (a clean error), as the CI suite does. The inputs that reach that
limit are ones on which the native library itself allocates gigabytes (a damaged
``.usdc`` count: 5 GB for a 1.7 KB file); the killed child is answered for at once (its
memory is freed after), and the 2 s left cover the fork and the reply on a loaded CPU.

The table: inputs, clean error, other exception, segfault, over 5 s, non-finite accepted
(a file read whose points or attributes hold NaN/inf), valid strands, slowest input (s).
The JSON adds the examples (input index, family, outcome, seconds), the slowest inputs
and the 1-minute load average sampled during the run.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import select
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Dict, List

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

FORMATS = (".data", ".bin", ".hair", ".ply", ".obj", ".npz", ".glb", ".usda", ".usdc", ".abc")
TEXT = (".obj", ".usda")
FAMILIES = ("flip", "truncate", "count", "nonfinite", "junk")
TIME_LIMIT_S = 5.0
NATIVE_TIMEOUT_S = 3.0  # HDHAIR_NATIVE_TIMEOUT for the worker (the readers' own limit)
PEER = {".data": ["Bangs_100.data"], ".bin": ["Bangs_100.bin"], ".hair": ["Bangs_100.hair"],
        ".ply": ["Bangs_100_ascii.ply", "Bangs_100_binary.ply"], ".abc": ["Bangs_100.abc"]}
_HUGE = [-1, -2**31, 2**31 - 1, 2**30, 0x7FFFFFF0, 65535, 65536, 1_000_000_007]
_NUM = re.compile(rb"-?\d+(?:\.\d+)?(?:e-?\d+)?")


def available(ext: str) -> bool:
    """Whether the reader of ``ext`` has its optional library here."""
    import importlib.util

    mod = {".usda": "pxr", ".usdc": "pxr", ".abc": "alembic3d"}.get(ext)
    return mod is None or importlib.util.find_spec(mod) is not None


def seed_files(out_dir: Path, peer_dir: Path = None) -> Dict[str, List[bytes]]:
    """ext -> the valid seed files' bytes (small strand sets written by save_strands, in
    several layouts, plus peer files)."""
    from kernels.strands import Strands
    from pipeline.io.formats import save_strands

    rng = np.random.default_rng(0)
    seeds: Dict[str, List[bytes]] = {}
    sets = []
    for counts in ([4, 1, 7, 2, 3], [12, 9], [2] * 6):
        c = np.array(counts)
        s = Strands.from_lengths(rng.normal(0, 0.1, (c.sum(), 3)).astype(np.float32), c)
        S, P = s.num_strands, s.num_points
        sets.append((s, dict(widths=rng.uniform(5e-5, 2e-4, P), guide=rng.random(S) < 0.5,
                             group_id=rng.integers(0, 3, S), color=rng.random((S, 3)))))
    for ext in FORMATS:
        if not available(ext):
            continue
        for i, (s, groom) in enumerate(sets):
            for j, opts in enumerate([{}] + ([{"ascii": True}] if ext == ".ply" else [])):
                p = out_dir / f"seed{i}_{j}{ext}"
                save_strands(s, p, **groom, **opts)
                seeds.setdefault(ext, []).append(p.read_bytes())
        for name in PEER.get(ext, []) if peer_dir is not None else []:
            if (peer_dir / name).is_file():
                seeds[ext].append((peer_dir / name).read_bytes())
    return seeds


def mutate(data: bytes, rng: np.random.Generator, family: str, text: bool) -> bytes:
    """One mutant of ``data`` (see the module docstring)."""
    b = bytearray(data)
    n = len(b)
    if family == "flip" or n < 8:
        for _ in range(int(rng.integers(1, 9))):
            i = int(rng.integers(0, n))
            b[i] ^= 1 << int(rng.integers(0, 8))
        return bytes(b)
    if family == "truncate":
        cut = int(rng.integers(0, n))
        tail = rng.bytes(int(rng.integers(1, 64))) if rng.random() < 0.3 else b""
        return bytes(b[:cut]) + tail
    nums = list(_NUM.finditer(data)) if text else []
    if family in ("count", "nonfinite") and nums:
        m = nums[int(rng.integers(0, len(nums)))]
        if family == "count":
            new = str(int(rng.choice(_HUGE)) * (1 if rng.random() < 0.7 else 1000)).encode()
        else:
            new = [b"nan", b"inf", b"-inf", b"1e999", b"NaN"][int(rng.integers(0, 5))]
        return data[:m.start()] + new + data[m.end():]
    if family == "count":
        at = int(rng.integers(0, max(1, min(n - 4, 512) // 4))) * 4 if rng.random() < 0.7 \
            else int(rng.integers(0, n - 4))
        b[at:at + 4] = int(rng.choice(_HUGE) % 2**32).to_bytes(4, "little")
        return bytes(b)
    if family == "nonfinite":
        at = int(rng.integers(0, (n - 4) // 4)) * 4
        bits = [0x7FC00000, 0x7F800000, 0xFF800000][int(rng.integers(0, 3))]
        b[at:at + 4] = bits.to_bytes(4, "little")
        return bytes(b)
    # junk: overwrite or insert a random span
    at = int(rng.integers(0, n))
    span = rng.bytes(int(rng.integers(1, 65)))
    if rng.random() < 0.5:
        return bytes(b[:at]) + span + bytes(b[at + len(span):])
    return bytes(b[:at]) + span + bytes(b[at:])


def inputs(seeds: Dict[str, List[bytes]], ext: str, count: int, seed: int = 0):
    """``count`` mutants of ``ext``'s seeds: yields (family, bytes)."""
    rng = np.random.default_rng([seed, FORMATS.index(ext)])
    pool = seeds[ext]
    for k in range(count):
        family = FAMILIES[k % len(FAMILIES)]
        yield family, mutate(pool[int(rng.integers(0, len(pool)))], rng, family, ext in TEXT)


def check_file(path) -> str:
    """Read ``path``: "clean" (StrandFileError), "valid" (strands with finite points and
    attributes), "nonfinite" (read, but NaN/inf inside) or "other:<ExceptionType>"."""
    import warnings

    from pipeline.io.errors import StrandFileError
    from pipeline.io.formats import load_strands_file

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            strands, attrs = load_strands_file(path)
    except StrandFileError:
        return "clean"
    except Exception as exc:  # the failures this suite exists to find
        return f"other:{type(exc).__name__}"
    strands.validate()
    arrays = [strands.points] + [np.asarray(v) for v in attrs.values() if isinstance(v, np.ndarray)]
    if not all(np.isfinite(a).all() for a in arrays if a.dtype.kind == "f"):
        return "nonfinite"
    return "valid"


# ------------------------------------------------------------------ the worker


def _worker() -> int:
    if available(".usda"):  # start the native reader service before the first timed input
        with tempfile.TemporaryDirectory() as tmp:
            warm = Path(tmp) / "warm.usda"
            warm.write_text('#usda 1.0\ndef BasisCurves "c"\n{\n    int[] curveVertexCounts = [2]\n'
                            '    point3f[] points = [(0, 0, 0), (0, 1, 0)]\n    uniform token type = "linear"\n}\n')
            check_file(warm)
    for line in sys.stdin:
        req = json.loads(line)
        sys.stdout.write(json.dumps({"outcome": check_file(req["path"])}) + "\n")
        sys.stdout.flush()
    return 0


class Worker:
    """A subprocess reading one file per request; restarted when it dies or overruns."""

    def __init__(self):
        self.proc = None

    def start(self):
        # USD/Alembic children are stopped before the input's limit: a hang is a clean error
        env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
                   HDHAIR_NATIVE_TIMEOUT=os.environ.get("HDHAIR_NATIVE_TIMEOUT", str(NATIVE_TIMEOUT_S)))
        self.proc = subprocess.Popen([sys.executable, __file__, "--worker"], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env, cwd=str(ROOT))
        # the first request pays for the imports: warm up on a file that needs none
        self.check(os.devnull, limit=300)

    def check(self, path, limit=TIME_LIMIT_S):
        """-> (outcome, seconds); outcome also "segfault" or "timeout"."""
        if self.proc is None or self.proc.poll() is not None:
            self.start()
        t0 = time.perf_counter()
        self.proc.stdin.write((json.dumps({"path": str(path)}) + "\n").encode())
        self.proc.stdin.flush()
        ready, _, _ = select.select([self.proc.stdout], [], [], limit)
        line = self.proc.stdout.readline() if ready else b""
        dt = time.perf_counter() - t0
        if line:
            return json.loads(line)["outcome"], dt
        if not ready:
            self.proc.kill()
            self.proc.wait()
            self.proc = None
            return "timeout", dt
        rc = self.proc.wait()
        self.proc = None
        return ("segfault" if rc < 0 else f"other:exit{rc}"), dt

    def close(self):
        if self.proc is not None:
            self.proc.stdin.close()
            self.proc.wait()


class LoadSampler:
    """The 1-minute load average, sampled at most every ``every_s`` seconds."""

    def __init__(self, every_s: float = 30.0):
        self.every_s, self.samples, self.next = every_s, [], 0.0

    def tick(self):
        if time.monotonic() >= self.next:
            self.samples.append(round(os.getloadavg()[0], 2))
            self.next = time.monotonic() + self.every_s

    def summary(self) -> Dict:
        s = self.samples or [round(os.getloadavg()[0], 2)]
        return {"min": min(s), "mean": round(float(np.mean(s)), 2), "max": max(s), "samples": len(s),
                "every_s": self.every_s}


def run(counts: Dict[str, int], seconds: float = None, seed: int = 0, peer_dir=None,
        load: LoadSampler = None) -> Dict:
    """The fuzz table: ext -> {inputs, clean, other, segfault, over_5s, nonfinite, valid,
    max_s, examples, slowest}; stops each format at its count or at its share of
    ``seconds``."""
    table = {}
    load = load or LoadSampler()
    with tempfile.TemporaryDirectory(prefix="hdhair-fuzz-") as tmp:
        tmp = Path(tmp)
        seeds = seed_files(tmp, peer_dir)
        worker = Worker()
        worker.start()
        exts = [e for e in counts if e in seeds]
        end = time.monotonic() + seconds if seconds else None
        for n_done, ext in enumerate(exts):
            row = {"inputs": 0, "clean": 0, "other": 0, "segfault": 0, "over_5s": 0, "nonfinite": 0,
                   "valid": 0, "max_s": 0.0, "examples": [], "slowest": []}
            # each format gets an equal share of the time the formats before it left over
            deadline = time.monotonic() + (end - time.monotonic()) / (len(exts) - n_done) if end else None
            p = tmp / f"input{ext}"
            for k, (family, data) in enumerate(inputs(seeds, ext, counts[ext], seed)):
                if deadline is not None and time.monotonic() > deadline:
                    break
                load.tick()
                p.write_bytes(data)
                outcome, dt = worker.check(p)
                row["inputs"] += 1
                row["max_s"] = max(row["max_s"], dt)
                key = {"clean": "clean", "valid": "valid", "nonfinite": "nonfinite", "segfault": "segfault",
                       "timeout": "over_5s"}.get(outcome, "other")
                row[key] += 1
                if dt > TIME_LIMIT_S and key != "over_5s":
                    row["over_5s"] += 1
                case = {"input": k, "family": family, "outcome": outcome, "seconds": round(dt, 3)}
                if (key not in ("clean", "valid") or dt > TIME_LIMIT_S) and len(row["examples"]) < 10:
                    row["examples"].append(case)
                if len(row["slowest"]) < 5 or dt > row["slowest"][-1]["seconds"]:
                    row["slowest"] = sorted(row["slowest"] + [case], key=lambda c: -c["seconds"])[:5]
                if row["inputs"] % 1000 == 0:
                    print(f"{ext}: {_summary(row)} so far ({time.strftime('%H:%M:%S')})",
                          file=sys.stderr, flush=True)
            table[ext] = row
            print(f"{ext}: {_summary(row)}", file=sys.stderr, flush=True)
        worker.close()
    return table


def _summary(row: Dict) -> str:
    return (f"{row['inputs']} inputs, {row['clean']} clean, {row['other']} other, {row['segfault']} segfault, "
            f"{row['over_5s']} over 5 s, {row['nonfinite']} non-finite, max {row['max_s']:.2f} s")


def markdown(table: Dict) -> str:
    lines = ["| format | inputs | clean error | other exception | segfault | over 5 s | non-finite accepted | "
             "valid strands | slowest (s) |", "| --- | " * 9 + "|"]
    lines[1] = "| " + " | ".join(["---"] * 9) + " |"
    for ext, r in table.items():
        lines.append(f"| {ext} | {r['inputs']:,} | {r['clean']:,} | {r['other']} | {r['segfault']} | "
                     f"{r['over_5s']} | {r['nonfinite']} | {r['valid']:,} | {r['max_s']:.2f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=None, help="time budget for all formats together")
    ap.add_argument("--counts", type=int, default=None,
                    help="inputs per format (default: the issue's counts, 12,000-40,000)")
    ap.add_argument("--formats", default=",".join(FORMATS))
    ap.add_argument("--seed", type=int, default=0)
    shared = os.environ.get("HDHAIR_SHARED_DATA") or str(ROOT.parent / "shared" / "data")
    ap.add_argument("--peer", default=str(Path(shared) / "peer-hair"),
                    help="other tools' files to mutate too (default $HDHAIR_SHARED_DATA/peer-hair, "
                         "else shared/data/peer-hair beside the repository)")
    ap.add_argument("--json", help="write the table and the setup as JSON here")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        return _worker()
    default = {".data": 40000, ".hair": 40000, ".ply": 25000, ".obj": 15000, ".npz": 25000,
               ".usda": 12000, ".usdc": 15000, ".abc": 15000, ".bin": 15000, ".glb": 15000}
    exts = [e.strip() for e in args.formats.split(",") if e.strip()]
    counts = {e: args.counts or default[e] for e in exts if available(e)}
    started = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    t0 = time.perf_counter()
    load = LoadSampler()
    table = run(counts, args.seconds, args.seed, Path(args.peer), load)
    wall = time.perf_counter() - t0
    print(markdown(table))
    if args.json:
        import platform

        out = {"table": table, "wall_s": wall, "native_timeout_s": float(os.environ.get(
                   "HDHAIR_NATIVE_TIMEOUT", NATIVE_TIMEOUT_S)), "seed": args.seed, "seconds": args.seconds, "counts": counts,
               "families": FAMILIES, "time_limit_s": TIME_LIMIT_S, "cpu_count": os.cpu_count(),
               "machine": platform.machine(), "python": platform.python_version(),
               "peer_files": Path(args.peer).is_dir(),
               "started_utc": started, "load_avg_1min": load.summary()}
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
