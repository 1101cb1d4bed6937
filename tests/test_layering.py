"""One direction of imports: every import in kernels/, nets/, pipeline/, bench/ and scripts/
(module level and inside functions alike, read with ``ast``) against the layering table of
docs/ARCHITECTURE.md, and no import cycle between modules.

The table is the one source: a row names a room (a folder, or one file that a folder's own
row does not cover) and the rooms it may import (named, or "every room above", or "every
package room": the rows of kernels/, nets/ and pipeline/); the most specific row holding a
file is its room, and a room may always import itself. Rows run bottom to top, so a room
may only import rooms of earlier rows.
"""
from __future__ import annotations

import ast
import re
from pathlib import Path
from typing import Dict, List, Optional, Set, Tuple

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "ARCHITECTURE.md"
#: the top-level folders checked (tests/ may import anything)
TOPS = ("kernels", "nets", "pipeline", "bench", "scripts")
PACKAGES = ("kernels/", "nets/", "pipeline/")
SECTION = "## Layering"


# ---------------------------------------------------------------------- the rule table
def read_rules(text: str) -> Dict[str, Tuple[str, ...]]:
    """The layering table of the ``## Layering`` section: ``{room: rooms it may import}``,
    in the table's order (bottom to top). Raises ValueError on a malformed table."""
    if SECTION not in text:
        raise ValueError(f"no {SECTION!r} section")
    body = text.split(SECTION, 1)[1].split("\n## ", 1)[0]
    rules: Dict[str, Tuple[str, ...]] = {}
    for line in body.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")] if line.lstrip().startswith("|") else []
        if len(cells) < 2 or not cells[0].startswith("`"):
            continue  # not a table row, or the header / rule line
        room = cells[0].strip("`")
        if "every room above" in cells[1]:
            allowed = tuple(rules)
        elif "every package room" in cells[1]:
            allowed = tuple(r for r in rules if r.startswith(PACKAGES))
        else:
            allowed = tuple(re.findall(r"`([^`]+)`", cells[1]))
        if room in rules:
            raise ValueError(f"room {room} has two rows")
        late = [a for a in allowed if a not in rules]
        if late:
            raise ValueError(f"room {room} may import {late}, which are not rows above it")
        rules[room] = allowed
    if not rules:
        raise ValueError(f"no table rows in the {SECTION!r} section")
    return rules


def room_of(path: str, rules) -> Optional[str]:
    """The most specific room holding ``path`` (posix, relative to the root), or None."""
    best = None
    for room in rules:
        if path == room or (room.endswith("/") and path.startswith(room)):
            if best is None or len(room) > len(best):
                best = room
    return best


# ---------------------------------------------------------------------- the imports
def module_files(root: Path) -> Dict[str, str]:
    """``{dotted module name: path relative to root}`` of every .py file under TOPS."""
    mods = {}
    for top in TOPS:
        for p in sorted((root / top).rglob("*.py")):
            rel = p.relative_to(root)
            parts = list(rel.with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join(parts)] = rel.as_posix()
    return mods


def _target_path(name: str, mods: Dict[str, str]) -> str:
    """Path of module ``name`` (a folder path for one not written yet)."""
    if name in mods:
        return mods[name]
    return name.replace(".", "/") + "/"


def module_imports(root: Path) -> Dict[str, Set[Tuple[str, int]]]:
    """``{module: {(imported project module, line)}}`` for every module under TOPS: all
    ``import`` statements anywhere in the file, relative ones resolved; ``from P import n``
    counts as an import of ``P.n`` when that is a module, else of ``P``."""
    mods = module_files(root)
    out: Dict[str, Set[Tuple[str, int]]] = {}
    for mod, rel in mods.items():
        package = mod if rel.endswith("__init__.py") else mod.rpartition(".")[0]
        found = set()
        for node in ast.walk(ast.parse((root / rel).read_text(), filename=rel)):
            names: List[str] = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                    base_name = ".".join(base + ([node.module] if node.module else []))
                else:
                    base_name = node.module or ""
                for a in node.names:
                    sub = f"{base_name}.{a.name}"
                    names.append(sub if sub in mods else base_name)
            for n in names:
                if n.split(".")[0] in TOPS:
                    found.add((n, node.lineno))
        out[mod] = found
    return out


# ---------------------------------------------------------------------- the checks
def layering_problems(root: Path, rules) -> List[str]:
    """Every import under ``root`` that the rules forbid, and every module in no room."""
    mods = module_files(root)
    problems = []
    for mod, targets in sorted(module_imports(root).items()):
        src = mods[mod]
        room = room_of(src, rules)
        if room is None:
            problems.append(f"{src}: in no room of the layering table (add a row)")
            continue
        for target, line in sorted(targets):
            t_room = room_of(_target_path(target, mods), rules)
            if t_room == room:
                continue
            if t_room is None or t_room not in rules[room]:
                problems.append(f"{src}:{line}: imports {target} ({t_room or 'no room'}); "
                                f"{room} may import {', '.join(rules[room]) or 'nothing of the project'}")
    return problems


