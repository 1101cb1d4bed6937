"""The state of ``hdhair serve``: the runs (in memory, rebuilt from the runs folder at start),
the bounded queue, the worker processes and the time-to-live sweep.

``submit`` refuses a run (:class:`QueueFull`, answered 503 with ``Retry-After``) when
``queue`` runs already wait; one thread reads the workers' events and updates the runs,
replaces a worker that died (its run is marked failed) and removes finished runs older than
the time to live.
"""
from __future__ import annotations

import math
import multiprocessing
import os
import queue as queue_mod
import sys
import threading
import time
from dataclasses import asdict
from typing import Dict, List, Optional

from .store import RunState, RunStore

#: the stages of pipeline.run in order, with their share of a typical run's time (CPU); a
#: stage a run skips (``fit``, ``fit_cover`` with fit=False) is simply never begun
STAGE_WEIGHTS = {"preprocess": 0.12, "irhairnet": 0.47, "fit": 0.05, "grow": 0.15, "fit_cover": 0.05,
                 "curl": 0.03, "groom": 0.03, "metrics": 0.04, "write": 0.06}


class QueueFull(RuntimeError):
    """``queue`` runs already wait; ``retry_after`` seconds is a guess of when one starts."""

    def __init__(self, message: str, retry_after: int):
        super().__init__(message)
        self.retry_after = retry_after


def _stage_key(name: str) -> str:
    return "grow" if name.startswith("grow_") else name


def progress_of(st: RunState) -> float:
    """Fraction in [0, 1] of the run done, from the stages begun (:data:`STAGE_WEIGHTS`)."""
    if st.status == "done":
        return 1.0
    if not st.stages:
        return 0.0
    keys = list(STAGE_WEIGHTS)
    known = [_stage_key(x["name"]) for x in st.stages if _stage_key(x["name"]) in keys]
    if not known:
        return 0.0
    return round(sum(STAGE_WEIGHTS[k] for k in keys[:keys.index(known[-1])]), 3)


