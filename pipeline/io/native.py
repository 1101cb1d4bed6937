"""USD and Alembic files read with their native libraries (``pxr``, ``alembic3d``), with a
crash or a hang of the library kept out of this process.

:func:`read_raw` ``(kind, path)`` with ``kind`` "usd" or "abc":

1. :func:`own_file` ``(path)``: a file this project wrote holds exactly one marker
   ``HDHAIR-CRC32:<8 hex digits>`` (the writers put it in the USD layer's
   ``customLayerData`` and in the Alembic curves' user properties, through
   :func:`marker_placeholder` and :func:`seal`) and the CRC-32 of the file with those 8
   digits set back to the placeholder matches them. Such a file is read in this process.
   The checksum catches damage, not forgery: ``HDHAIR_ISOLATE_ALL=1`` isolates every file
   (for a service that reads uploads).
2. Any other file is read in a child process: this module runs as a script (the standard
   library and numpy only at import time, never torch or warp) serving requests, and
   forks once per file (a read costs about 70 ms for USD, 35 ms for Alembic, against 1-3
   ms in this process: the fork, and the library's plugin set-up in every fork), with a
   time limit of ``HDHAIR_NATIVE_TIMEOUT`` seconds (default :data:`DEFAULT_TIMEOUT_S`)
   and an address-space limit of the read budget plus :data:`CHILD_BASE_BYTES`. The fork
   writes the raw arrays into an ``.npz`` (read back without pickle). A fork past its
   limit is killed and the answer given at once; it is reaped later, since freeing the
   gigabytes that a damaged file made the library allocate can take seconds.
3. A crash (signal), a time-out or an error in the child becomes :class:`NativeReadError`
   with a one-line problem; the readers (:mod:`.usd`, :mod:`.alembic`) turn it into a
   :class:`~pipeline.io.errors.StrandFileError` naming the file.

Raw result: ``{"parts": [part, ...], "meta": {...}}``; a part is one curves prim/object:
``pts (P, 3)`` float64 in file units with its transforms applied, ``counts (S,)`` int64,
``widths (P,)`` float64 file units or None, ``color (S, 3)``, ``guide (S,)``,
``group_id (S,)`` float64 or None, ``units`` (Alembic ``hdhair_units`` or None) and
``name``. USD meta: ``mpu`` (metersPerUnit, USD's fallback when not authored),
``mpu_authored``, ``zup``; both: ``notes`` (warnings for the caller to issue).
"""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import tempfile
import zlib

import numpy as np

MARKER = b"HDHAIR-CRC32:"
PLACEHOLDER = b"q7Zx3Kp9"  # no repeated bytes: compressors keep it as literal bytes
DEFAULT_TIMEOUT_S = 120.0
CHILD_BASE_BYTES = 2 << 30  # the interpreter, numpy and the native library themselves
_KEYS = ("pts", "counts", "widths", "color", "guide", "group_id")
_LIBRARY = {"usd": "USD (pxr)", "abc": "Alembic"}


class NativeReadError(Exception):
    """The native library could not read the file; ``problem`` says why."""

    def __init__(self, problem: str):
        self.problem = str(problem)
        super().__init__(self.problem)


# ------------------------------------------------------------------ own files


def marker_placeholder() -> str:
    """The marker string a writer stores; :func:`seal` fills in the checksum."""
    return (MARKER + PLACEHOLDER).decode("ascii")


def _checksum(data: bytes, at: int) -> str:
    sealed = data[:at] + PLACEHOLDER + data[at + len(PLACEHOLDER):]
    return f"{zlib.crc32(sealed) & 0xFFFFFFFF:08x}"


