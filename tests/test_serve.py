"""``hdhair serve``: the server started in a subprocess on a free port, talked to with a real
HTTP client (urllib / http.client), and the page driven in real headless Chromium.

Runs are real ``pipeline.run`` jobs on the shipped example with fast options (the Warp
tracer, a few hundred strands); the whole file runs about seven of them."""
import http.client
import json
import os
import re
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request
import uuid
import zlib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np
import pytest
from extras import need_module, need_program

from pipeline.paths import EXAMPLE_IMAGE

REPO = Path(__file__).resolve().parents[1]
FAST = {"grower": "trace", "strands": "300", "formats": "data,npz", "previews": "0", "fit": "0"}
RUN_TIMEOUT = 600


# ---------------------------------------------------------------- the server and a client


class Server:
    """``python -m pipeline.cli serve --port 0 ARGS`` in a subprocess (its own TMPDIR)."""

    def __init__(self, tmp: Path, runs: Path, *args):
        for m in ("starlette", "uvicorn", "python_multipart"):
            need_module(m, "serve")
        self.runs, self.tmpdir = runs, tmp / f"tmp-{uuid.uuid4().hex[:6]}"
        self.tmpdir.mkdir(parents=True)
        env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""),
                   TMPDIR=str(self.tmpdir), PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen([sys.executable, "-m", "pipeline.cli", "serve", "--port", "0",
                                      "--runs-dir", str(runs), "--device", "cpu", *args],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=REPO)
        line = self.proc.stdout.readline()
        m = re.search(r"http://127\.0\.0\.1:(\d+)/", line)
        if not m:
            self.proc.kill()
            raise AssertionError(f"the server did not start: {line!r} {self.proc.stderr.read()}")
        self.port = int(m.group(1))
        self.url = f"http://127.0.0.1:{self.port}"

    def kill(self, sig=signal.SIGKILL):
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            self.proc.wait(30)

    def children(self):
        """PIDs of the server's live child processes (its workers)."""
        out = []
        for d in os.listdir("/proc"):
            if d.isdigit():
                try:
                    with open(f"/proc/{d}/stat") as f:
                        fields = f.read().rsplit(")", 1)[1].split()
                except OSError:
                    continue
                if int(fields[1]) == self.proc.pid and fields[0] != "Z":
                    out.append(int(d))
        return out


def multipart(fields=(), files=()):
    """(body, content type) of a multipart/form-data request: ``fields`` (name, value),
    ``files`` (name, file name, bytes)."""
    b = uuid.uuid4().hex
    parts = []
    for name, value in fields:
        parts.append(f'--{b}\r\nContent-Disposition: form-data; name="{name}"\r\n\r\n{value}\r\n'.encode())
    for name, fname, data in files:
        parts.append(f'--{b}\r\nContent-Disposition: form-data; name="{name}"; filename="{fname}"\r\n'
                     f"Content-Type: application/octet-stream\r\n\r\n".encode() + data + b"\r\n")
    return b"".join(parts) + f"--{b}--\r\n".encode(), f"multipart/form-data; boundary={b}"


def request(url, method="GET", body=None, headers=None, timeout=60):
    """(status, headers, body bytes) of one request; HTTP errors are answers too."""
    req = urllib.request.Request(url, data=body, method=method, headers=headers or {})
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return r.status, r.headers, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.headers, e.read()


def post_run(server, fields=(), files=(), headers=None):
    body, ctype = multipart(fields, files)
    status, h, data = request(server.url + "/api/runs", "POST", body, {"Content-Type": ctype, **(headers or {})})
    return status, h, json.loads(data) if data else None


def raw_get(server, path):
    """GET ``path`` exactly as written (no client normalisation of ``..``); (status, body)."""
    c = http.client.HTTPConnection("127.0.0.1", server.port, timeout=30)
    c.putrequest("GET", path, skip_accept_encoding=True)
    c.endheaders()
    r = c.getresponse()
    out = r.status, r.read()
    c.close()
    return out


def status_of(server, rid):
    s, _, data = request(f"{server.url}/api/runs/{rid}")
    assert s == 200, (s, data)
    return json.loads(data)


