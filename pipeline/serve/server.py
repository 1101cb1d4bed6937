"""``serve(...)``: bind the socket, start the workers, run uvicorn until Ctrl-C / SIGTERM."""
from __future__ import annotations

import ipaddress
import re
import signal
import socket
import sys
from pathlib import Path
from typing import Optional


def parse_ttl(text) -> float:
    """A time to live in seconds from ``"3600"``, ``"90s"``, ``"30m"``, ``"24h"``, ``"7d"``
    (``"0"``: runs are kept); ValueError otherwise."""
    m = re.fullmatch(r"\s*(\d+(?:\.\d+)?)\s*([smhd]?)\s*", str(text))
    if not m:
        raise ValueError(f"--ttl must be a duration like 3600, 90s, 30m, 24h or 7d, got {text!r}")
    return float(m.group(1)) * {"": 1, "s": 1, "m": 60, "h": 3600, "d": 86400}[m.group(2)]


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def default_runs_dir() -> Path:
    """``$XDG_CACHE_HOME/hdhair/runs`` (``~/.cache/hdhair/runs``)."""
    import os

    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "hdhair" / "runs"


def serve(host: str = "127.0.0.1", port: int = 8765, workers: int = 1, queue: int = 8,
          max_upload_mb: float = 20.0, runs_dir=None, ttl_s: float = 86400.0, device: Optional[str] = None,
          threads: int = 0, log_level: str = "warning") -> int:
    """Serve the page and the API on ``host:port`` (port 0: a free one) until stopped.
    Prints ``hdhair serve: http://HOST:PORT/`` once the socket listens."""
    from pipeline.io.errors import require_module

    require_module("starlette", "hdhair serve", "serve")
    uvicorn = require_module("uvicorn", "hdhair serve", "serve")
    require_module("python_multipart", "hdhair serve", "serve")

    from .app import create_app
    from .service import Service
    from .store import RunStore

    if max_upload_mb <= 0:
        raise ValueError(f"--max-upload-mb must be > 0, got {max_upload_mb}")
    store = RunStore(runs_dir if runs_dir is not None else default_runs_dir())
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)  # asyncio sets TCP_NODELAY on TCP sockets only
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host.strip("[]"), port))
    except OSError as exc:
        sock.close()
        raise OSError(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from None
    sock.listen(128)
    sock.set_inheritable(False)
    bound = sock.getsockname()[1]
    loop = is_loopback(host)
    service = Service(store, workers=workers, queue=queue, ttl_s=ttl_s, device=device, threads=threads)
    app = create_app(service, max_upload_bytes=int(max_upload_mb * 1e6), loopback=loop)
    service.start()
    shown = f"[{host}]" if ":" in host else host
    print(f"hdhair serve: http://{shown}:{bound}/  (runs in {store.root}, {workers} worker(s), queue {queue})",
          flush=True)
    if not loop:
        print(f"hdhair serve: warning: listening on {host}, reachable from other machines, with no "
              "authentication: anyone who can reach it can run jobs and read the runs", file=sys.stderr, flush=True)
    config = uvicorn.Config(app, log_level=log_level, access_log=False, lifespan="off",
                            timeout_graceful_shutdown=5)
    def _exit(signum, frame):  # uvicorn re-raises the signal it stopped on: leave through the finally
        raise SystemExit(0)

    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, _exit)
    try:
        uvicorn.Server(config).run(sockets=[sock])
    finally:
        service.stop()
        sock.close()
    return 0
