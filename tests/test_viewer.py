"""The 3-D viewer page: data block (decoded here with numpy from the documented layout),
the CLI, and rendering in real headless Chromium (software WebGL) checked against the
hair's projection computed in Python from the camera formulas of ``pipeline.viewer.camera``."""
import base64
import json
import re
import zlib
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
import torch
from extras import need_module, need_program

from kernels.grid import HairGrid
from kernels.strands import Strands
from pipeline.cli.app import main as cli_main
from pipeline.io.formats import save_strands
from pipeline.viewer import camera, headless
from pipeline.viewer.colors import default_strand_colors, strand_id_colors
from pipeline.viewer.page import build_page, decode_points, encode_points, thin_strands, write_page

GRID = HairGrid.default()
W, H = 800, 600
BG = np.array([245, 245, 245])


def page_data(html: str) -> dict:
    m = re.search(r'<script type="application/json" id="hdhair-data">(.*?)</script>', html, re.S)
    assert m, "no data block in the page"
    return json.loads(m.group(1))


def first_block(html: str) -> dict:
    """The page's first (small) data block: bust, preview strands, meta."""
    m = re.search(r'<script type="application/json" id="hdhair-first">(.*?)</script>', html, re.S)
    assert m, "no first block in the page"
    assert m.start() < html.index('id="hdhair-data"')  # before the data block in the file
    return json.loads(m.group(1))


def decode(s: str, dtype, cols=None) -> np.ndarray:
    a = np.frombuffer(base64.b64decode(s), dtype=dtype)
    return a.reshape(-1, cols) if cols else a


