"""Open a viewer page in headless Chromium (Debian's ``chromium``): screenshots and the
page's own report of its first frame. Used by the tests and ``bench/bench_viewer.py``.

Software WebGL: with ``--disable-gpu`` Chromium falls back to SwiftShader (WebGL 2);
``--enable-unsafe-swiftshader`` keeps that fallback allowed in the versions that gate it.
``--no-sandbox`` is needed when running as root.

:class:`Browser` drives one Chromium over the DevTools protocol on a pipe
(``--remote-debugging-pipe``: NUL-terminated JSON messages, commands on the child's fd 3,
replies on its fd 4), so a caller can wait for the page's ``window.hdhairReport`` to say
``done`` instead of guessing when a DOM dump is taken, and can read the CPU seconds the
browser's processes used between two moments (``/proc``, Linux).
"""
from __future__ import annotations

import base64
import json
import os
import select
import shutil
import subprocess
import time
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


class Browser:
    """One headless Chromium (``FLAGS`` + ``extra_flags``, window ``size`` = width, height)
    driven over the DevTools protocol on a pipe; use as a context manager.

    ``call(method, params, session)`` sends one command and returns its ``result`` (error
    replies raise RuntimeError); ``open(url)`` navigates the browser's page and returns its
    session id; ``evaluate(expr, session)`` returns a JavaScript value; ``cpu_seconds()`` is
    the user + system CPU time of the browser's process tree so far."""

    def __init__(self, size: Tuple[int, int] = (800, 600), extra_flags=(), timeout: float = 240):
        exe = chromium_path()
        if exe is None:
            raise FileNotFoundError("chromium is not installed (apt-get install chromium)")
        self.timeout, self.size = timeout, tuple(size)
        cmd_r, self._cmd_w = os.pipe()
        self._resp_r, resp_w = os.pipe()
        # away from 3 and 4, so the child's dup2 onto them cannot clobber the other end;
        # only fds 3 and 4 (made inheritable in the child) survive its exec
        hi_r, hi_w = os.dup2(cmd_r, 100), os.dup2(resp_w, 101)
        os.close(cmd_r)
        os.close(resp_w)

        def child_fds():
            os.dup2(hi_r, 3)
            os.dup2(hi_w, 4)
            os.set_inheritable(3, True)
            os.set_inheritable(4, True)

        env = dict(os.environ, HOME=os.environ.get("HOME", "/tmp"))
        self.proc = subprocess.Popen(
            [exe, *FLAGS, *extra_flags, f"--window-size={size[0]},{size[1]}", "--remote-debugging-pipe",
             "about:blank"], preexec_fn=child_fds, close_fds=False,  # Python's own fds are close-on-exec
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
        os.close(hi_r)
        os.close(hi_w)
        self._buf = b""
        self._next = 0

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self):
        if self.proc.poll() is None:
            try:
                self._send("Browser.close", {}, None)
                self.proc.wait(timeout=10)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait()
        for fd in (self._cmd_w, self._resp_r):
            try:
                os.close(fd)
            except OSError:
                pass

    def _send(self, method, params, session) -> int:
        self._next += 1
        msg = {"id": self._next, "method": method, "params": params}
        if session:
            msg["sessionId"] = session
        os.write(self._cmd_w, json.dumps(msg).encode() + b"\0")
        return self._next

    def call(self, method: str, params: Optional[dict] = None, session: Optional[str] = None) -> dict:
        i = self._send(method, params or {}, session)
        deadline = time.monotonic() + self.timeout
        while True:
            while b"\0" in self._buf:
                raw, self._buf = self._buf.split(b"\0", 1)
                msg = json.loads(raw)
                if msg.get("id") == i:
                    if "error" in msg:
                        raise RuntimeError(f"chromium: {method} failed: {msg['error']}")
                    return msg.get("result", {})
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([self._resp_r], [], [], left)[0]:
                raise TimeoutError(f"chromium did not answer {method} within {self.timeout} s")
            chunk = os.read(self._resp_r, 1 << 20)
            if not chunk:
                raise RuntimeError(f"chromium exited (status {self.proc.poll()}) during {method}")
            self._buf += chunk

    def open(self, url: str) -> str:
        pages = [t for t in self.call("Target.getTargets")["targetInfos"] if t["type"] == "page"]
        if not pages:
            raise RuntimeError("chromium has no page to navigate")
        session = self.call("Target.attachToTarget", {"targetId": pages[0]["targetId"], "flatten": True})["sessionId"]
        # the page's viewport is the window size (as with --screenshot)
        self.call("Emulation.setDeviceMetricsOverride", {"width": self.size[0], "height": self.size[1],
                                                         "deviceScaleFactor": 1, "mobile": False}, session)
        self.call("Page.navigate", {"url": url}, session)
        return session

    def screenshot(self, session: str) -> bytes:
        """PNG bytes of the page's viewport now."""
        return base64.b64decode(self.call("Page.captureScreenshot", {"format": "png"}, session)["data"])

    def evaluate(self, expr: str, session: str):
        r = self.call("Runtime.evaluate", {"expression": expr, "returnByValue": True}, session)
        if "exceptionDetails" in r:
            raise RuntimeError(f"page script failed: {r['exceptionDetails'].get('text')}")
        return r["result"].get("value")

    def cpu_seconds(self) -> float:
        """User + system CPU seconds of the browser and all its live descendants (with the
        children they have reaped)."""
        tick = os.sysconf("SC_CLK_TCK")
        stats = {}
        for d in os.listdir("/proc"):
            if d.isdigit():
                try:
                    with open(f"/proc/{d}/stat") as f:
                        fields = f.read().rsplit(")", 1)[1].split()
                except OSError:
                    continue
                stats[int(d)] = (int(fields[1]), sum(int(v) for v in fields[11:15]))  # ppid, u+s+cu+cs
        tree, todo = set(), [self.proc.pid]
        while todo:
            pid = todo.pop()
            tree.add(pid)
            todo.extend(c for c, (pp, _) in stats.items() if pp == pid and c not in tree)
        return sum(stats[p][1] for p in tree if p in stats) / tick


