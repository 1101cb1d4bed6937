"""Open a viewer page in headless Chromium (Debian's ``chromium``): screenshots and the
page's own first-frame report. Used by the tests and ``bench/bench_viewer.py``.

Software WebGL: with ``--disable-gpu`` Chromium falls back to SwiftShader (WebGL 2);
``--enable-unsafe-swiftshader`` keeps that fallback allowed in the versions that gate it.
``--no-sandbox`` is needed when running as root.
"""
from __future__ import annotations

import html
import json
import os
import re
import shutil
import subprocess
from pathlib import Path
from typing import Dict, Optional, Tuple

FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
         "--hide-scrollbars", "--force-device-scale-factor=1", "--mute-audio",
         "--no-first-run", "--disable-extensions")


def chromium_path() -> Optional[str]:
    """The ``chromium`` program on PATH, or None."""
    return shutil.which("chromium")


def _run(args, timeout: float, extra=()) -> subprocess.CompletedProcess:
    exe = chromium_path()
    if exe is None:
        raise FileNotFoundError("chromium is not installed (apt-get install chromium)")
    env = dict(os.environ, HOME=os.environ.get("HOME", "/tmp"))
    return subprocess.run([exe, *FLAGS, *extra, *args], capture_output=True, text=True, timeout=timeout, env=env)


def page_url(path, hash_: str = "") -> str:
    """``file://`` URL of ``path`` with an optional ``#hash`` (e.g. ``view=side&ui=0``)."""
    url = Path(path).resolve().as_uri()
    return url + ("#" + hash_.lstrip("#") if hash_ else "")


def screenshot(path, out_png, hash_: str = "", size: Tuple[int, int] = (800, 600),
               budget_ms: int = 5000, timeout: float = 240) -> Path:
    """Screenshot (``size`` = width, height pixels) of page ``path`` opened at ``#hash_``."""
    out_png = Path(out_png)
    r = _run([f"--window-size={size[0]},{size[1]}", f"--screenshot={out_png}",
              f"--virtual-time-budget={budget_ms}", page_url(path, hash_)], timeout)
    if not out_png.is_file():
        raise RuntimeError(f"chromium wrote no screenshot (status {r.returncode}): {r.stderr[-2000:]}")
    return out_png


def first_frame(path, hash_: str = "", size: Tuple[int, int] = (800, 600), timeout: float = 240,
                extra_flags=()) -> Dict:
    """Open page ``path`` and return what it reports after its first frame (from the DOM):
    ``{"first_frame_ms": float or None, "phases": {...}, "error": str or None, "title": str}``.
    ``first_frame_ms`` is the page's ``performance.now()`` when the first frame was finished
    (milliseconds since navigation start, real time). ``extra_flags`` are added to
    :data:`FLAGS` (e.g. ``--in-process-gpu``)."""
    r = _run([f"--window-size={size[0]},{size[1]}", "--dump-dom", page_url(path, hash_)], timeout, extra_flags)
    dom = r.stdout
    body = re.search(r"<body([^>]*)>", dom)
    attrs = dict(re.findall(r'([\w-]+)="([^"]*)"', body.group(1))) if body else {}
    title = re.search(r"<title>(.*?)</title>", dom, re.S)
    ms = attrs.get("data-first-frame-ms")
    phases = attrs.get("data-phases")
    return {"first_frame_ms": float(ms) if ms else None,
            "phases": json.loads(html.unescape(phases)) if phases else {},
            "error": html.unescape(attrs["data-error"]) if "data-error" in attrs else None,
            "title": html.unescape(title.group(1)) if title else "",
            "view": attrs.get("data-view"), "color": attrs.get("data-color"),
            "antialias": attrs.get("data-antialias") == "1",
            "redraw_ms": float(attrs["data-redraw-ms"]) if "data-redraw-ms" in attrs else None}