def page_codes(d: dict) -> np.ndarray:
    """(P, 3) int16 codes of the page's points, decoded from the documented coding: zlib of
    the byte planes (low bytes, then high bytes) of per-strand deltas mod 2**16."""
    raw = np.frombuffer(zlib.decompress(base64.b64decode(d["points"])), np.uint8)
    delta = (raw[: len(raw) // 2].astype(np.uint16) | raw[len(raw) // 2:].astype(np.uint16) << 8).reshape(-1, 3)
    counts = decode(d["counts"], "<u4")
    assert counts.sum() == len(delta)
    out, k = np.empty_like(delta), 0
    for n in counts:  # running sums (uint16: modulo 2**16), one strand at a time
        out[k:k + n] = np.cumsum(delta[k:k + n], axis=0, dtype=np.uint16)
        k += n
    return out.view(np.int16)


def page_points(d: dict) -> np.ndarray:
    """World points of the page: lo + (q + 32768) * step (the page's documented code)."""
    q = page_codes(d).astype(np.float64)
    return np.asarray(d["lo"]) + (q + 32768.0) * np.asarray(d["step"])


def random_strands(n: int, m: int, seed: int = 0) -> Strands:
    """``n`` random-walk strands of ``m`` points inside the hair grid."""
    rng = np.random.default_rng(seed)
    lo, ext = GRID.origin, GRID.extent
    root = lo + ext * (0.2 + 0.6 * rng.random((n, 1, 3)))
    walk = np.cumsum(rng.normal(0, 0.004, (n, m, 3)) + [0, -0.006, 0], axis=1)
    pts = np.clip(root + walk, lo, lo + ext).astype(np.float32)
    return Strands.from_padded(pts, np.full(n, m))


@pytest.fixture(scope="module")
def hair():
    """The generator's long wavy style: 2000 strands of 30 points."""
    from pipeline.data.synth import generate

    return generate("long_wavy", seed=3, n_strands=2000, points_per_strand=30)


# ---------------------------------------------------------------- page content


def test_quantisation_error_is_half_a_step():
    s = random_strands(500, 40)
    d = page_data(build_page(s, bust=False))
    back = page_points(d)
    step = np.asarray(d["step"])
    p64 = s.points.astype(np.float64)
    ext = p64.max(0) - p64.min(0)
    np.testing.assert_allclose(step, ext / 65535, rtol=1e-9)
    err = np.abs(back - s.points)
    assert (err <= step / 2 + 1e-7).all()  # float32 input: ~1e-7 m of rounding on top
    assert err.max() < 6e-6  # under 6 um for a box of at most 0.73 m
    np.testing.assert_array_equal(decode(d["counts"], "<u4"), s.counts)


def test_page_is_self_contained_and_small_for_10000_strands():
    s = random_strands(10000, 30, seed=1)
    html = build_page(s, photo=np.full((300, 200, 3), 90, np.uint8), mask=np.ones((300, 200), bool),
                      title="file:///x http://y")
    low = html.lower()
    assert "http://" not in low and "https://" not in low and "://" not in low
    assert not re.search(r"<script[^>]*\bsrc=", low) and "<link" not in low and "@import" not in low
    size = len(html.encode())
    d = page_data(html)
    plain = 4 / 3 * 6 * 300000  # 300,000 int16 points are 2.4 MB of plain base64
    assert len(d["points"]) < 0.85 * plain, len(d["points"])  # delta-coded and deflated
    assert 1.5e6 < size < 3.0e6, size
    assert d["meta"]["num_strands"] == 10000 and d["meta"]["points_shown"] == 300000
    assert d["photo"].startswith("data:image/jpeg;base64,") and d["mask"].startswith("data:image/png;base64,")
    assert d["meta"]["title"] == "file:///x http://y"  # the escaped URL decodes back


def test_point_coding_round_trips_with_wrapping_deltas():
    rng = np.random.default_rng(7)
    counts = np.array([5, 0, 1, 40, 0, 3, 2])
    q = rng.integers(-32768, 32768, (counts.sum(), 3)).astype(np.int16)
    q[5:9] = [[-32768, 32767, 0], [32767, -32768, 1], [-32768, 32767, -1], [0, 0, 0]]  # deltas wrap
    blob = encode_points(q, counts)
    d = {"points": base64.b64encode(blob).decode(), "counts": base64.b64encode(counts.astype("<u4")).decode()}
    np.testing.assert_array_equal(page_codes(d), q)  # the documented coding, decoded here
    np.testing.assert_array_equal(decode_points(blob, counts), q)
    with pytest.raises(ValueError, match="expected for 52 points"):
        decode_points(blob, counts + np.eye(len(counts), dtype=int)[0])


def test_preview_is_every_mth_strand_thinned_with_roots_and_tips():
    """The first block's preview: plain int16 codes of every m-th strand shown, each a
    subsequence of that strand's points (root and tip kept), within the point budget, with
    that strand's colours; absent when the points shown fit the budget."""
    s = random_strands(3000, 40, seed=4)
    color = np.random.default_rng(5).random((3000, 3))
    html = build_page(s, bust=False, color=color, preview_points=9000)
    d, f = page_data(html), first_block(html)
    pv = f["preview"]
    m = pv["strand_stride"]
    counts, codes = decode(pv["counts"], "<u4"), decode(pv["points"], "<i2", 3)
    assert m > 1 and len(counts) == len(range(0, 3000, m)) and counts.sum() == len(codes) <= 9000
    assert counts.min() >= 8  # each preview strand is still a curve
    full, fc = page_codes(d), decode(d["counts"], "<u4")
    offs, poffs = (np.concatenate([[0], np.cumsum(c.astype(np.int64))]) for c in (fc, counts))
    for j, i in enumerate(range(0, 3000, m)):
        mine, theirs = codes[poffs[j]:poffs[j + 1]], full[offs[i]:offs[i + 1]]
        np.testing.assert_array_equal(mine[[0, -1]], theirs[[0, -1]])
        hit = (theirs[None, :, :] == mine[:, None, :]).all(axis=2)  # (mine, theirs)
        assert (np.diff(hit.argmax(axis=1)) > 0).all() and hit.any(axis=1).all()  # a subsequence
    for mode in ("id", "hair"):
        np.testing.assert_array_equal(decode(pv["colors"][mode], "u1", 3), decode(d["colors"][mode], "u1", 3)[::m])
    assert f["meta"] == d["meta"] and f["lo"] == d["lo"] and f["step"] == d["step"]
    assert "preview" not in first_block(build_page(s, bust=False, preview_points=120000))


def test_default_colours_are_shared_with_the_previews():
    s = random_strands(50, 10)
    d = page_data(build_page(s, bust=False))
    ids = decode(d["colors"]["id"], "u1", 3)
    np.testing.assert_array_equal(ids, np.round(strand_id_colors(50) * 255))
    assert d["meta"]["default_color"] == "id" and "hair" not in d["colors"]
    from pipeline.job import preview

    assert preview.strand_colors is strand_id_colors
    hair = np.tile([[0.30, 0.18, 0.10]], (50, 1)).astype(np.float32)
    np.testing.assert_array_equal(default_strand_colors(50, hair), hair)
    d = page_data(build_page(s, color=hair, bust=False))
    assert d["meta"]["default_color"] == "hair"
    np.testing.assert_array_equal(decode(d["colors"]["hair"], "u1", 3), np.round(hair * 255))
    # the front preview of a one-colour groom shows only shades of that colour
    img = preview.render_view(s, 0.0, 128, colors=default_strand_colors(50, hair)).astype(int)
    bare = preview.render_view(Strands.empty(), 0.0, 128).astype(int)
    hairpix = img[(np.abs(img - bare).sum(2) > 0) & (img.max(2) > 40)].astype(float)
    ratio = hairpix[:, 1] / np.maximum(hairpix[:, 0], 1)
    assert len(hairpix) > 50 and np.median(np.abs(ratio - 0.18 / 0.30)) < 0.05


def test_thinning_keeps_roots_and_tips():
    s = random_strands(100, 50, seed=2)
    t = thin_strands(s, 2000)
    assert t.num_points <= 2000 and t.num_strands == 100
    np.testing.assert_array_equal(t.roots(), s.roots())
    np.testing.assert_array_equal(t.tips(), s.tips())
    assert thin_strands(s, 10**6) is s
    with pytest.raises(ValueError, match="max_points"):
        thin_strands(s, 150)


def test_bad_input_is_refused():
    s = random_strands(10, 5)
    with pytest.raises(ValueError, match="no strand points"):
        build_page(Strands.empty())
    with pytest.raises(ValueError, match=r"shape \(10, 3\)"):
        build_page(s, color=np.zeros((9, 3)))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        build_page(s, color=np.full((10, 3), 2.0))
    with pytest.raises(ValueError, match="guide"):
        build_page(s, guide=np.zeros(3, bool))
    with pytest.raises(ValueError, match="preview_points"):
        build_page(s, preview_points=1)
    bad = s.with_points(np.where(np.arange(s.num_points)[:, None] == 3, np.nan, s.points).astype(np.float32))
    with pytest.raises(ValueError):
        build_page(bad)


def test_bust_is_decimated_and_close_to_the_reference():
    from pipeline.data.bust import bust_sdf_reference, reference_bust

    html = build_page(random_strands(5, 5))
    assert "bust" not in page_data(html)  # in the first block only
    b = first_block(html)["bust"]
    v = np.asarray(b["lo"]) + (decode(b["points"], "<i2", 3).astype(np.float64) + 32768) * np.asarray(b["step"])
    f = decode(b["faces"], "<u2" if b["index_bytes"] == 2 else "<u4", 3)
    assert f.max() < len(v) and len(f) < len(reference_bust().faces) / 2
    assert np.abs(bust_sdf_reference(v)).max() < 0.006  # within a cluster cell of the surface


# ---------------------------------------------------------------- command line


def test_hdhair_view_on_a_data_file(tmp_path, capsys):
    s = random_strands(300, 20, seed=4)
    save_strands(s, tmp_path / "h.data")
    photo = tmp_path / "p.png"
    cv2.imwrite(str(photo), np.full((64, 48, 3), 120, np.uint8))
    assert cli_main(["view", str(tmp_path / "h.data"), "--photo", str(photo)]) == 0
    out = tmp_path / "h.data.html"
    d = page_data(out.read_text())
    assert np.abs(page_points(d) - s.points).max() < 6e-6
    assert d["meta"]["title"] == "h.data" and "photo" in d and "mask" not in d
    assert "wrote" in capsys.readouterr().out
    assert cli_main(["view", str(tmp_path / "missing.data")]) == 2
    assert cli_main(["view", str(tmp_path / "h.data"), "-o", str(tmp_path / "x.png")]) == 2
    assert "must end in .html" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()


def test_hdhair_view_on_an_abc_file_with_guides_and_colour(tmp_path):
    need_module("alembic3d", "alembic")
    s = random_strands(200, 12, seed=5)
    guide = np.arange(200) % 10 == 0
    color = np.random.default_rng(0).random((200, 3)).astype(np.float32)
    save_strands(s, tmp_path / "g.abc", guide=guide, color=color)
    assert cli_main(["view", str(tmp_path / "g.abc"), "-o", str(tmp_path / "g.html"), "--no-bust"]) == 0
    d = page_data((tmp_path / "g.html").read_text())
    assert "bust" not in d and d["meta"]["num_guides"] == 20
    assert d["meta"]["default_color"] == "hair"  # the groom colour is the default colouring
    np.testing.assert_allclose(decode(d["colors"]["hair"], "u1", 3) / 255, color, atol=0.5 / 255 + 1e-6)
    np.testing.assert_array_equal(decode(d["guide"], "u1"), guide.astype(np.uint8))
    assert np.abs(page_points(d) - s.points).max() < 1e-5  # .abc stores centimetres


def test_run_outputs_write_the_viewer_only_with_previews(tmp_path, monkeypatch):
    from pipeline.job import preview, run
    from pipeline.photo import debug_sheet

    monkeypatch.setattr(preview, "write_previews", lambda result, out: {})
    monkeypatch.setattr(debug_sheet, "debug_sheet", lambda inputs, path: (path.write_bytes(b"png"), path)[1])
    s = random_strands(40, 8)
    inputs = SimpleNamespace(image_fine=np.full((512, 512, 3), 100, np.uint8),
                             mask_fine=np.zeros((512, 512), bool))
    res = SimpleNamespace(strands=s, occupancy=torch.zeros(2, 2, 2, dtype=torch.uint8),
                          orientation=torch.zeros(2, 2, 2, 3), inputs=inputs, groom=None)
    files = run.write_outputs(res, tmp_path / "a", ["data"], previews=True)
    assert "viewer.html" in files and files["viewer.html"].name == "viewer.html"
    d = page_data(files["viewer.html"].read_text())
    assert d["meta"]["num_strands"] == 40 and "photo" in d and "mask" in d
    files = run.write_outputs(res, tmp_path / "b", ["data"], previews=False)
    assert "viewer.html" not in files and not (tmp_path / "b" / "viewer.html").exists()


# ---------------------------------------------------------------- headless Chromium


def _region(points_px: np.ndarray, strands: Strands, size=(W, H)) -> np.ndarray:
    """(H, W) uint8 mask of the strands drawn as 1-px polylines at ``points_px`` (P, 2)."""
    m = np.zeros((size[1], size[0]), np.uint8)
    pts = np.round(points_px * 4).astype(np.int32)
    lines = [pts[a:b].reshape(-1, 1, 2) for a, b in zip(strands.offsets[:-1], strands.offsets[1:]) if b - a > 1]
    cv2.polylines(m, lines, False, 1, 1, cv2.LINE_8, shift=2)
    return m


def _drawn(png) -> np.ndarray:
    img = cv2.cvtColor(cv2.imread(str(png)), cv2.COLOR_BGR2RGB).astype(int)
    assert img.shape == (H, W, 3)
    return img, np.abs(img - BG).max(axis=2) > 12


GUIDES = np.arange(2000) % 50 == 0  # one strand in 50 is a guide


@pytest.fixture(scope="module")
def rendered(hair, tmp_path_factory):
    need_program("chromium", "chromium")
    tmp = tmp_path_factory.mktemp("viewer")
    page = write_page(tmp / "hair.html", hair, title="long_wavy", guide=GUIDES)
    shots = {}
    for name, hash_ in (("front", "view=front&bust=0&ui=0"), ("side", "view=side&bust=0&ui=0&color=direction"),
                        ("front_bust", "view=front&ui=0"), ("guides", "view=front&bust=0&ui=0&guides=only")):
        shots[name] = _drawn(headless.screenshot(page, tmp / f"{name}.png", hash_, (W, H)))
    report = headless.first_frame(page, "view=back&color=depth", (W, H))
    d = page_data(page.read_text())
    d["first"] = first_block(page.read_text())
    return page, d, shots, report


@pytest.mark.parametrize("view", ["front", "side"])
def test_chromium_draws_the_strands_where_the_hair_projects(rendered, hair, view):
    page, d, shots, _ = rendered
    img, drawn = shots[view]
    q = camera.project(page_points(d), d["meta"]["cameras"][view], W, H)
    lines = _region(q[:, :2], hair)
    near = cv2.dilate(lines, np.ones((7, 7), np.uint8)) > 0
    dense = cv2.blur(lines.astype(np.float32), (5, 5)) > 0.4
    assert drawn.sum() > 20000 and dense.sum() > 5000
    assert drawn[near].sum() / drawn.sum() > 0.99  # nothing is drawn off the hair
    assert drawn[dense].mean() > 0.95  # where the hair is dense every pixel is covered
    assert not drawn[~cv2.dilate(near.astype(np.uint8), np.ones((31, 31), np.uint8)).astype(bool)].any()
    iou = lambda m: (drawn & m).sum() / (drawn | m).sum()
    assert iou(near) > 0.85
    for other in set(camera.PRESETS) - {view}:  # every other preset's projection fits worse
        q2 = camera.project(page_points(d), d["meta"]["cameras"][other], W, H)
        near2 = cv2.dilate(_region(q2[:, :2], hair), np.ones((7, 7), np.uint8)) > 0
        assert iou(near) - iou(near2) > 0.1, other


def test_chromium_direction_colours_follow_the_tangents(rendered, hair):
    page, d, shots, _ = rendered
    img, drawn = shots["side"]
    t = hair.tangents()  # expected colour 0.5 + 0.5 * tangent (no shading in this mode)
    want = 255 * (0.5 + 0.5 * t[np.linalg.norm(t, axis=1) > 0.5]).mean(axis=0)
    got = img[drawn].mean(axis=0)
    assert np.abs(got - want).max() < 20, (got, want)
    assert got[1] < got[0] and got[1] < got[2]  # hanging hair: tangent mostly -y, green lowest


def test_chromium_draws_the_bust_inside_its_silhouette(rendered):
    page, d, shots, _ = rendered
    _, hair_only = shots["front"]
    img, with_bust = shots["front_bust"]
    b = d["first"]["bust"]
    v = np.asarray(b["lo"]) + (decode(b["points"], "<i2", 3).astype(np.float64) + 32768) * np.asarray(b["step"])
    f = decode(b["faces"], "<u2" if b["index_bytes"] == 2 else "<u4", 3)
    q = camera.project(v, d["meta"]["cameras"]["front"], W, H)[:, :2]
    sil = np.zeros((H, W), np.uint8)
    for tri in np.round(q[f]).astype(np.int32):
        cv2.fillConvexPoly(sil, tri, 1)
    sil = cv2.dilate(sil, np.ones((5, 5), np.uint8)) > 0
    new = with_bust & ~hair_only
    assert new.sum() > 20000
    assert new[sil].sum() / new.sum() > 0.99
    skin = img[new & sil]
    assert (skin[:, 0] > skin[:, 2]).mean() > 0.95  # warm skin tone (0.80, 0.68, 0.60) shaded


def test_chromium_shows_only_the_guides_when_asked(rendered, hair):
    page, d, shots, _ = rendered
    _, drawn = shots["guides"]
    _, all_drawn = shots["front"]
    cam = d["meta"]["cameras"]["front"]
    g = hair.subset(np.flatnonzero(GUIDES))
    near = cv2.dilate(_region(camera.project(g.points, cam, W, H)[:, :2], g), np.ones((7, 7), np.uint8)) > 0
    assert drawn.sum() > 5000 and drawn.sum() < 0.8 * all_drawn.sum()
    assert drawn[near].sum() / drawn.sum() > 0.99  # only guide strands are drawn
    others = all_drawn & ~(cv2.dilate(near.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0)
    assert others.sum() > 3000 and drawn[others].mean() < 0.005  # the other strands are not


def test_chromium_reports_the_first_frame(rendered):
    page, d, shots, report = rendered
    assert report["error"] is None, report
    assert report["first_frame_ms"] and report["first_frame_ms"] > 0
    assert report["view"] == "back" and report["color"] == "depth"  # the URL hash was applied
    assert "first frame" in report["title"]
    assert report["antialias"] is False  # SwiftShader is recognised as a software renderer
    assert report["first_frame_kind"] == "preview"  # 60,000 points: more than the preview's 40,000


def test_chromium_draws_the_coarse_level_first_then_every_point(tmp_path):
    """Software WebGL: with more points than the coarse budget (#coarse=N, 250,000 by
    default) the first frame draws every 2nd point, the next one every point; #lod=2 keeps
    the coarse level. Zigzag strands (every odd point 3 mm to the side) tell them apart: the
    coarse level is a straight line through the even points."""
    need_program("chromium", "chromium")
    n, m = 60, 40
    k = np.arange(m)
    pts = np.stack([np.broadcast_to(np.linspace(-0.15, 0.15, n)[:, None] + 0.003 * (k % 2), (n, m)),
                    np.broadcast_to(1.70 - 0.008 * k, (n, m)), np.full((n, m), 0.05)], axis=2)
    s = Strands.from_padded(pts.astype(np.float32), np.full(n, m))
    page = write_page(tmp_path / "zigzag.html", s, bust=False)
    budget = n * (m // 2 + 1) + 10  # room for every 2nd point (and the tips), not for all
    rep = headless.page_report(page, f"view=front&ui=0&coarse={budget}")["report"]
    assert rep["error"] is None and rep["first_frame_coarse"] is True and rep["coarse_stride"] == 2
    assert rep["phases"]["full_frame"] > rep["first_frame_ms"]
    cam = page_data(page.read_text())["meta"]["cameras"]["front"]
    keep = (k % 2 == 0) | (k == m - 1)
    coarse = Strands.from_padded(pts[:, keep].astype(np.float32), np.full(n, keep.sum()))
    near = {name: cv2.dilate(_region(camera.project(st.points, cam, W, H)[:, :2], st), np.ones((3, 3), np.uint8)) > 0
            for name, st in (("full", s), ("coarse", coarse))}
    shots = {name: _drawn(headless.screenshot(page, tmp_path / f"{name}.png", f"view=front&ui=0&coarse={budget}{h}",
                                              (W, H)))[1] for name, h in (("full", ""), ("coarse", "&lod=2"))}
    for name, other in (("full", "coarse"), ("coarse", "full")):
        drawn = shots[name]
        assert drawn.sum() > 3000, name
        assert near[name][drawn].mean() > 0.99, name  # drawn along its own polylines
    assert near["coarse"][shots["full"]].mean() < 0.8  # the zigzag is not the straight line
    assert (shots["full"] & ~shots["coarse"]).sum() > 0.3 * shots["full"].sum()  # steep lines: a pixel a row


@pytest.mark.parametrize("view", ["front", "side"])
def test_chromium_draws_the_preview_first_then_every_point(tmp_path, hair, view):
    """A page with more points than its preview budget draws the preview strands (every m-th
    strand, from the first block) as its first frame, then every strand. #lod=3 keeps the
    preview as a still: it is drawn along the preview strands' projection only, and the
    settled view (no #lod) fills in between them. (The other Chromium tests check such a
    page's settled view against the projection of every strand: `rendered` has a preview.)"""
    need_program("chromium", "chromium")
    page = write_page(tmp_path / "hair.html", hair, bust=False, preview_points=3000)
    text = page.read_text()
    d, pv = page_data(text), first_block(text)["preview"]
    rep = headless.page_report(page, f"view={view}&ui=0")["report"]
    m, counts = pv["strand_stride"], decode(pv["counts"], "<u4")
    assert rep["error"] is None and rep["first_frame_kind"] == "preview" and rep["first_frame_coarse"] is False
    assert rep["preview_strands"] == len(counts) == len(range(0, hair.num_strands, m)) and m > 1
    assert rep["phases"]["full_frame"] > rep["first_frame_ms"]
    cam = d["meta"]["cameras"][view]
    codes = decode(pv["points"], "<i2", 3).astype(np.float64)
    p = np.asarray(d["lo"]) + (codes + 32768.0) * np.asarray(d["step"])
    ps = Strands.from_lengths(p.astype(np.float32), counts)
    near = cv2.dilate(_region(camera.project(ps.points, cam, W, H)[:, :2], ps), np.ones((7, 7), np.uint8)) > 0
    shots = {name: _drawn(headless.screenshot(page, tmp_path / f"{name}.png", f"view={view}&ui=0{h}", (W, H)))[1]
             for name, h in (("preview", "&lod=3"), ("settled", ""))}
    drawn, settled = shots["preview"], shots["settled"]
    assert drawn.sum() > 3000
    assert drawn[near].sum() / drawn.sum() > 0.99  # only the preview strands are drawn
    assert settled.sum() > 2 * drawn.sum()  # the settled view draws every strand:
    assert drawn[near].mean() < 0.6 and settled[near].mean() > 0.85  # it fills in between the preview's
