"""A seeded, bounded byte-mutation fuzz run over every reader (bench/fuzz_readers.py's
seeds and mutation families: bit flips, truncation, huge/negative counts, NaN/inf, junk):
every input gives a StrandFileError or valid strands with finite points and attributes
(USD/Alembic children are stopped at the bench's ``NATIVE_TIMEOUT_S``, which is a clean
error). The 5 s limit per input is the bench's to measure, in its worker subprocess:
``python bench/fuzz_readers.py --counts N --formats F --json OUT``."""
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
    monkeypatch.setenv("HDHAIR_NATIVE_TIMEOUT", str(fuzz.NATIVE_TIMEOUT_S))
    assert len(seeds[ext]) >= 3
    p = tmp_path / f"input{ext}"
    seen = {}
    for k, (family, data) in enumerate(fuzz.inputs(seeds, ext, COUNTS[ext], seed=0)):
        p.write_bytes(data)
        outcome = fuzz.check_file(p)
        assert outcome in ("clean", "valid"), f"input {k} ({family}): {outcome}"
        seen[outcome] = seen.get(outcome, 0) + 1
    # the mutants reach both sides: some are refused, some still parse
    assert seen.get("clean", 0) > COUNTS[ext] // 4, seen


def test_mutation_families_are_seeded(seeds):
    a = [d for _, d in fuzz.inputs(seeds, ".hair", 50, seed=1)]
    b = [d for _, d in fuzz.inputs(seeds, ".hair", 50, seed=1)]
    c = [d for _, d in fuzz.inputs(seeds, ".hair", 50, seed=2)]
    assert a == b and a != c
    assert sum(x not in seeds[".hair"] for x in a) >= 45  # nearly every input differs from its seed


def test_bench_table_counts_every_input(tmp_path):
    """The bench's worker loop: every input lands in one outcome column, the slowest
    inputs are sorted and named, and the load average is sampled."""
    load = fuzz.LoadSampler(every_s=0.0)
    table = fuzz.run({".obj": 40, ".hair": 40}, seed=3, load=load)
    for ext, row in table.items():
        assert row["inputs"] == 40
        assert sum(row[k] for k in ("clean", "valid", "other", "segfault", "nonfinite")) + \
            sum(e["outcome"] == "timeout" for e in row["examples"]) == 40, (ext, row)
        assert row["clean"] > 0 and row["valid"] > 0, (ext, row)
        secs = [c["seconds"] for c in row["slowest"]]
        assert len(secs) == 5 and secs == sorted(secs, reverse=True) and secs[0] == round(row["max_s"], 3)
        assert all(0 <= c["input"] < 40 and c["family"] in fuzz.FAMILIES for c in row["slowest"])
    summary = load.summary()
    assert summary["samples"] == 80 and 0 <= summary["min"] <= summary["mean"] <= summary["max"]
