"""The HTTP side of ``hdhair serve`` (Starlette): the page, the API, the safety checks.

| route | answer |
| --- | --- |
| ``GET /``, ``GET /runs/{id}`` | the page (``static/index.html``; a run's page for an id) |
| ``GET /static/{name}`` | the page's script and style, shipped in this package |
| ``GET /api/info`` | options, their defaults and limits, formats this install can write |
| ``POST /api/runs`` | multipart ``photo`` (or ``example=1``, or ``from_run=ID`` for that run's photo), optional ``mask``, options ``grower``, ``strands``, ``formats``, ``seed``, ``previews``, ``fit`` -> 202 ``{"id"}`` |
| ``GET /api/runs/{id}`` | ``{"status": queued/running/done/failed, "stage", "progress", "error", "files", ...}`` |
| ``GET /api/runs/{id}/files/{name}`` | one of the run's ``files`` (names looked up, never joined) |
| ``GET /api/runs/{id}/zip`` | every file of a done run in one zip |

Refused: a POST whose ``Origin`` is not this server's or whose ``Sec-Fetch-Site`` is
``cross-site``/``same-site`` (403); on a loopback address, a ``Host`` that is not a loopback
name (DNS rebinding, 400); uploads over the size limit (413, before reading more than the
limit), files that are not PNG/JPEG/WebP by their bytes (415), images over the pixel limit
(413, from the header), masks of another size, file names holding a path (400).
"""
from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path
from typing import Dict, Optional

from .service import QueueFull, Service
from .uploads import MAX_PIXELS, UploadError, check_file_name, decode_mask, decode_photo, read_body

STATIC = Path(__file__).with_name("static")
#: the page's files: URL name -> (file, media type); nothing else is served from the package
STATIC_FILES = {"app.js": ("app.js", "text/javascript; charset=utf-8"),
                "app.css": ("app.css", "text/css; charset=utf-8")}
#: strands per run at most (a server option would be a flag; a browser upload should not ask for more)
MAX_STRANDS = 100_000
#: formats that need an optional extra: format -> (module, extra)
FORMAT_EXTRAS = {"usda": ("pxr", "usd"), "usdc": ("pxr", "usd"), "usd": ("pxr", "usd"),
                 "abc": ("alembic3d", "alembic")}
LOOPBACK_NAMES = ("127.0.0.1", "localhost", "::1", "[::1]")
MEDIA = {".png": "image/png", ".json": "application/json", ".html": "text/html; charset=utf-8",
         ".npz": "application/octet-stream"}


def available_formats():
    """Strand formats this install can write (those of an extra only when it is installed)."""
    from pipeline.io.errors import MissingExtraError, require_spec
    from pipeline.job.run import KNOWN_FORMATS

    out = []
    for f in KNOWN_FORMATS:
        if f in FORMAT_EXTRAS:
            try:
                require_spec(FORMAT_EXTRAS[f][0], f".{f}", FORMAT_EXTRAS[f][1])
            except MissingExtraError:
                continue
        out.append(f)
    return out


def parse_options(form) -> Dict:
    """``pipeline.run`` keyword options from the form fields; UploadError names a bad one."""
    from pipeline.job.run import DEFAULT_FORMATS, GROWERS, KNOWN_FORMATS

    grower = form.get("grower") or "net"
    if grower not in GROWERS:
        raise UploadError(f"grower must be one of {', '.join(GROWERS)}, got {grower!r}")

    def integer(name, default, lo, hi):
        v = form.get(name)
        if v in (None, ""):
            return default
        try:
            n = int(str(v).strip())
        except ValueError:
            raise UploadError(f"{name} must be a whole number, got {str(v)[:40]!r}") from None
        if not lo <= n <= hi:
            raise UploadError(f"{name} must be in [{lo}, {hi}], got {n}")
        return n

    raw = ",".join(str(v) for v in form.getlist("formats")) or ",".join(DEFAULT_FORMATS)
    formats = []
    for f in (x.strip().lower().lstrip(".") for x in raw.split(",")):
        if not f or f in formats:
            continue
        if f not in KNOWN_FORMATS:
            raise UploadError(f"unknown format {f[:20]!r}; known: {', '.join(KNOWN_FORMATS)}")
        if f not in available_formats():
            mod, extra = FORMAT_EXTRAS[f]
            raise UploadError(f"format {f} needs the optional extra [{extra}] (module {mod}) on the server")
        formats.append(f)
    if not formats:
        raise UploadError("no strand format chosen")
    def flag(name):
        v = str(form.get(name, "1")).strip().lower()
        if v not in ("0", "1", "true", "false", "on", "off", "yes", "no"):
            raise UploadError(f"{name} must be 1 or 0, got {v[:20]!r}")
        return v in ("1", "true", "on", "yes")

    return {"grower": grower, "n_strands": integer("strands", 10000, 1, MAX_STRANDS), "formats": formats,
            "seed": integer("seed", 0, 0, 2**31 - 1), "previews": flag("previews"), "fit": flag("fit")}