def seal(path) -> None:
    """Write the file's checksum into its marker (in place; the file must hold the
    placeholder marker exactly once, as the writers leave it)."""
    with open(path, "rb") as f:
        data = f.read()
    full = MARKER + PLACEHOLDER
    if data.count(full) != 1:
        raise NativeReadError(f"the written file holds its marker {data.count(full)} times, not once")
    at = data.index(full) + len(MARKER)
    with open(path, "r+b") as f:
        f.seek(at)
        f.write(_checksum(data, at).encode("ascii"))
        f.flush()
        os.fsync(f.fileno())


def own_file(path) -> bool:
    """True when ``path`` holds one intact marker whose checksum matches (see step 1)."""
    if os.environ.get("HDHAIR_ISOLATE_ALL", "") not in ("", "0"):
        return False
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError:
        return False
    if data.count(MARKER) != 1:
        return False
    at = data.index(MARKER) + len(MARKER)
    digits = data[at:at + len(PLACEHOLDER)]
    if not re.fullmatch(rb"[0-9a-f]{8}", digits):
        return False
    return digits.decode("ascii") == _checksum(data, at)


# ------------------------------------------------------------------ helpers


def _per_strand_from_points(values: np.ndarray, counts: np.ndarray):
    """(S, ...) values from per-point ones when each strand's points agree, else None."""
    if counts.size == 0:
        return values[:0]
    if (counts == 0).any():
        return None
    first = values[np.concatenate([[0], np.cumsum(counts)[:-1]])]
    return first if np.array_equal(np.repeat(first, counts, axis=0), values) else None


# ------------------------------------------------------------------ USD


def _usd_primvar(primvar, counts, S, P, UsdGeom, width):
    """A primvar's values per strand (S, ...) float64, or None."""
    if not primvar or not primvar.HasAuthoredValue():
        return None
    vals = np.asarray(primvar.ComputeFlattened(), np.float64)
    if vals.size % width:
        return None
    vals = vals.reshape(-1, width) if width > 1 else vals.reshape(-1)
    interp = primvar.GetInterpolation()
    if interp == UsdGeom.Tokens.constant and len(vals) == 1:
        return np.repeat(vals, S, axis=0)
    if interp == UsdGeom.Tokens.uniform and len(vals) == S:
        return vals
    if interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying) and len(vals) == P:
        return _per_strand_from_points(vals, counts)
    return None


def _usd_raw(path) -> dict:
    from pxr import Usd, UsdGeom

    try:
        stage = Usd.Stage.Open(path, Usd.Stage.LoadAll)
    except Exception as exc:  # pxr raises Tf.ErrorException
        m = re.findall(r"'([^']+)'", str(exc))
        raise NativeReadError(f"not a readable USD file ({m[-1] if m else 'USD error'})") from None
    if stage is None:
        raise NativeReadError("not a readable USD file")
    meta = {"mpu": float(UsdGeom.GetStageMetersPerUnit(stage)),
            "mpu_authored": bool(stage.HasAuthoredMetadata("metersPerUnit")),
            "zup": UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z, "notes": []}
    parts = []
    cache = UsdGeom.XformCache()
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.BasisCurves):
            continue
        c = UsdGeom.BasisCurves(prim)
        name = str(prim.GetPath())
        ctype, wrap, basis = c.GetTypeAttr().Get(), c.GetWrapAttr().Get(), c.GetBasisAttr().Get()
        if wrap == UsdGeom.Tokens.periodic:
            raise NativeReadError(f"{name}: periodic (closed) curves are not strands")
        if ctype != UsdGeom.Tokens.linear:
            if basis == UsdGeom.Tokens.catmullRom and wrap == UsdGeom.Tokens.pinned:
                meta["notes"].append(f"{name}: pinned Catmull-Rom curves read as polylines through "
                                     "their control points, which the curves pass through")
            else:
                raise NativeReadError(f"{name}: {ctype} {wrap} curves with basis {basis}; only linear "
                                      "and pinned Catmull-Rom curves can be read as strands")
        counts = np.asarray(c.GetCurveVertexCountsAttr().Get() or [], np.int64).reshape(-1)
        pts = np.asarray(c.GetPointsAttr().Get() or [], np.float64)
        if pts.size % 3:
            raise NativeReadError(f"{name}: points are not 3-vectors")
        pts = pts.reshape(-1, 3)
        if counts.size and counts.min() < 0:
            raise NativeReadError(f"{name}: negative curveVertexCounts")
        if int(counts.sum()) != len(pts):
            raise NativeReadError(f"{name}: curveVertexCounts add up to {int(counts.sum())} but there "
                                  f"are {len(pts)} points")
        m = np.array(cache.GetLocalToWorldTransform(prim), np.float64)  # row-vector convention
        pts = pts @ m[:3, :3] + m[3, :3]
        w = c.GetWidthsAttr().Get()
        widths = None
        if w is not None and len(w) == len(pts) and c.GetWidthsInterpolation() == UsdGeom.Tokens.vertex:
            # a width is a length: scaled by the transform's mean axis scale
            widths = np.asarray(w, np.float64).reshape(-1) * abs(np.linalg.det(m[:3, :3])) ** (1 / 3)
        pv = UsdGeom.PrimvarsAPI(prim)
        S, P = counts.size, len(pts)
        parts.append({"pts": pts, "counts": counts, "widths": widths, "units": None, "name": name,
                      "color": _usd_primvar(c.GetDisplayColorPrimvar(), counts, S, P, UsdGeom, 3),
                      "guide": _usd_primvar(pv.GetPrimvar("groom_guide"), counts, S, P, UsdGeom, 1),
                      "group_id": _usd_primvar(pv.GetPrimvar("groom_group_id"), counts, S, P, UsdGeom, 1)})
    return {"parts": parts, "meta": meta}