def import_cycles(root: Path) -> List[List[str]]:
    """The import cycles between modules under ``root`` (strongly connected components of
    more than one module, or a module importing itself), each sorted."""
    graph = {m: {t for t, _ in ts} for m, ts in module_imports(root).items()}
    index: Dict[str, int] = {}
    low: Dict[str, int] = {}
    stack: List[str] = []
    on_stack: Set[str] = set()
    cycles = []
    counter = [0]

    def visit(v):  # Tarjan's algorithm (recursion depth = longest import chain: small)
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in graph:
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1 or v in graph.get(v, ()):
                cycles.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return cycles


# ---------------------------------------------------------------------- the repository
@pytest.fixture(scope="module")
def rules():
    return read_rules(DOC.read_text())


def test_the_table_covers_the_tops_and_runs_bottom_to_top(rules):
    assert list(rules)[:2] == ["kernels/", "nets/"] and rules["kernels/"] == ()
    assert rules["nets/"] == ("kernels/",)
    for top in TOPS:
        if top != "pipeline":
            assert room_of(f"{top}/anything_new.py", rules) is not None, f"{top}/ has no row"
    assert room_of("pipeline/anything_new.py", rules) is None  # a new pipeline room needs its own row
    for room, allowed in rules.items():  # nothing of the packages imports bench/ or scripts/
        if not room.startswith(("bench", "scripts")):
            assert not [a for a in allowed if a.startswith(("bench", "scripts"))], room


def test_the_code_follows_the_layering(rules):
    problems = layering_problems(ROOT, rules)
    assert not problems, "imports against docs/ARCHITECTURE.md's layering:\n" + "\n".join(problems)


def test_no_import_cycles():
    cycles = import_cycles(ROOT)
    assert not cycles, "import cycles: " + "; ".join(" <-> ".join(c) for c in cycles)


# ---------------------------------------------------------------------- the checker can fail
def _tree(tmp_path: Path, files: Dict[str, str]) -> Path:
    for rel, text in files.items():
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    for top in TOPS:
        (tmp_path / top).mkdir(exist_ok=True)
    return tmp_path


def test_a_back_import_fails(tmp_path, rules):
    """The repository's own rules on a small tree: a clean tree passes; one back-import
    (io importing the job, even inside a function) and one kernel importing a net fail,
    each named with its file and line."""
    clean = {
        "kernels/__init__.py": "",
        "kernels/grid.py": "import numpy\n",
        "nets/__init__.py": "",
        "nets/model.py": "from kernels.grid import x\n",
        "pipeline/__init__.py": "from .job.run import run\n",
        "pipeline/io/__init__.py": "",
        "pipeline/io/formats.py": "from . import native\nfrom kernels import grid\n",
        "pipeline/io/native.py": "",
        "pipeline/job/__init__.py": "",
        "pipeline/job/run.py": "from pipeline.io.formats import save\nfrom nets.model import m\n",
    }
    root = _tree(tmp_path / "clean", clean)
    assert layering_problems(root, rules) == [] and import_cycles(root) == []

    bad = dict(clean)
    bad["pipeline/io/native.py"] = "def f():\n    from pipeline.job.run import run\n"
    bad["kernels/grid.py"] = "import numpy\nimport nets.model\n"
    problems = layering_problems(_tree(tmp_path / "bad", bad), rules)
    assert len(problems) == 2, problems
    assert problems[0].startswith("kernels/grid.py:2: imports nets.model (nets/)")
    assert problems[1].startswith("pipeline/io/native.py:2: imports pipeline.job.run (pipeline/job/)")
    # and both close cycles: job.run -> io.formats -> io.native -> job.run, kernels <-> nets
    assert sorted(import_cycles(tmp_path / "bad")) == [
        ["kernels.grid", "nets.model"], ["pipeline.io.formats", "pipeline.io.native", "pipeline.job.run"]]


def test_unknown_rooms_and_bad_tables_fail(tmp_path):
    rules = read_rules("## Layering\n\n| room | may import |\n| --- | --- |\n| `kernels/` | |\n"
                       "| `nets/` | `kernels/` |\n")
    root = _tree(tmp_path, {"kernels/a.py": "", "pipeline/x.py": "import kernels.a\n"})
    assert layering_problems(root, rules) == ["pipeline/x.py: in no room of the layering table (add a row)"]
    with pytest.raises(ValueError, match="not rows above it"):
        read_rules("## Layering\n\n| `kernels/` | `nets/` |\n| `nets/` | `kernels/` |\n")
    with pytest.raises(ValueError, match="two rows"):
        read_rules("## Layering\n\n| `kernels/` | |\n| `kernels/` | |\n")
    with pytest.raises(ValueError, match="no table rows"):
        read_rules("## Layering\n\nnothing here\n")