def _error(message: str, status: int, headers: Optional[Dict] = None):
    from starlette.responses import JSONResponse

    return JSONResponse({"error": message}, status_code=status, headers=headers)


def _png(img) -> bytes:
    import cv2
    import numpy as np

    a = np.asarray(img)
    if a.dtype == bool:
        a = a.astype(np.uint8) * 255
    elif a.ndim == 3:
        a = cv2.cvtColor(a, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".png", a)
    if not ok:
        raise UploadError("could not encode the image", 500)
    return buf.tobytes()


def create_app(service: Service, max_upload_bytes: int = 20_000_000, loopback: bool = True,
               max_pixels: int = MAX_PIXELS):
    """The Starlette application of ``service``."""
    from starlette.applications import Starlette
    from starlette.concurrency import run_in_threadpool
    from starlette.middleware import Middleware
    from starlette.requests import Request
    from starlette.responses import FileResponse, HTMLResponse, JSONResponse, Response
    from starlette.routing import Route

    from pipeline.paths import EXAMPLE_IMAGE

    def page_html() -> str:
        return (STATIC / "index.html").read_text(encoding="utf-8")

    async def index(request):
        return HTMLResponse(page_html())

    async def run_page(request):
        rid = request.path_params["rid"]
        if service.get(rid) is None:
            return HTMLResponse("<!doctype html><title>hdhair: no such run</title><p>No such run "
                                "(unknown id, or removed after its time to live). <a href=\"/\">Start a new run</a>",
                                status_code=404)
        return HTMLResponse(page_html())

    async def static(request):
        entry = STATIC_FILES.get(request.path_params["name"])
        if entry is None:
            return _error("not found", 404)
        return FileResponse(STATIC / entry[0], media_type=entry[1])

    async def info(request):
        from pipeline.job.run import DEFAULT_FORMATS, GROWERS

        return JSONResponse({"growers": list(GROWERS), "formats": available_formats(),
                             "defaults": {"grower": "net", "strands": 10000, "formats": list(DEFAULT_FORMATS),
                                          "seed": 0, "previews": True, "fit": True},
                             "limits": {"max_upload_bytes": max_upload_bytes, "max_pixels": max_pixels,
                                        "max_strands": MAX_STRANDS, "queue": service.queue_limit,
                                        "workers": service.n_workers, "ttl_s": service.ttl_s}})

    async def health(request):
        return JSONResponse({"ok": True, "workers_ready": service.ready_workers, "workers": service.n_workers})

    async def create_run(request: Request):
        ctype = request.headers.get("content-type", "")
        if not ctype.startswith("multipart/form-data"):
            return _error("send the photo as multipart/form-data (field 'photo')", 415)
        try:
            body = await read_body(request, max_upload_bytes)
        except UploadError as exc:
            return _error(str(exc), exc.status, {"Connection": "close"})
        try:
            service.reserve()
        except QueueFull as exc:
            return _error(str(exc), 503, {"Retry-After": str(exc.retry_after)})
        reserved = True
        form = None
        try:
            sent = [False]

            async def replay():
                if sent[0]:
                    return {"type": "http.disconnect"}
                sent[0] = True
                return {"type": "http.request", "body": body, "more_body": False}

            try:
                form = await Request(request.scope, replay).form(max_files=2, max_fields=16)
            except Exception as exc:  # starlette's MultiPartException / HTTPException on bad multipart
                raise UploadError(f"bad multipart form: {getattr(exc, 'detail', None) or exc}") from None
            opts = parse_options(form)
            photo_png, photo_hw = None, None
            mask_png = None
            if form.get("from_run"):
                src = service.store.run_dir(str(form.get("from_run")))
                if src is None:
                    raise UploadError("from_run: no such run", 404)
                photo_bytes = (src / "photo.png").read_bytes()
            elif str(form.get("example", "")) in ("1", "true", "on", "yes"):
                photo_bytes = Path(EXAMPLE_IMAGE).read_bytes()
            else:
                up = form.get("photo")
                if up is None or isinstance(up, str):
                    raise UploadError("no photo: send a file in the field 'photo' (or example=1)")
                check_file_name(up.filename)
                photo_bytes = await up.read()
            _, photo = await run_in_threadpool(decode_photo, photo_bytes, max_pixels)
            photo_hw = photo.shape[:2]
            photo_png = photo_bytes if form.get("from_run") else await run_in_threadpool(_png, photo)
            up = form.get("mask")
            if up is not None and not isinstance(up, str):
                check_file_name(up.filename)
                data = await up.read()
                if data:  # an empty mask field is "no mask" (a form with nothing chosen)
                    mask = await run_in_threadpool(decode_mask, data, photo_hw, max_pixels)
                    mask_png = await run_in_threadpool(_png, mask)
            elif isinstance(up, str) and up:
                raise UploadError("mask must be a file")
            state = await run_in_threadpool(service.store.create, photo_png, mask_png, opts)
            service.submit(state)
            reserved = False
            return JSONResponse({"id": state.id, "url": f"/runs/{state.id}", "status": f"/api/runs/{state.id}"},
                                status_code=202)
        except UploadError as exc:
            return _error(str(exc), exc.status)
        finally:
            if reserved:
                service.release()
            if form is not None:
                await form.close()

    async def run_status(request):
        d = service.describe(request.path_params["rid"])
        if d is None:
            return _error("no such run", 404)
        return JSONResponse(d, headers={"Cache-Control": "no-store"})

    async def run_file(request):
        rid, name = request.path_params["rid"], request.path_params["name"]
        st = service.get(rid)
        p = service.store.file_path(rid, name, st.status) if st is not None else None
        if p is None or not p.is_file():
            return _error("no such file", 404)
        media = MEDIA.get(p.suffix, "application/octet-stream")
        headers = {"Cache-Control": "no-store"}
        if not media.startswith(("image/", "text/html")):
            headers["Content-Disposition"] = f'attachment; filename="{p.name}"'
        return FileResponse(p, media_type=media, headers=headers)

    async def run_zip(request):
        rid = request.path_params["rid"]
        st = service.get(rid)
        if st is None or st.status != "done":
            return _error("no such run" if st is None else f"the run is {st.status}, not done", 404)

        def build() -> bytes:
            buf = io.BytesIO()
            with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
                for name in service.store.files(rid, "done"):
                    z.write(service.store.file_path(rid, name, "done"), f"hdhair-{rid[:8]}/{name}")
            return buf.getvalue()

        data = await run_in_threadpool(build)
        return Response(data, media_type="application/zip",
                        headers={"Content-Disposition": f'attachment; filename="hdhair-{rid[:8]}.zip"'})

    routes = [
        Route("/", index), Route("/runs/{rid}", run_page), Route("/static/{name}", static),
        Route("/api/info", info), Route("/api/health", health),
        Route("/api/runs", create_run, methods=["POST"]),
        Route("/api/runs/{rid}", run_status), Route("/api/runs/{rid}/files/{name}", run_file),
        Route("/api/runs/{rid}/zip", run_zip),
    ]
    return Starlette(routes=routes, middleware=[Middleware(_Guard, loopback=loopback)],
                     exception_handlers={404: lambda r, e: _error("not found", 404),
                                         405: lambda r, e: _error("method not allowed", 405)})


