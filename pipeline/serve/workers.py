"""Worker processes of ``hdhair serve``: each loads the networks once, then runs
``pipeline.run`` on one queued run after another, reporting every stage to the server.

The processes are started with ``spawn`` (no fork of a process holding threads) and die
with the server (``PR_SET_PDEATHSIG``, Linux), so a killed server leaves no worker writing
into a run folder. Messages to the server (``events``), as tuples:

    ("ready", worker, None)          networks loaded
    ("started", run_id, worker)      the run began
    ("stage", run_id, name)          a stage of pipeline.run began
    ("early", run_id, [names])       mask.png / preprocess.png written to early/
    ("done", run_id, timings)        outputs committed (out/manifest.json exists)
    ("failed", run_id, message)      the run failed: a message for the user
"""
from __future__ import annotations

import os
import signal
import sys
import traceback
from pathlib import Path


def _die_with_parent(parent: int) -> None:
    """Ask Linux to SIGKILL this process when its parent exits (no-op elsewhere), and exit
    now when the parent (pid ``parent``) is already gone (it died while we started)."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # no prctl (not Linux): the parent-pid check below remains
        pass
    if os.getppid() != parent:
        os._exit(0)


def preload(device=None) -> None:
    """Load the shipped networks into the per-process caches of ``pipeline.job.run`` and
    ``pipeline.photo.segment`` (the first run then starts without loading them)."""
    from nets.growingnet import load_growingnet
    from nets.irhairnet import load_irhairnet
    from pipeline.job.models import cached_model
    from pipeline.job.run import _resolve_device, _weights_path
    from pipeline.photo.segment import load_segmenter

    dev = _resolve_device(device)
    cached_model(load_irhairnet, _weights_path(None, "irhairnet.pt"), dev)
    cached_model(load_growingnet, _weights_path(None, "growingnet.pt"), dev)
    load_segmenter()


def write_early(inputs, early: Path) -> list:
    """The hair mask and the preprocessing debug sheet of ``inputs`` into ``early/``
    (each written atomically); their names."""
    from pipeline.job.run import write_mask_png
    from pipeline.photo.debug_sheet import debug_sheet

    early.mkdir(exist_ok=True)
    names = []
    if getattr(inputs, "mask_photo", None) is not None:
        tmp = early / ".mask.tmp.png"
        write_mask_png(inputs.mask_photo, tmp)
        os.replace(tmp, early / "mask.png")
        names.append("mask.png")
    debug_sheet(inputs, early / "preprocess.png")  # atomic
    names.append("preprocess.png")
    return names


def user_message(exc: BaseException) -> str:
    """What a user is told of a failed run: the message of the project's own errors (they
    name the problem), the type and message of anything else."""
    from pipeline.io.errors import MissingExtraError

    if isinstance(exc, (ValueError, MissingExtraError)):
        return str(exc)
    return f"{type(exc).__name__}: {exc}"


def worker_main(index: int, jobs, events, device, threads: int, parent: int) -> None:
    """Body of worker process ``index`` of the server process ``parent``: load, then serve
    ``jobs`` until a None arrives."""
    _die_with_parent(parent)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C goes to the server, which stops us
    import torch

    if threads > 0:
        torch.set_num_threads(threads)
    from pipeline.job.run import run

    try:
        preload(device)
    except Exception as exc:  # the first run reports the same error to its user
        print(f"hdhair serve: worker {index}: preloading the networks failed: {exc}", file=sys.stderr)
    events.put(("ready", index, None))
    while True:
        job = jobs.get()
        if job is None:
            return
        rid, run_dir, opts = job
        run_dir = Path(run_dir)
        events.put(("started", rid, index))
        try:
            def progress(name, rid=rid):
                events.put(("stage", rid, name))

            def inputs_ready(inputs, rid=rid):
                events.put(("early", rid, write_early(inputs, run_dir / "early")))

            mask = run_dir / "mask_input.png"
            res = run(str(run_dir / "photo.png"), mask=str(mask) if mask.is_file() else None,
                      out_dir=run_dir / "out", device=device, progress=progress, inputs_ready=inputs_ready,
                      **opts)
            events.put(("done", rid, dict(res.report.get("timings_s", {}))))
        except Exception as exc:  # noqa: BLE001  (every failure is the user's to read)
            from pipeline.io.errors import MissingExtraError

            if not isinstance(exc, (ValueError, MissingExtraError)):
                traceback.print_exc()
            events.put(("failed", rid, user_message(exc)))
