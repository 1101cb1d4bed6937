"""The output folder of a run: checked before any work, locked against a second run,
and filled all-or-nothing.

Writing a set (:func:`commit`):

1. every file is written into a staging folder ``OUT/.partial-XXXX`` (same file system)
   and fsynced;
2. the previous set's ``manifest.json`` is removed (and the folder fsynced), so from here
   until step 4 the folder holds no manifest: an interrupted set is recognisable;
3. the files are moved into ``OUT`` one by one (``os.replace``), the folder is fsynced,
   and files of the previous set that the new one does not have are removed;
4. ``manifest.json`` (name -> bytes, sha256 of every file of the set) is written last,
   atomically, and the folder fsynced.

Staging folders that a killed run left behind are removed when the next run takes the
lock (:func:`clean_stale_staging`). The lock is ``flock`` on the output folder itself
(no lock file is left behind); it is re-entrant within one process.
"""
from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Dict, Iterator

MANIFEST = "manifest.json"
STAGING_PREFIX = ".partial-"
_HELD: Dict[str, list] = {}  # realpath -> [fd, depth]: locks this process holds
_move = os.replace  # one name for the moves (tests interrupt them here)


class OutputDirError(ValueError):
    """The output folder cannot be used (not a folder, not writable, locked)."""


def check_out_dir(out_dir) -> Path:
    """``out_dir`` as a Path, after checking it is (or can be created as) a writable
    folder; nothing is created. OutputDirError names the problem."""
    out = Path(out_dir)
    if str(out_dir) == "":
        raise OutputDirError("the output folder is an empty path")
    probe = out
    while not probe.exists():
        if probe.is_symlink():
            raise OutputDirError(f"output folder {out}: {probe} is a broken symbolic link")
        if probe.parent == probe:
            break
        probe = probe.parent
    if not probe.is_dir():
        raise OutputDirError(f"output folder {out}: {probe} exists and is not a folder")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise OutputDirError(f"output folder {out}: {probe} is not writable")
    return out


@contextlib.contextmanager
def out_dir_lock(out_dir) -> Iterator[Path]:
    """Create ``out_dir`` and hold an exclusive lock on it for the block; OutputDirError
    at once when another run (another process) holds it."""
    out = check_out_dir(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    key = os.path.realpath(out)
    if key in _HELD:
        _HELD[key][1] += 1
        try:
            yield out
        finally:
            _HELD[key][1] -= 1
        return
    fd = os.open(key, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as exc:
        os.close(fd)
        if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
            raise OutputDirError(f"output folder {out} is in use by another hdhair run (locked); "
                                 "wait for it or choose another folder") from None
        raise
    _HELD[key] = [fd, 1]
    try:
        yield out
    finally:
        _HELD[key][1] -= 1
        if _HELD[key][1] == 0:
            del _HELD[key]
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)


def fsync_path(path) -> None:
    """fsync a file or a folder by path."""
    fd = os.open(path, os.O_RDONLY | (getattr(os, "O_DIRECTORY", 0) if os.path.isdir(path) else 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def clean_stale_staging(out_dir: Path) -> list:
    """Remove ``.partial-*`` staging folders (call with the lock held); their names."""
    gone = []
    for p in Path(out_dir).glob(STAGING_PREFIX + "*"):
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
            gone.append(p.name)
    return gone


def new_staging(out_dir: Path) -> Path:
    """A fresh staging folder inside ``out_dir``."""
    return Path(tempfile.mkdtemp(dir=out_dir, prefix=STAGING_PREFIX))


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def read_manifest(out_dir) -> Dict:
    """The folder's manifest (``{}`` when there is none or it is unreadable)."""
    try:
        return json.loads((Path(out_dir) / MANIFEST).read_text())
    except (OSError, ValueError):
        return {}


def commit(staged: Dict[str, Path], out_dir: Path) -> Dict[str, Path]:
    """Move the staged files (name -> path inside the staging folder) into ``out_dir``
    with a manifest written last (steps 2-4 of the module docstring); name -> final
    path, the manifest included as ``"manifest"``."""
    old = set(read_manifest(out_dir).get("files", {}))
    entries = {}
    for name, p in staged.items():
        fsync_path(p)
        entries[p.name] = {"bytes": p.stat().st_size, "sha256": _sha256(p)}
    for d in {p.parent for p in staged.values()}:
        fsync_path(d)
    man = out_dir / MANIFEST
    if man.exists():
        man.unlink()
        fsync_path(out_dir)
    final = {}
    for name, p in staged.items():
        dst = out_dir / p.name
        _move(p, dst)
        final[name] = dst
    for stale in sorted(old - set(entries) - {MANIFEST}):
        if os.path.basename(stale) != stale or stale.startswith("."):
            continue  # only plain names of an earlier set, never anything else
        q = out_dir / stale
        if q.is_file() and q.parent == out_dir:
            q.unlink()
    fsync_path(out_dir)
    from pipeline.io.atomic import atomic_write

    with atomic_write(man, "w") as f:
        json.dump({"complete": True, "written_by": "hdhair run", "files": entries}, f, indent=2)
    fsync_path(out_dir)
    final["manifest"] = man
    return final
