"""The runs folder of ``hdhair serve``: one folder per run, created all-or-nothing, and the
state of every run as the files on disk say it after a restart.

Layout of ``RUNS/<id>/`` (``id`` from :func:`secrets.token_urlsafe`, 128 bits)::

    request.json   options, creation time (written before the folder appears under its id)
    photo.png      the uploaded photo, decoded, checked and re-encoded losslessly
    mask_input.png the uploaded hair mask (0/255), when one was sent
    early/         mask.png, preprocess.png as soon as preprocessing is done
    out/           the run's output folder, filled all-or-nothing by ``pipeline.run``
                   (:mod:`pipeline.job.outputs`): done only once out/manifest.json exists
    error.json     why the run failed (or that the server stopped during it)

A new run is assembled in ``RUNS/.new-XXXX`` and renamed to its id, so a run folder either
exists whole or not at all; a server that restarts removes the ``.new-*`` leftovers and marks
every run that has neither a manifest nor an error as failed ("interrupted"), removing its
partial outputs: a half-written run is never served as done.
"""
from __future__ import annotations

import json
import os
import re
import secrets
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional

from pipeline.job.outputs import MANIFEST, read_manifest

#: a run id: 22 URL-safe characters (128 random bits)
ID_RE = re.compile(r"^[A-Za-z0-9_-]{22}$")
#: files shown while a run is still running (written by the worker after preprocessing)
EARLY_FILES = ("mask.png", "preprocess.png")
INTERRUPTED = "interrupted: the server stopped during this run; start it again"


@dataclass
class RunState:
    """What ``GET /api/runs/{id}`` reports of one run (kept in memory, rebuilt from disk)."""

    id: str
    created: float
    options: Dict
    status: str = "queued"  # queued | running | done | failed
    stage: Optional[str] = None
    stages: List[Dict] = field(default_factory=list)  # [{"name", "started", "seconds"}]
    error: Optional[str] = None
    finished: Optional[float] = None
    has_mask: bool = False


def new_run_id() -> str:
    return secrets.token_urlsafe(16)


def _write_json(path: Path, obj) -> None:
    from pipeline.io.atomic import atomic_write

    with atomic_write(path, "w") as f:
        json.dump(obj, f, indent=2)


class RunStore:
    """The runs folder ``root`` (created when missing)."""

    def __init__(self, root):
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)

    def run_dir(self, rid: str) -> Optional[Path]:
        """The folder of run ``rid``, or None for an id of the wrong form or no such run."""
        if not isinstance(rid, str) or not ID_RE.match(rid):
            return None
        d = self.root / rid
        return d if (d / "request.json").is_file() else None

    def create(self, photo_png: bytes, mask_png: Optional[bytes], options: Dict) -> RunState:
        """A new run folder holding the inputs (all-or-nothing); its :class:`RunState`."""
        tmp = Path(tempfile.mkdtemp(dir=self.root, prefix=".new-"))
        try:
            (tmp / "photo.png").write_bytes(photo_png)
            if mask_png is not None:
                (tmp / "mask_input.png").write_bytes(mask_png)
            rid = new_run_id()
            state = RunState(rid, time.time(), dict(options), has_mask=mask_png is not None)
            _write_json(tmp / "request.json", {"id": rid, "created": state.created, "options": state.options,
                                               "mask": mask_png is not None})
            os.chmod(tmp, 0o755)
            os.rename(tmp, self.root / rid)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return state

    def is_done(self, rid: str) -> bool:
        """True when the run's outputs are complete: ``out/manifest.json`` exists, says so,
        and every file it lists is there with its size."""
        d = self.run_dir(rid)
        if d is None:
            return False
        man = read_manifest(d / "out")
        if not man.get("complete") or not isinstance(man.get("files"), dict):
            return False
        for name, e in man["files"].items():
            p = d / "out" / name
            if not (p.is_file() and isinstance(e, dict) and p.stat().st_size == e.get("bytes")):
                return False
        return True

    def files(self, rid: str, status: str) -> List[str]:
        """Names of the files of run ``rid`` that may be downloaded now."""
        d = self.run_dir(rid)
        if d is None:
            return []
        if status == "done":
            return sorted(read_manifest(d / "out").get("files", {}))
        return [n for n in EARLY_FILES if (d / "early" / n).is_file()]

    def file_path(self, rid: str, name: str, status: str) -> Optional[Path]:
        """The path of file ``name`` of run ``rid`` when it is one of :meth:`files` (the
        name is looked up, never joined as given)."""
        names = self.files(rid, status)
        if name not in names:
            return None
        d = self.run_dir(rid)
        return d / ("out" if status == "done" else "early") / names[names.index(name)]

    def fail(self, rid: str, message: str) -> None:
        """Record that run ``rid`` failed (``error.json``) and remove its partial outputs."""
        d = self.run_dir(rid)
        if d is None:
            return
        _write_json(d / "error.json", {"error": message, "finished": time.time()})
        if not self.is_done(rid):
            shutil.rmtree(d / "out", ignore_errors=True)

    def recover(self) -> List[RunState]:
        """Every run on disk, after a (re)start: done (manifest), failed (``error.json``), or
        interrupted (neither: marked failed, partial outputs removed); ``.new-*`` removed."""
        for p in self.root.glob(".new-*"):
            shutil.rmtree(p, ignore_errors=True)
        states = []
        for d in sorted(self.root.iterdir()):
            if not ID_RE.match(d.name) or not (d / "request.json").is_file():
                continue
            try:
                req = json.loads((d / "request.json").read_text())
            except (OSError, ValueError):
                continue
            st = RunState(d.name, float(req.get("created", 0)), req.get("options", {}), has_mask=bool(req.get("mask")))
            if self.is_done(d.name):
                st.status, st.finished = "done", (d / "out" / MANIFEST).stat().st_mtime
            else:
                try:
                    err = json.loads((d / "error.json").read_text())
                except (OSError, ValueError):
                    self.fail(d.name, INTERRUPTED)
                    err = {"error": INTERRUPTED, "finished": time.time()}
                st.status, st.error, st.finished = "failed", str(err.get("error")), float(err.get("finished", 0))
                shutil.rmtree(d / "out", ignore_errors=True)
            states.append(st)
        return states

    def remove(self, rid: str) -> None:
        d = self.run_dir(rid)
        if d is not None:
            shutil.rmtree(d, ignore_errors=True)