def wait_for(server, rid, until=("done", "failed"), timeout=RUN_TIMEOUT, files=()):
    t0 = time.monotonic()
    while True:
        st = status_of(server, rid)
        if st["status"] in until and all(f in st["files"] for f in files):
            return st
        assert time.monotonic() - t0 < timeout, st
        assert server.proc.poll() is None, server.proc.stderr.read()
        time.sleep(0.3)


def runs_on_disk(runs: Path):
    return sorted(p.name for p in runs.iterdir()) if runs.exists() else []


def example_png() -> bytes:
    return Path(EXAMPLE_IMAGE).read_bytes()


def bomb_png(side: int = 12000) -> bytes:
    """A valid grayscale PNG of side x side black pixels: about 140 kB that inflate to
    side**2 bytes (144 MB for 12000)."""
    def chunk(kind, data):
        return (len(data).to_bytes(4, "big") + kind + data
                + (zlib.crc32(kind + data) & 0xFFFFFFFF).to_bytes(4, "big"))

    z = zlib.compressobj(9)
    row = bytes(side + 1)  # filter byte 0 + side zero pixels
    idat = b"".join(z.compress(row) for _ in range(side)) + z.flush()
    ihdr = side.to_bytes(4, "big") * 2 + bytes([8, 0, 0, 0, 0])
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


# ---------------------------------------------------------------- without a server


@pytest.mark.parametrize("ext", [".png", ".jpg", ".webp"])
def test_image_size_is_read_from_the_header_of_real_encoders(ext):
    """Width and height from the header (what the pixel limit is checked on, before any
    decoding) agree with OpenCV's encoders and decoder, for odd sizes and lossless WebP."""
    from pipeline.serve.uploads import check_header, sniff

    rng = np.random.default_rng(0)
    for w, h in ((123, 77), (640, 481), (1, 3000)):
        img = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
        for params in ([], [cv2.IMWRITE_WEBP_QUALITY, 101]) if ext == ".webp" else ([],):
            data = cv2.imencode(ext, img, params)[1].tobytes()
            kind, w2, h2 = check_header(data, "photo")
            assert kind == sniff(data) == {".png": "png", ".jpg": "jpeg", ".webp": "webp"}[ext]
            dec = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
            assert (w2, h2) == (w, h) == (dec.shape[1], dec.shape[0])


def test_cli_serve_refuses_bad_options(capsys):
    from pipeline.cli.app import main as cli_main

    assert cli_main(["serve", "--ttl", "soon"]) == 2
    assert "--ttl must be a duration" in capsys.readouterr().err
    assert cli_main(["serve", "--queue", "-1"]) == 2
    for m in ("starlette", "uvicorn", "python_multipart"):
        need_module(m, "serve")
    assert cli_main(["serve", "--max-upload-mb", "0", "--port", "0"]) == 2
    assert "--max-upload-mb must be > 0" in capsys.readouterr().err


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    """One server for the upload checks and the concurrent uploads: one worker, --queue 4,
    2 MB uploads at most."""
    tmp = tmp_path_factory.mktemp("serve")
    s = Server(tmp, tmp / "runs", "--queue", "4", "--max-upload-mb", "2", "--ttl", "0")
    yield s
    s.kill(signal.SIGTERM)


# ---------------------------------------------------------------- uploads refused, nothing left