class Service:
    """Runs, queue and workers of one server.

    Args:
        store: the runs folder.
        workers: worker processes (each loads the networks once).
        queue: runs that may wait for a worker; one more is refused with 503.
        ttl_s: finished runs older than this many seconds are removed (0: kept).
        device: passed to ``pipeline.run`` (None: CUDA when available).
        threads: torch threads per worker (0: torch's default).
    """

    def __init__(self, store: RunStore, workers: int = 1, queue: int = 8, ttl_s: float = 86400.0,
                 device: Optional[str] = None, threads: int = 0):
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        if queue < 0:
            raise ValueError(f"queue must be >= 0, got {queue}")
        self.store, self.n_workers, self.queue_limit, self.ttl_s = store, workers, queue, float(ttl_s)
        self.device, self.threads = device, threads
        self.lock = threading.Lock()
        self.runs: Dict[str, RunState] = {s.id: s for s in store.recover()}
        self.order: List[str] = []  # queued run ids, oldest first
        self.reserved = 0  # uploads being checked that hold a queue place
        self.recent_s: List[float] = []  # durations of the last runs (Retry-After)
        self._ctx = multiprocessing.get_context("spawn")
        self._jobs = self._ctx.Queue()
        self._events = self._ctx.Queue()
        self._procs: List = [None] * workers
        self._busy: Dict[int, str] = {}  # worker -> run id
        self._stop = threading.Event()
        self._thread: Optional[threading.Thread] = None
        self.ready_workers = 0

    # ------------------------------------------------------------ lifecycle
    def start(self) -> None:
        for i in range(self.n_workers):
            self._spawn(i)
        self.sweep()
        self._thread = threading.Thread(target=self._pump, name="hdhair-serve-events", daemon=True)
        self._thread.start()

    def _spawn(self, i: int) -> None:
        from .workers import worker_main

        threads = self.threads or max(1, (os.cpu_count() or 1) // self.n_workers)
        p = self._ctx.Process(target=worker_main, args=(i, self._jobs, self._events, self.device, threads, os.getpid()),
                              name=f"hdhair-worker-{i}", daemon=True)
        p.start()
        self._procs[i] = p

    def stop(self) -> None:
        """Stop the workers (a run in progress is interrupted and marked failed)."""
        self._stop.set()
        for p in self._procs:
            if p is not None and p.is_alive():
                p.terminate()
        for p in self._procs:
            if p is not None:
                p.join(5)
        with self.lock:
            for st in self.runs.values():
                if st.status in ("queued", "running"):
                    self._fail(st, "interrupted: the server was stopped; start the run again")

    # ------------------------------------------------------------ runs
    def reserve(self) -> None:
        """Hold a queue place for an upload being checked; QueueFull when none is left."""
        with self.lock:
            if len(self.order) + self.reserved >= self.queue_limit:
                raise QueueFull(f"the queue is full ({self.queue_limit} runs waiting); try again later",
                                self._retry_after())
            self.reserved += 1

    def release(self) -> None:
        with self.lock:
            self.reserved -= 1

    def _retry_after(self) -> int:
        per_run = sorted(self.recent_s)[len(self.recent_s) // 2] if self.recent_s else 20.0
        return max(1, math.ceil(per_run * max(1, len(self.order)) / self.n_workers))

    def submit(self, state: RunState) -> None:
        """Queue a run created by the store (its queue place reserved)."""
        with self.lock:
            self.reserved -= 1
            self.runs[state.id] = state
            self.order.append(state.id)
        self._jobs.put((state.id, str(self.store.root / state.id), dict(state.options)))

    def get(self, rid: str) -> Optional[RunState]:
        with self.lock:
            return self.runs.get(rid)

    def describe(self, rid: str) -> Optional[Dict]:
        """The ``GET /api/runs/{id}`` answer, or None for an unknown run."""
        with self.lock:
            st = self.runs.get(rid)
            if st is None:
                return None
            d = asdict(st)
            d["position"] = self.order.index(rid) + 1 if rid in self.order else 0
        d["progress"] = progress_of(st)
        d["files"] = self.store.files(rid, st.status)
        d.pop("has_mask")
        d["mask_given"] = st.has_mask
        return d

    def _fail(self, st: RunState, message: str) -> None:
        st.status, st.error, st.finished = "failed", message, time.time()
        if st.id in self.order:
            self.order.remove(st.id)
        self.store.fail(st.id, message)

    # ------------------------------------------------------------ events
    def _handle(self, kind: str, rid, arg) -> None:
        if kind == "ready":
            self.ready_workers += 1
            return
        with self.lock:
            st = self.runs.get(rid)
            if st is None:
                return
            now = time.time()
            if kind == "started":
                self._busy[arg] = rid
                if rid in self.order:
                    self.order.remove(rid)
                st.status = "running"
            elif kind == "stage":
                if st.stages:
                    st.stages[-1]["seconds"] = round(now - st.stages[-1]["started"], 3)
                st.stage = arg
                st.stages.append({"name": arg, "started": now, "seconds": None})
            elif kind == "done":
                if st.stages:
                    st.stages[-1]["seconds"] = round(now - st.stages[-1]["started"], 3)
                self._release_worker(rid)
                if self.store.is_done(rid):
                    st.status, st.finished, st.stage = "done", now, None
                    self.recent_s = (self.recent_s + [now - st.stages[0]["started"] if st.stages else 0.0])[-9:]
                else:
                    self._fail(st, "the run ended without a complete set of outputs")
            elif kind == "failed":
                self._release_worker(rid)
                self._fail(st, str(arg))

    def _release_worker(self, rid: str) -> None:
        for w, r in list(self._busy.items()):
            if r == rid:
                del self._busy[w]

    def _check_workers(self) -> None:
        for i, p in enumerate(self._procs):
            if p is not None and not p.is_alive() and not self._stop.is_set():
                with self.lock:
                    rid = self._busy.pop(i, None)
                    if rid is not None and rid in self.runs:
                        self._fail(self.runs[rid], f"the worker process running this run died "
                                                   f"(exit code {p.exitcode}); start the run again")
                print(f"hdhair serve: worker {i} exited with code {p.exitcode}; starting a new one",
                      file=sys.stderr, flush=True)
                self._spawn(i)

    def sweep(self) -> List[str]:
        """Remove finished runs older than the time to live; their ids."""
        if self.ttl_s <= 0:
            return []
        cutoff = time.time() - self.ttl_s
        with self.lock:
            old = [r for r, st in self.runs.items()
                   if st.status in ("done", "failed") and (st.finished or st.created) < cutoff]
            for r in old:
                del self.runs[r]
        for r in old:
            self.store.remove(r)
        return old

    def _pump(self) -> None:
        last_sweep = time.monotonic()
        every = min(60.0, max(1.0, self.ttl_s / 4)) if self.ttl_s > 0 else None
        while not self._stop.is_set():
            try:
                msg = self._events.get(timeout=0.5)
            except queue_mod.Empty:
                msg = None
            except (EOFError, OSError):
                return
            if msg is not None:
                try:
                    self._handle(*msg)
                except Exception as exc:  # noqa: BLE001  (keep serving)
                    print(f"hdhair serve: event {msg[:2]} failed: {exc}", file=sys.stderr, flush=True)
            self._check_workers()
            if every is not None and time.monotonic() - last_sweep > every:
                last_sweep = time.monotonic()
                self.sweep()