# ------------------------------------------------------------------ Alembic


def _abc_matrix(m) -> np.ndarray:
    """Imath M44d -> (4, 4) float64 (row-vector convention: p' = p @ M)."""
    return np.array([[m[i][j] for j in range(4)] for i in range(4)], np.float64)


def _prop_names(props):
    return [props.getPropertyHeader(i).getName() for i in range(props.getNumProperties())] \
        if props.valid() else []


def _abc_expanded(cls, arb, name, n_strands, width=1):
    """An arbGeomParam's expanded values (a constant one repeated per strand)."""
    vals = np.array(cls(arb, name).getExpandedValue().getVals(), np.float64)
    if vals.size % width:
        return np.zeros(0)
    vals = vals.reshape(-1, width) if width > 1 else vals.reshape(-1)
    if len(vals) == 1 and n_strands != 1:
        vals = np.repeat(vals, n_strands, axis=0)
    return vals


def _abc_kind_check(G, smp, name):
    """None for polylines; a note for curves read at their control points (Catmull-Rom
    curves pass through them); NativeReadError for curves that are not polylines."""
    ctype, basis, wrap = smp.getType(), smp.getBasis(), smp.getWrap()
    bname = str(basis)[1:].replace("Basis", "")
    if wrap == G.CurvePeriodicity.kPeriodic:
        raise NativeReadError(f"{name}: periodic (closed) curves are not strands")
    if basis == G.BasisType.kCatmullromBasis:
        return (f"{name}: Catmull-Rom curves (Blender's default) read as polylines through their "
                "control points, which the curves pass through")
    if ctype == G.CurveType.kLinear:
        if basis != G.BasisType.kNoBasis:
            return (f"{name}: linear curves that carry a {bname} basis, read as polylines (the Alembic "
                    f"meaning); Blender builds {bname} curves from such a file")
        return None
    if ctype == G.CurveType.kVariableOrder:
        orders = np.array(smp.getOrders() or [], np.int64)
        if orders.size and np.all(orders == 2):
            return None
    raise NativeReadError(f"{name}: {str(ctype)[1:].lower()} curves with basis {bname}; only linear and "
                          "Catmull-Rom curves can be read as strands (resample them to linear curves in "
                          "the tool that wrote them)")