def test_bad_uploads_get_a_4xx_with_a_message_and_leave_nothing(server):
    small = cv2.imencode(".png", np.full((100, 80), 255, np.uint8))[1].tobytes()
    bomb = bomb_png()
    assert len(bomb) < 400_000  # a small file ...
    assert int.from_bytes(bomb[16:20], "big") ** 2 == 144_000_000  # ... of 144 megapixels
    cases = [
        ("not an image", [("photo", "notes.png", b"hello, this is text\n" * 50)], 415, "not an image"),
        ("0 bytes", [("photo", "empty.png", b"")], 400, "empty"),
        ("a JPEG header then garbage", [("photo", "x.jpg", b"\xff\xd8\xff\xe0" + bytes(200))], 400, "JPEG"),
        ("a decompression bomb", [("photo", "bomb.png", bomb)], 413, "12000x12000 px is over the limit"),
        ("a mask of another size", [("photo", "p.png", example_png()), ("mask", "m.png", small)], 400,
         "does not match the photo's 512x512"),
        ("a path in the file name", [("photo", "../../etc/cron.d/x.png", example_png())], 400, "holds a path"),
        ("a path in the mask's name", [("photo", "p.png", example_png()), ("mask", "/tmp/m.png", small)], 400,
         "holds a path"),
        ("an all-black mask", [("photo", "p.png", example_png()),
                               ("mask", "m.png", cv2.imencode(".png", np.zeros((512, 512), np.uint8))[1].tobytes())],
         400, "mask is empty"),
    ]
    for what, files, code, msg in cases:
        status, _, body = post_run(server, FAST.items(), files)
        assert status == code, (what, status, body)
        assert msg in body["error"], (what, body)
    for fields, msg in (({"grower": "magic"}, "grower must be one of"), ({"strands": "0"}, "strands must be in"),
                        ({"formats": "exe"}, "unknown format"), ({"strands": "1e9"}, "whole number"),
                        ({"fit": "maybe"}, "fit must be 1 or 0")):
        status, _, body = post_run(server, {**FAST, **fields}.items(), [("photo", "p.png", example_png())])
        assert status == 400 and msg in body["error"], (fields, body)
    status, _, body = post_run(server, FAST.items())
    assert status == 400 and "no photo" in body["error"]
    status, _, body = request(server.url + "/api/runs", "POST", b"photo=x", {"Content-Type": "text/plain"})
    assert status == 415
    # over the limit by its Content-Length: refused before the body is sent
    c = http.client.HTTPConnection("127.0.0.1", server.port, timeout=30)
    c.putrequest("POST", "/api/runs")
    c.putheader("Content-Type", "multipart/form-data; boundary=x")
    c.putheader("Content-Length", "2100000")
    c.endheaders()
    r = c.getresponse()
    assert r.status == 413 and "over the limit of 2 MB" in json.loads(r.read())["error"]
    c.close()
    # over the limit without a Content-Length: refused while streaming
    c = http.client.HTTPConnection("127.0.0.1", server.port, timeout=30)
    body, ctype = multipart(FAST.items(), [("photo", "big.png", b"\x89PNG\r\n\x1a\n" + os.urandom(2_050_000))])
    c.request("POST", "/api/runs", body=iter([body[i:i + 65536] for i in range(0, len(body), 65536)]),
              headers={"Content-Type": ctype}, encode_chunked=True)
    r = c.getresponse()
    assert r.status == 413 and "over the limit" in json.loads(r.read())["error"]
    c.close()
    assert runs_on_disk(server.runs) == []  # no run folder, no staging folder
    assert list(server.tmpdir.iterdir()) == []  # no spooled upload left in the server's TMPDIR


def test_cross_origin_posts_and_foreign_hosts_are_refused(server):
    files = [("photo", "p.png", example_png())]
    for h in ({"Origin": "http://evil.example"}, {"Sec-Fetch-Site": "cross-site"}, {"Sec-Fetch-Site": "same-site"},
              {"Origin": f"http://localhost:{server.port + 1}"}):
        status, _, body = post_run(server, FAST.items(), files, h)
        assert status == 403 and "cross-origin" in body["error"], (h, body)
    # DNS rebinding: a page of another name resolving to 127.0.0.1 reads nothing
    status, _, body = request(server.url + "/api/info", headers={"Host": "evil.example:80"})
    assert status == 400 and b"localhost" in body
    assert runs_on_disk(server.runs) == []


def test_traversal_and_unknown_ids_are_404(server):
    fake = "A" * 22
    for path in ("/api/runs/../../etc/passwd", f"/api/runs/{fake}/files/../../etc/passwd",
                 f"/api/runs/{fake}/files/..%2f..%2fetc%2fpasswd", f"/api/runs/{fake}/files/%2e%2e",
                 f"/api/runs/{fake}", f"/api/runs/{fake}/files/report.json", f"/api/runs/{fake}/zip",
                 "/api/runs/x", f"/runs/{fake}", "/static/..%2f__init__.py", "/static/index.html"):
        status, body = raw_get(server, path)
        assert status == 404 and b"passwd" not in body and b"root:" not in body, (path, status, body[:200])
    status, _, body = request(server.url + "/")
    assert status == 200 and b"Drop a portrait photo here" in body
    low = body.lower()
    assert b"http://" not in low and b"https://" not in low  # every asset from this server
    for name in ("app.js", "app.css"):
        status, _, body = request(f"{server.url}/static/{name}")
        assert status == 200 and b"http://" not in body and b"https://" not in body