class _Guard:
    """ASGI middleware: the Host and Origin checks, and headers on every answer."""

    HEADERS = [(b"x-content-type-options", b"nosniff"), (b"referrer-policy", b"no-referrer"),
               (b"x-frame-options", b"SAMEORIGIN"),
               (b"content-security-policy", b"frame-ancestors 'self'; connect-src 'self' data: blob:")]

    def __init__(self, app, loopback: bool = True):
        self.app, self.loopback = app, loopback

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        h = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope["headers"]}
        host = h.get("host", "")
        problem = None
        if self.loopback:
            name = host.rsplit(":", 1)[0] if not host.endswith("]") else host
            if name not in LOOPBACK_NAMES:
                problem = (400, f"this server answers only to localhost, not to the host name {host[:60]!r}")
        if problem is None and scope["method"] not in ("GET", "HEAD", "OPTIONS"):
            origin, site = h.get("origin"), h.get("sec-fetch-site")
            if site is not None and site not in ("same-origin", "none"):
                problem = (403, f"cross-origin request refused (Sec-Fetch-Site: {site})")
            elif origin is not None and origin not in (f"http://{host}", f"https://{host}"):
                problem = (403, f"cross-origin request refused (Origin {origin[:80]!r} is not this server)")
        if problem is not None:
            body = json.dumps({"error": problem[1]}).encode()
            await send({"type": "http.response.start", "status": problem[0],
                        "headers": [(b"content-type", b"application/json"),
                                    (b"content-length", str(len(body)).encode())] + self.HEADERS})
            await send({"type": "http.response.body", "body": body})
            return

        async def send_with_headers(msg):
            if msg["type"] == "http.response.start":
                msg = dict(msg, headers=list(msg.get("headers", [])) + self.HEADERS)
            await send(msg)

        await self.app(scope, receive, send_with_headers)