def _abc_raw(path) -> dict:
    from alembic3d import Abc
    from alembic3d import AbcGeom as G

    try:
        archive = Abc.IArchive(path)
        top = archive.getTop()
    except Exception as exc:
        raise NativeReadError(f"not a readable Alembic archive: {exc}") from None
    parts, notes = [], []
    stack = [(top, np.eye(4))]
    while stack:
        obj, world = stack.pop()
        hdr = obj.getHeader()
        if G.IXform.matches(hdr):
            xs = G.IXform(obj.getParent(), obj.getName()).getSchema()
            local = _abc_matrix(xs.getValue().getMatrix())
            world = local @ world if xs.getInheritsXforms() else local
        stack.extend((c, world) for c in reversed(list(obj.children)))
        if not G.ICurves.matches(hdr):
            continue
        name = obj.getFullName()
        schema = G.ICurves(obj.getParent(), obj.getName()).getSchema()
        smp = schema.getValue()
        note = _abc_kind_check(G, smp, name)
        if note:
            notes.append(note)
        pts = np.array(smp.getPositions(), np.float64).reshape(-1, 3)
        counts = np.array(smp.getCurvesNumVertices(), np.int64).reshape(-1)
        if (counts.size and counts.min() < 0) or int(counts.sum()) != len(pts):
            raise NativeReadError(f"{name}: curve vertex counts do not match the {len(pts)} positions")
        pts = pts @ world[:3, :3] + world[3, :3]
        wscale = abs(np.linalg.det(world[:3, :3])) ** (1 / 3)  # a width is a length
        S, P = counts.size, len(pts)
        units = None
        uprops = schema.getUserProperties()
        if "hdhair_units" in _prop_names(uprops):
            units = str(Abc.IStringProperty(uprops, "hdhair_units").getValue())
        arb = schema.getArbGeomParams()
        names = _prop_names(arb)
        w = None
        if "groom_width" in names:
            w = _abc_expanded(G.IFloatGeomParam, arb, "groom_width", S)
        else:
            wp = schema.getWidthsParam()
            if wp.valid():
                w = np.array(wp.getExpandedValue().getVals(), np.float64).reshape(-1)
        if w is not None:
            if len(w) == 1:
                w = np.repeat(w, P)
            elif len(w) == S and S != P:
                w = np.repeat(w, counts)
            w = w * wscale if len(w) == P else None

        def strand_vals(cls, key, width=1):
            if key not in names:
                return None
            v = _abc_expanded(cls, arb, key, S, width)
            if len(v) == S:
                return v
            return _per_strand_from_points(v, counts) if len(v) == P else None

        parts.append({"pts": pts, "counts": counts, "widths": w, "units": units, "name": name,
                      "guide": strand_vals(G.IInt16GeomParam, "groom_guide"),
                      "group_id": strand_vals(G.IInt32GeomParam, "groom_group_id"),
                      "color": strand_vals(G.IC3fGeomParam, "groom_color", 3)})
    return {"parts": parts, "meta": {"notes": notes}}


_READERS = {"usd": _usd_raw, "abc": _abc_raw}


def read_in_process(kind: str, path) -> dict:
    """The raw result read in this process (NativeReadError on a library error)."""
    try:
        return _READERS[kind](os.fspath(path))
    except NativeReadError:
        raise
    except Exception as exc:  # the library's own errors (Tf.ErrorException, RuntimeError, ...)
        msg = str(exc).strip().splitlines()[0][:200] if str(exc).strip() else ""
        raise NativeReadError(f"the {_LIBRARY[kind]} library failed: {type(exc).__name__}"
                              f"{': ' + msg if msg else ''}") from None


# ------------------------------------------------------------------ the child process


