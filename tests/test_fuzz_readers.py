"""A seeded, bounded byte-mutation fuzz run over every reader (bench/fuzz_readers.py's
seeds and mutation families: bit flips, truncation, huge/negative counts, NaN/inf, junk):
every input gives a StrandFileError or valid strands with finite points and attributes,
and none takes 5 s (USD/Alembic children are stopped at 4 s, which is a clean error).
Long runs with the per-format table: ``python bench/fuzz_readers.py --seconds N``."""
import time

import pytest

from extras import need_module, shared_data
from script_loader import load_script

fuzz = load_script("bench/fuzz_readers.py", "fuzz_readers")

#: inputs per format in CI (about 3,000 in all)
COUNTS = {".data": 500, ".bin": 200, ".hair": 500, ".ply": 400, ".obj": 200, ".npz": 400, ".glb": 200,
          ".usda": 120, ".usdc": 150, ".abc": 150}
EXTRA = {".usda": ("pxr", "usd"), ".usdc": ("pxr", "usd"), ".abc": ("alembic3d", "alembic")}


@pytest.fixture(scope="module")
def seeds(tmp_path_factory):
    return fuzz.seed_files(tmp_path_factory.mktemp("seeds"), shared_data("peer-hair"))


@pytest.mark.parametrize("ext", list(COUNTS))
def test_mutants_give_clean_errors_or_finite_strands(ext, seeds, tmp_path, monkeypatch):
    if ext in EXTRA:
        need_module(*EXTRA[ext])
    monkeypatch.setenv("HDHAIR_NATIVE_TIMEOUT", "4")
    assert len(seeds[ext]) >= 3
    p = tmp_path / f"input{ext}"
    seen = {}
    for k, (family, data) in enumerate(fuzz.inputs(seeds, ext, COUNTS[ext], seed=0)):
        p.write_bytes(data)
        t0 = time.perf_counter()
        outcome = fuzz.check_file(p)
        dt = time.perf_counter() - t0
        assert outcome in ("clean", "valid"), f"input {k} ({family}): {outcome}"
        assert dt < 5.0, f"input {k} ({family}) took {dt:.1f} s"
        seen[outcome] = seen.get(outcome, 0) + 1
    # the mutants reach both sides: some are refused, some still parse
    assert seen.get("clean", 0) > COUNTS[ext] // 4, seen


def test_mutation_families_are_seeded(seeds):
    a = [d for _, d in fuzz.inputs(seeds, ".hair", 50, seed=1)]
    b = [d for _, d in fuzz.inputs(seeds, ".hair", 50, seed=1)]
    c = [d for _, d in fuzz.inputs(seeds, ".hair", 50, seed=2)]
    assert a == b and a != c
    assert sum(x not in seeds[".hair"] for x in a) >= 45  # nearly every input differs from its seed