#: what :func:`page_report` reads from the page: its report, its body's data attributes, its title
_REPORT_JS = ("JSON.stringify({report: window.hdhairReport || null, title: document.title, "
              "data: Object.assign({}, document.body ? document.body.dataset : {})})")


def page_report(path, hash_: str = "", size: Tuple[int, int] = (800, 600), timeout: float = 240,
                extra_flags=(), poll_s: float = 0.05, browser: Optional[Browser] = None,
                screenshot_png=None) -> Dict:
    """Open page ``path`` at ``#hash_`` and wait until its ``window.hdhairReport`` says
    ``done`` (or an error; a page without that report: until its body has
    ``data-first-frame-ms``); returns ``{"report": {...}, "title": str, "data": {body data-*},
    "cpu_s": CPU seconds of the browser from navigation to done, "wall_s": seconds}``.
    ``browser`` reuses an open :class:`Browser` (its next navigation); ``screenshot_png``:
    a path where the viewport is saved once the page is done."""
    own = browser is None
    b = Browser(size, extra_flags, timeout) if own else browser
    try:
        cpu0, t0 = b.cpu_seconds(), time.monotonic()
        session = b.open(page_url(path, hash_))
        while True:
            out = json.loads(b.evaluate(_REPORT_JS, session))
            rep, data = out["report"], out["data"]
            # a page without window.hdhairReport (older layout) is done once it has its first frame
            if (rep.get("done") or rep.get("error")) if rep else ("firstFrameMs" in data or "error" in data):
                break
            if time.monotonic() - t0 > timeout:
                raise TimeoutError(f"the page did not finish within {timeout} s: {out}")
            time.sleep(poll_s)
        out["cpu_s"] = b.cpu_seconds() - cpu0
        out["wall_s"] = time.monotonic() - t0
        if screenshot_png is not None:
            Path(screenshot_png).write_bytes(b.screenshot(session))
        return out
    finally:
        if own:
            b.close()


def screenshot(path, out_png, hash_: str = "", size: Tuple[int, int] = (800, 600),
               timeout: float = 240) -> Path:
    """Screenshot (``size`` = width, height pixels) of page ``path`` opened at ``#hash_``,
    taken once the page reports that it is done (every frame it draws by itself drawn: with
    a coarse first frame, the full one after it), in real time; RuntimeError when the page
    reports an error."""
    out = page_report(path, hash_, size, timeout, screenshot_png=out_png)
    err = (out["report"] or {}).get("error") or out["data"].get("error")
    if err:
        raise RuntimeError(f"the page reported an error: {err}")
    return Path(out_png)


def first_frame(path, hash_: str = "", size: Tuple[int, int] = (800, 600), timeout: float = 240,
                extra_flags=()) -> Dict:
    """Open page ``path`` and return what it reports once done:
    ``{"first_frame_ms": float or None, "phases": {...}, "error": str or None, "title": str,
    "view", "color", "antialias", "redraw_ms", "first_frame_coarse", "first_frame_kind"
    (``preview``, ``coarse`` or ``full``), "cpu_s"}``. ``first_frame_ms`` is the page's
    ``performance.now()`` when its first frame was finished (milliseconds since navigation
    start, real time). ``extra_flags`` are added to :data:`FLAGS` (e.g. ``--in-process-gpu``)."""
    out = page_report(path, hash_, size, timeout, extra_flags)
    rep, data = out["report"] or {}, out["data"]
    return {"first_frame_ms": rep.get("first_frame_ms"), "phases": rep.get("phases", {}),
            "error": rep.get("error") or data.get("error"), "title": out["title"],
            "view": data.get("view"), "color": data.get("color"), "antialias": data.get("antialias") == "1",
            "redraw_ms": rep.get("redraw_ms"), "first_frame_coarse": rep.get("first_frame_coarse"),
            "first_frame_kind": rep.get("first_frame_kind"),
            "cpu_s": out["cpu_s"]}