def _save(result: dict, out: str) -> None:
    arrays = {}
    meta = dict(result.get("meta", {}))
    meta["parts"] = []
    for i, part in enumerate(result.get("parts", [])):
        meta["parts"].append({"units": part.get("units"), "name": part.get("name")})
        for k in _KEYS:
            if part.get(k) is not None:
                arrays[f"{i}_{k}"] = np.asarray(part[k])
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode("utf-8"), np.uint8)
    with open(out, "wb") as f:
        np.savez(f, **arrays)


def _load(out: str) -> dict:
    with np.load(out, allow_pickle=False) as z:
        meta = json.loads(bytes(z["meta"]).decode("utf-8"))
        if "error" in meta:
            raise NativeReadError(meta["error"])
        parts = []
        for i, info in enumerate(meta.pop("parts")):
            part = {k: (z[f"{i}_{k}"] if f"{i}_{k}" in z.files else None) for k in _KEYS}
            part.update(info)
            parts.append(part)
    return {"parts": parts, "meta": meta}


def _child_main(kind: str, path: str, out: str) -> int:
    try:
        result = read_in_process(kind, path)
    except NativeReadError as exc:
        result = {"meta": {"error": exc.problem}}
    except MemoryError:
        result = {"meta": {"error": "out of memory (the read budget, HDHAIR_MAX_READ_BYTES)"}}
    _save(result, out)
    return 0


def _limit_memory(max_bytes: int) -> None:
    """No core dumps, and an address-space limit of ``max_bytes`` + the base (in a child)."""
    import resource

    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
    lim = int(max_bytes) + CHILD_BASE_BYTES
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    if hard == resource.RLIM_INFINITY or lim < hard:
        resource.setrlimit(resource.RLIMIT_AS, (lim, lim if hard == resource.RLIM_INFINITY else hard))


def _serve() -> int:
    """The reader service: one JSON request a line on stdin (kind, path, out, timeout,
    max_bytes); each read runs in a fork of this process (the library imported once, before
    the first fork), killed at its time limit; one JSON reply a line on
    stdout: ``{"exit": rc}``, ``{"signal": n}`` or ``{"timeout": true}``. A fork killed at
    its limit is answered at once and reaped before a later fork (or at the end).
    This process itself never runs the libraries, so forking it is safe."""
    import signal
    import time

    imported = set()
    killed = []  # forks killed at their limit, not yet reaped

    def reap(block: bool) -> None:
        for pid in list(killed):
            if os.waitpid(pid, 0 if block else os.WNOHANG)[0]:
                killed.remove(pid)

    for line in sys.stdin:
        reap(block=False)
        req = json.loads(line)
        kind = req["kind"]
        if kind not in imported:  # import once, before forking, so every fork has it
            try:
                if kind == "usd":
                    from pxr import Usd, UsdGeom  # noqa: F401
                else:
                    from alembic3d import Abc, AbcGeom  # noqa: F401
            except ImportError:
                pass
            imported.add(kind)
        pid = os.fork()
        if pid == 0:  # the read itself
            code = 1
            try:
                _limit_memory(req["max_bytes"])
                code = _child_main(kind, req["path"], req["out"])
            finally:
                os._exit(code)
        deadline = time.monotonic() + float(req["timeout"])
        reply = None
        while reply is None:
            done, status = os.waitpid(pid, os.WNOHANG)
            if done:
                reply = ({"signal": os.WTERMSIG(status)} if os.WIFSIGNALED(status)
                         else {"exit": os.WEXITSTATUS(status)})
            elif time.monotonic() > deadline:
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
                reply = {"timeout": True}
            else:
                time.sleep(0.002)
        sys.stdout.write(json.dumps(reply) + "\n")
        sys.stdout.flush()
    reap(block=True)
    return 0