# ---------------------------------------------------------------- concurrency, files, restart


@pytest.fixture(scope="module")
def burst(server):
    """20 uploads of the example at once (formats data and npz, previews off)."""
    def one(i):
        return post_run(server, {**FAST, "seed": str(i)}.items(), [("photo", f"p{i}.png", example_png())])

    with ThreadPoolExecutor(20) as ex:
        answers = list(ex.map(one, range(20)))
    accepted = [b["id"] for s, _, b in answers if s == 202]
    done = {rid: wait_for(server, rid) for rid in accepted}
    return answers, done


def test_20_concurrent_uploads_queue_4_none_lost(server, burst):
    answers, done = burst
    codes = [s for s, _, _ in answers]
    assert set(codes) <= {202, 503} and len(codes) == 20
    assert 4 <= codes.count(202) <= 12, codes  # 4 waiting (+ the one running), a few more as the queue drains
    for s, h, b in answers:
        if s == 503:
            assert int(h["Retry-After"]) >= 1 and "queue is full" in b["error"]
    ids = [b["id"] for s, _, b in answers if s == 202]
    assert len(set(ids)) == len(ids) and all(re.fullmatch(r"[A-Za-z0-9_-]{22}", i) for i in ids)
    assert sorted(ids) == runs_on_disk(server.runs)  # a folder for each accepted run, none for a refused one
    for rid, st in done.items():
        assert st["status"] == "done", st
        assert st["progress"] == 1.0 and [x["name"] for x in st["stages"]] == \
            ["preprocess", "irhairnet", "grow_trace", "curl", "groom", "metrics", "write"]
        assert {"strands.data", "strands.npz", "mask.png", "preprocess.png", "report.json"} <= set(st["files"])
        assert "viewer.html" not in st["files"]  # previews off
    seeds = sorted(st["options"]["seed"] for st in done.values())
    assert len(set(seeds)) == len(seeds)


def test_files_of_a_done_run_and_the_zip(server, burst):
    import io
    import zipfile

    from pipeline.io import load_strands

    rid, st = next(iter(burst[1].items()))
    got = {}
    for name in st["files"]:
        s, h, data = request(f"{server.url}/api/runs/{rid}/files/{name}")
        assert s == 200, name
        got[name] = data
    man = json.loads(got["manifest.json"]) if "manifest.json" in got else \
        json.loads((server.runs / rid / "out" / "manifest.json").read_text())
    import hashlib

    for name, e in man["files"].items():
        assert hashlib.sha256(got[name]).hexdigest() == e["sha256"], name
    report = json.loads(got["report.json"])
    tmp = server.tmpdir.parent / "dl"
    tmp.mkdir(exist_ok=True)
    (tmp / "s.data").write_bytes(got["strands.data"])
    (tmp / "s.npz").write_bytes(got["strands.npz"])
    a, b = load_strands(tmp / "s.data"), load_strands(tmp / "s.npz")
    assert a.num_strands == b.num_strands == report["num_strands"] > 0
    np.testing.assert_allclose(a.points, b.points, atol=1e-6)
    s, h, data = request(f"{server.url}/api/runs/{rid}/zip")
    assert s == 200 and h["Content-Type"] == "application/zip"
    with zipfile.ZipFile(io.BytesIO(data)) as z:
        names = {n.split("/", 1)[1]: z.read(n) for n in z.namelist()}
    assert set(names) == set(st["files"]) and all(names[n] == got[n] for n in names)
    s, _, body = request(f"{server.url}/api/runs/{rid}/files/photo.png")  # inputs are not files of the run
    assert s == 404


def test_killed_server_restarts_without_serving_a_half_written_run(server, burst, tmp_path):
    """A run killed mid-way (with its server: the worker dies too) is failed after the restart,
    with its partial outputs removed; a run whose manifest never got written (killed between
    the moves and the manifest) is not done either. The run killed here is a fix-the-mask
    rerun: a corrected mask uploaded for an earlier run's photo."""
    runs = tmp_path / "runs"
    runs.mkdir()
    first = Server(tmp_path, runs, "--ttl", "0")
    try:
        # an earlier done run of the burst, copied in, then made half-written
        import shutil

        src_id = next(iter(burst[1]))
        shutil.copytree(server.runs / src_id, runs / src_id)
        half = next(r for r in sorted(burst[1], reverse=True) if r != src_id)
        shutil.copytree(server.runs / half, runs / half)
        (runs / half / "out" / "manifest.json").unlink()
        first.kill()
        first = Server(tmp_path, runs, "--ttl", "0")
        assert status_of(first, src_id)["status"] == "done"
        st = status_of(first, half)
        assert st["status"] == "failed" and "interrupted" in st["error"]
        assert "strands.data" not in st["files"] and not (runs / half / "out").exists()
        # fix the mask: the earlier run's mask with its top rows cleared, uploaded for its photo
        s, _, mask_png = request(f"{first.url}/api/runs/{src_id}/files/mask.png")
        mask = cv2.imdecode(np.frombuffer(mask_png, np.uint8), cv2.IMREAD_GRAYSCALE)
        ys = np.nonzero(mask.max(axis=1))[0]
        fixed = mask.copy()
        fixed[: ys[0] + (ys[-1] - ys[0]) // 5] = 0
        fixed_png = cv2.imencode(".png", fixed)[1].tobytes()
        s, _, body = post_run(first, {**FAST, "from_run": src_id}.items(), [("mask", "fixed.png", fixed_png)])
        assert s == 202, body
        rid = body["id"]
        st = wait_for(first, rid, until=("running",), files=("mask.png",))
        assert st["mask_given"]
        s, _, early = request(f"{first.url}/api/runs/{rid}/files/mask.png")
        np.testing.assert_array_equal(cv2.imdecode(np.frombuffer(early, np.uint8), cv2.IMREAD_GRAYSCALE) > 127,
                                      fixed > 127)  # the run uses the corrected mask
        workers = first.children()
        assert workers
        first.kill()  # SIGKILL mid-run
        t0 = time.monotonic()
        while any(os.path.exists(f"/proc/{p}") and open(f"/proc/{p}/stat").read().split()[2] != "Z"
                  for p in workers):
            assert time.monotonic() - t0 < 20, "a worker outlived its killed server"
            time.sleep(0.1)
        assert not (runs / rid / "out" / "manifest.json").exists()
        second = Server(tmp_path, runs, "--ttl", "0")
        try:
            st = status_of(second, rid)
            assert st["status"] == "failed" and "interrupted" in st["error"], st
            assert set(st["files"]) <= {"mask.png", "preprocess.png"}
            assert raw_get(second, f"/api/runs/{rid}/files/report.json")[0] == 404
            assert not (runs / rid / "out").exists() and not list(runs.glob(".new-*"))
            assert status_of(second, src_id)["status"] == "done"
            assert status_of(second, half)["status"] == "failed"
        finally:
            second.kill(signal.SIGTERM)
    finally:
        first.kill()


def test_runs_older_than_the_ttl_are_removed(server, burst, tmp_path):
    import shutil

    runs = tmp_path / "runs"
    runs.mkdir()
    rid = next(iter(burst[1]))
    shutil.copytree(server.runs / rid, runs / rid)
    old = time.time() - 7200
    os.utime(runs / rid / "out" / "manifest.json", (old, old))
    s = Server(tmp_path, runs, "--ttl", "1h")
    try:
        t0 = time.monotonic()
        while (runs / rid).exists():
            assert time.monotonic() - t0 < 30, "the old run was not removed"
            time.sleep(0.2)
        assert request(f"{s.url}/api/runs/{rid}")[0] == 404
    finally:
        s.kill(signal.SIGTERM)


# ---------------------------------------------------------------- the page in headless Chromium


def test_chromium_upload_the_example_view_and_download_the_abc(tmp_path):
    """The page in real headless Chromium: "use the example" (the Warp tracer, 400 strands,
    .abc and .npz), the mask as soon as it exists, done, the embedded viewer draws the strands
    where they project, the .abc downloaded reads back with pipeline.io as the .npz; and the
    fix-the-mask step: a corrected mask chosen in the page starts a run that uses it."""
    need_program("chromium", "chromium")
    need_module("alembic3d", "alembic")
    from pipeline.io import load_strands
    from pipeline.viewer import camera, headless

    s = Server(tmp_path, tmp_path / "runs", "--ttl", "0")
    W, H = 1100, 1500
    try:
        with headless.Browser((W, H), timeout=120) as b:
            session = b.open(s.url + "/")
            t0 = time.monotonic()
            while not b.evaluate("!!(window.hdhairServe && window.hdhairServe.info)", session):
                assert time.monotonic() - t0 < 60
                time.sleep(0.1)
            b.evaluate("""(() => {
                document.getElementById('grower').value = 'trace';
                document.getElementById('strands').value = '400';
                for (const c of document.querySelectorAll('#formats input')) c.checked = ['abc', 'npz'].includes(c.value);
                document.getElementById('example').click(); })()""", session)
            seen_mask_while_running = False
            while True:
                st = json.loads(b.evaluate("JSON.stringify(window.hdhairServe.last)", session) or "null")
                if st and st["status"] == "running" and b.evaluate(
                        "document.getElementById('mask-img').complete && document.getElementById('mask-img').naturalWidth", session):
                    seen_mask_while_running = True
                if st and st["status"] in ("done", "failed"):
                    break
                assert time.monotonic() - t0 < RUN_TIMEOUT, st
                time.sleep(0.25)
            assert st["status"] == "done", st
            assert [x["name"] for x in st["stages"]] == ["preprocess", "irhairnet", "fit", "grow_trace", "fit_cover",
                                                         "curl", "groom", "metrics", "write"]  # the page's default: fit on
            assert seen_mask_while_running  # the mask was shown before the run was done
            rid = st["id"]
            assert b.evaluate("location.pathname", session) == f"/runs/{rid}"
            while not b.evaluate("(() => { const f = document.getElementById('viewer');"
                                 "const r = f.contentWindow && f.contentWindow.hdhairReport;"
                                 "return !!(r && r.done); })()", session):
                assert time.monotonic() - t0 < RUN_TIMEOUT
                time.sleep(0.2)
            rep = json.loads(b.evaluate("JSON.stringify(document.getElementById('viewer').contentWindow.hdhairReport)",
                                        session))
            assert rep["error"] is None and rep["first_frame_ms"] > 0, rep
            links = b.evaluate("[...document.querySelectorAll('#file-list a')].map(a => a.getAttribute('href'))",
                               session)
            zip_href = b.evaluate("document.getElementById('zip-link').getAttribute('href')", session)
            box = b.evaluate("(() => { const r = document.getElementById('viewer').getBoundingClientRect();"
                             "return [r.left, r.top, r.width, r.height]; })()", session)
            shot = b.screenshot(session)

            # fix the mask in the page: the run's mask with its top fifth cleared, chosen in the
            # file input, "Run again with this mask": a new run of the same photo with that mask
            mask = cv2.imdecode(np.frombuffer(request(f"{s.url}/api/runs/{rid}/files/mask.png")[2], np.uint8),
                                cv2.IMREAD_GRAYSCALE)
            ys = np.nonzero(mask.max(axis=1))[0]
            fixed = mask.copy()
            fixed[: ys[0] + (ys[-1] - ys[0]) // 5] = 0
            cv2.imwrite(str(tmp_path / "fixed mask.png"), fixed)
            doc = b.call("DOM.getDocument", {}, session)["root"]["nodeId"]
            node = b.call("DOM.querySelector", {"nodeId": doc, "selector": "#mask-file"}, session)["nodeId"]
            b.call("DOM.setFileInputFiles", {"files": [str(tmp_path / "fixed mask.png")], "nodeId": node}, session)
            b.evaluate("document.getElementById('mask-file').dispatchEvent(new Event('change'))", session)
            b.evaluate("document.getElementById('rerun').click()", session)
            while True:
                st2 = json.loads(b.evaluate("JSON.stringify(window.hdhairServe.last)", session) or "null")
                if st2 and st2["id"] != rid and "mask.png" in st2["files"]:
                    break
                assert not (st2 and st2["id"] != rid and st2["status"] == "failed"), st2
                assert time.monotonic() - t0 < 2 * RUN_TIMEOUT, st2
                time.sleep(0.25)
            assert st2["mask_given"] and st2["options"] == st["options"]
            assert b.evaluate("location.pathname", session) == f"/runs/{st2['id']}"
            used = cv2.imdecode(np.frombuffer(request(f"{s.url}/api/runs/{st2['id']}/files/mask.png")[2], np.uint8),
                                cv2.IMREAD_GRAYSCALE)
            np.testing.assert_array_equal(used > 127, fixed > 127)  # the rerun uses the corrected mask
        img = cv2.imdecode(np.frombuffer(shot, np.uint8), cv2.IMREAD_COLOR)
        x, y, w, h = (int(round(v)) for v in box)
        assert y + h <= img.shape[0], "the viewer is outside the window"
        region = img[y + 2:y + h - 2, x + 2:x + w - 2].astype(int)
        hair_like = (np.abs(region - 245).max(axis=2) > 40).mean()
        assert hair_like > 0.02, hair_like  # the embedded viewer drew something dark over its background
        assert f"/api/runs/{rid}/files/strands.abc" in links and zip_href == f"/api/runs/{rid}/zip"

        status, _, abc = request(s.url + f"/api/runs/{rid}/files/strands.abc")
        assert status == 200
        status, _, npz = request(s.url + f"/api/runs/{rid}/files/strands.npz")
        (tmp_path / "dl.abc").write_bytes(abc)
        (tmp_path / "dl.npz").write_bytes(npz)
        got, ref = load_strands(tmp_path / "dl.abc"), load_strands(tmp_path / "dl.npz")
        report = json.loads(request(s.url + f"/api/runs/{rid}/files/report.json")[2])
        assert got.num_strands == ref.num_strands == report["num_strands"] > 100
        np.testing.assert_array_equal(got.counts, ref.counts)
        np.testing.assert_allclose(got.points, ref.points, atol=1e-5)

        # the run's viewer page drawn on its own, front camera, no bust, no UI: the strands
        # are drawn where the downloaded .abc projects
        vw, vh = 800, 600
        with headless.Browser((vw, vh), timeout=120) as b:
            session = b.open(s.url + f"/api/runs/{rid}/files/viewer.html#view=front&bust=0&ui=0")
            t1 = time.monotonic()
            while not b.evaluate("!!(window.hdhairReport && window.hdhairReport.done)", session):
                assert time.monotonic() - t1 < 120
                time.sleep(0.1)
            front = cv2.imdecode(np.frombuffer(b.screenshot(session), np.uint8), cv2.IMREAD_COLOR)
        drawn = np.abs(front.astype(int) - 245).max(axis=2) > 12
        cams = camera.presets(got.bbox())
        q = camera.project(got.points.astype(np.float64), cams["front"], vw, vh)
        lines = np.zeros((vh, vw), np.uint8)
        pts = np.round(q[:, :2] * 4).astype(np.int32)
        cv2.polylines(lines, [pts[a:b_].reshape(-1, 1, 2) for a, b_ in zip(got.offsets[:-1], got.offsets[1:])
                              if b_ - a > 1], False, 1, 1, cv2.LINE_8, shift=2)
        near = cv2.dilate(lines, np.ones((9, 9), np.uint8)) > 0
        assert drawn.sum() > 3000, drawn.sum()
        assert drawn[near].sum() / drawn.sum() > 0.97  # nothing drawn off the hair
        within_1px = cv2.dilate(drawn.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        assert within_1px[lines > 0].mean() > 0.95  # the hair's projection is drawn (to a pixel)
    finally:
        s.kill(signal.SIGTERM)