class _Service:
    """The parent's handle on one reader service process (started on first use,
    restarted when it dies)."""

    def __init__(self):
        import threading

        self.proc = None
        self.registered = False
        self.lock = threading.Lock()

    def _start(self):
        cmd = [sys.executable, "-c", "import runpy, sys; runpy.run_path(sys.argv[1], run_name='__main__')",
               os.path.abspath(__file__), "--serve"]
        self.proc = subprocess.Popen(cmd, cwd=tempfile.gettempdir(), stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
        if not self.registered:
            import atexit

            atexit.register(self.close)
            self.registered = True

    def close(self) -> None:
        """Stop the service (at exit): end of input, then a kill if it lingers."""
        proc, self.proc = self.proc, None
        if proc is None:
            return
        try:
            proc.stdin.close()
        except OSError:
            pass
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        proc.stdout.close()

    def request(self, req: dict, wait_s: float) -> dict:
        import select

        with self.lock:
            for attempt in (0, 1):
                if self.proc is None or self.proc.poll() is not None:
                    self._start()
                try:
                    self.proc.stdin.write((json.dumps(req) + "\n").encode("utf-8"))
                    self.proc.stdin.flush()
                    ready, _, _ = select.select([self.proc.stdout], [], [], wait_s)
                    line = self.proc.stdout.readline() if ready else b""
                except (BrokenPipeError, OSError, ValueError):
                    line = b""
                if line:
                    return json.loads(line)
                self.proc.kill()  # dead or stuck: start a fresh one
                self.close()
            raise NativeReadError("the native reader process did not answer")


_SERVICE = _Service()


def timeout_s() -> float:
    """The child's time limit in seconds (``HDHAIR_NATIVE_TIMEOUT``, default 120)."""
    raw = os.environ.get("HDHAIR_NATIVE_TIMEOUT", "").strip()
    try:
        v = float(raw) if raw else DEFAULT_TIMEOUT_S
    except ValueError:
        v = DEFAULT_TIMEOUT_S
    return v if v > 0 else DEFAULT_TIMEOUT_S


def read_isolated(kind: str, path, max_bytes: int) -> dict:
    """The raw result read by a child process (see the module docstring)."""
    import signal

    path = os.path.abspath(os.fspath(path))
    limit = timeout_s()
    # a fork killed at its limit dies in the background: its last call may land after this
    with tempfile.TemporaryDirectory(prefix="hdhair-native-", ignore_cleanup_errors=True) as tmp:
        out = os.path.join(tmp, "raw.npz")
        reply = _SERVICE.request({"kind": kind, "path": path, "out": out, "timeout": limit,
                                  "max_bytes": int(max_bytes)}, limit + 60)
        if reply.get("timeout"):
            raise NativeReadError(f"the {_LIBRARY[kind]} library did not finish within {limit:g} s "
                                  "(HDHAIR_NATIVE_TIMEOUT); the file may refer to a pipe, a device or a "
                                  "very deep hierarchy")
        if "signal" in reply:
            try:
                name = signal.Signals(reply["signal"]).name
            except ValueError:
                name = f"signal {reply['signal']}"
            raise NativeReadError(f"the {_LIBRARY[kind]} library crashed ({name}) reading this file")
        if reply.get("exit") != 0 or not os.path.isfile(out):
            raise NativeReadError(f"the {_LIBRARY[kind]} library failed (exit {reply.get('exit')}) "
                                  "reading this file (out of memory under the read budget?)")
        if os.path.getsize(out) > max_bytes:
            raise NativeReadError(f"the file's curves need more than the read budget of {max_bytes:,} bytes "
                                  "(HDHAIR_MAX_READ_BYTES)")
        return _load(out)


def read_raw(kind: str, path, max_bytes: int) -> dict:
    """The raw result: in this process for :func:`own_file` files, else in a child."""
    if own_file(path):
        return read_in_process(kind, path)
    return read_isolated(kind, path, max_bytes)


if __name__ == "__main__":
    sys.exit(_serve() if sys.argv[-1] == "--serve" else _child_main(*sys.argv[-3:]))
