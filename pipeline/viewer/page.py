"""Build the self-contained 3-D viewer page (``viewer.html``) for a strand model.

The page is one HTML file: the template ``viewer.html`` of this package (WebGL code, no
external script, no network) with two data blocks filled in, all binary arrays
little-endian and base64-encoded inside ``<script type="application/json">`` blocks. The
small first block (``id="hdhair-first"``) comes before the large one in the file, so the
page draws its first frame from it while the browser still parses the rest:

| block | key | content |
| --- | --- | --- |
| first | ``bust`` | (V, 3) int16 vertices quantised the same way, (F, 3) uint16/uint32 faces |
| first | ``preview`` | the preview strands (below), when the page shows more than ``preview_points`` |
| first | ``meta``, ``lo``, ``step`` | as in the data block |
| data | ``points`` | (P', 3) int16 quantised positions (below), delta-coded and deflated (below) |
| data | ``counts`` | (S,) uint32 points per strand shown |
| data | ``colors`` | mode -> (S, 3) uint8 per-strand sRGB (:mod:`.colors`: ``id``, ``hair`` when known) |
| data | ``guide`` | (S,) uint8, 1 for guide strands (only when the groom has guides) |
| data | ``photo``, ``mask`` | data URIs (JPEG, PNG) of the side panel, when known |
| data | ``meta`` | counts, lengths (metres, from the full-resolution strands), cameras |

Preview (:func:`preview_strands`): every ``strand_stride``-th strand shown, thinned along
each strand (:func:`thin_strands`) to at most ``preview_points`` points in all, as
``{"strand_stride": m, "counts": (S0,) uint32, "points": (P0, 3) int16 plain codes,
"colors": mode -> (S0, 3) uint8}`` (preview strand ``j`` is strand ``j * m``). The page
draws it as its first frame, then every point once the data block is parsed.

Quantisation: with ``lo`` the box minimum and ``step = (hi - lo) / 65535`` per axis,
``q = round((p - lo) / step) - 32768`` (int16) and ``p' = lo + (q + 32768) * step``, so
``|p' - p| <= step / 2`` per axis (5.5 um over the 0.73 m hair grid). Strands with more
than ``max_points`` points in all keep every k-th point (root and tip always kept).

Point coding (:func:`encode_points`): along each strand the first point's codes as they are,
then each point's difference from the previous one (int16, modulo 2**16); the (P', 3)
differences stored byte-planar (the 3P' low bytes, then the 3P' high bytes) and compressed
with zlib (RFC 1950, the browser's ``DecompressionStream("deflate")``): about a quarter
smaller than the plain codes for hair, whose neighbouring points are close.
"""
from __future__ import annotations

import base64
import functools
import json
import zlib
from pathlib import Path
from typing import Dict, Tuple

import numpy as np

from kernels.strands import Strands

from . import camera
from .colors import check_strand_colors, default_mode, strand_id_colors

TEMPLATE = Path(__file__).with_name("viewer.html")
#: placeholder in the template replaced by the JSON data block
DATA_MARK = "/*HDHAIR_DATA*/"
#: placeholder in the template replaced by the first (small) JSON block
FIRST_MARK = "/*HDHAIR_FIRST*/"
#: points shown at most (10,000 strands of 60 points); more are thinned along each strand
DEFAULT_MAX_POINTS = 600_000
#: points of the preview strands at most (the first frame, drawn before the data block is parsed)
DEFAULT_PREVIEW_POINTS = 40_000
#: points per preview strand aimed at (fewer strands, each still a curve)
PREVIEW_STRAND_POINTS = 30
#: bust vertex-cluster size in metres (97k triangles -> 27k)
BUST_CELL_M = 0.006
#: longest side of the side-panel images in pixels
PANEL_SIZE = 512


def _b64(a: np.ndarray, dtype: str) -> str:
    return base64.b64encode(np.ascontiguousarray(a, dtype=dtype).tobytes()).decode("ascii")


def quantize(points: np.ndarray, lo: np.ndarray, step: np.ndarray) -> np.ndarray:
    """(N, 3) world points -> (N, 3) int16 codes ``round((p - lo) / step) - 32768`` (clipped)."""
    q = np.round((np.asarray(points, np.float64) - lo) / step) - 32768.0
    return np.clip(q, -32768, 32767).astype(np.int16)


def dequantize(q: np.ndarray, lo: np.ndarray, step: np.ndarray) -> np.ndarray:
    """(N, 3) int16 codes -> (N, 3) float64 world points ``lo + (q + 32768) * step``."""
    return np.asarray(lo, np.float64) + (np.asarray(q, np.float64) + 32768.0) * step


def encode_points(q: np.ndarray, counts: np.ndarray) -> bytes:
    """(P, 3) int16 codes of strands with ``counts`` (S,) points -> the page's point coding
    (module docstring): per-strand deltas mod 2**16, byte-planar, zlib."""
    counts = np.asarray(counts, np.int64)
    q = np.ascontiguousarray(q, np.int16)
    if q.shape != (int(counts.sum()), 3):
        raise ValueError(f"codes must have shape ({int(counts.sum())}, 3) for these counts, got {q.shape}")
    d = q.astype(np.int32)
    d[1:] -= d[:-1]
    starts = (np.cumsum(counts) - counts)[counts > 0]
    d[starts] = q[starts]
    planes = (d & 0xFFFF).astype("<u2").view(np.uint8).reshape(-1, 2).T  # (2, 3P): low, high
    return zlib.compress(np.ascontiguousarray(planes).tobytes(), 6)


def decode_points(blob: bytes, counts: np.ndarray) -> np.ndarray:
    """Inverse of :func:`encode_points`: (P, 3) int16 codes; ValueError when the data do not
    hold exactly the points of ``counts`` (never inflates more than that)."""
    counts = np.asarray(counts, np.int64)
    P = int(counts.sum())
    dec = zlib.decompressobj()
    raw = dec.decompress(blob, 6 * P + 1)
    if len(raw) != 6 * P or dec.unconsumed_tail:
        raise ValueError(f"point data hold {'more than ' if dec.unconsumed_tail else ''}{len(raw)} bytes, "
                         f"{6 * P} expected for {P} points")
    b = np.frombuffer(raw, np.uint8).reshape(2, -1).astype(np.uint16)
    d = (b[0] | (b[1] << 8)).view(np.int16).reshape(P, 3).astype(np.int64)
    csum = np.cumsum(d, axis=0)
    start = np.repeat(np.cumsum(counts) - counts, counts)  # first point of each point's strand
    base = np.where(start[:, None] > 0, csum[np.maximum(start - 1, 0)], 0)
    return ((csum - base + 32768) % 65536 - 32768).astype(np.int16)


def quantization_box(points: np.ndarray):
    """``(lo (3,), step (3,))`` float64 of the int16 code for the box of ``points`` (N, 3)."""
    p = np.asarray(points, np.float64)
    lo, hi = p.min(axis=0), p.max(axis=0)
    step = np.maximum(hi - lo, 1e-6) / 65535.0
    return lo, step


def thin_strands(strands: Strands, max_points: int) -> Strands:
    """Every k-th point of each strand (root and tip kept), k the smallest stride that
    brings the total to at most ``max_points`` (points beyond it are never dropped when the
    strands already fit)."""
    if strands.num_points <= max_points:
        return strands
    if max_points < 2 * strands.num_strands:
        raise ValueError(f"max_points={max_points} cannot show {strands.num_strands} strands "
                         f"(needs at least 2 points per strand)")
    counts = strands.counts
    for k in range(2, int(counts.max()) + 1):
        kept = np.where(counts > 0, (counts - 1 + k - 1) // k + 1, 0)  # ceil((n-1)/k) + 1
        kept = np.minimum(kept, counts)
        if kept.sum() <= max_points:
            break
    sid = strands.strand_ids()
    local = np.arange(strands.num_points) - strands.offsets[:-1][sid]
    last = counts[sid] - 1
    keep = (local % k == 0) | (local == last)
    return Strands.from_lengths(strands.points[keep], np.bincount(sid[keep], minlength=strands.num_strands))


def preview_strands(strands: Strands, max_points: int):
    """``(m, preview)``: every ``m``-th strand of ``strands``, thinned along each strand to
    at most ``max_points`` points in all (about :data:`PREVIEW_STRAND_POINTS` per strand);
    None when ``strands`` already fit in ``max_points`` (the page then needs no preview)."""
    S = strands.num_strands
    if strands.num_points <= max_points:
        return None
    if max_points < 2:
        raise ValueError(f"preview_points={max_points} cannot show a strand (needs at least 2 points)")
    m = max(1, -(-S * PREVIEW_STRAND_POINTS // max_points))
    while True:
        sub = strands.subset(np.arange(0, S, m))
        if 2 * sub.num_strands <= max_points or sub.num_points <= max_points:
            return m, thin_strands(sub, max_points)
        m += 1


@functools.lru_cache(maxsize=1)
def _bust_mesh():
    from pipeline.data.bust import bust_arrays

    from .mesh import cluster_decimate

    return cluster_decimate(*bust_arrays(), BUST_CELL_M)


def _image_uri(img: np.ndarray, kind: str) -> str:
    import cv2

    a = np.asarray(img)
    if a.dtype == bool:
        a = a.astype(np.uint8) * 255
    if a.dtype != np.uint8:
        raise ValueError(f"side-panel {kind} must be uint8 or bool, got {a.dtype}")
    if a.ndim not in (2, 3):
        raise ValueError(f"side-panel {kind} must be (H, W) or (H, W, 3), got shape {a.shape}")
    s = PANEL_SIZE / max(a.shape[:2])
    if s < 1:
        a = cv2.resize(a, (max(1, round(a.shape[1] * s)), max(1, round(a.shape[0] * s))),
                       interpolation=cv2.INTER_AREA)
    if a.ndim == 3:
        a = cv2.cvtColor(a[..., :3], cv2.COLOR_RGB2BGR)
    ext, mime, opts = ((".jpg", "image/jpeg", [cv2.IMWRITE_JPEG_QUALITY, 88]) if kind == "photo"
                       else (".png", "image/png", []))
    ok, buf = cv2.imencode(ext, a, opts)
    if not ok:
        raise ValueError(f"could not encode the side-panel {kind}")
    return f"data:{mime};base64," + base64.b64encode(buf.tobytes()).decode("ascii")


def page_data(strands: Strands, *, color=None, guide=None, photo=None, mask=None, title: str = "",
              bust: bool = True, max_points: int = DEFAULT_MAX_POINTS,
              preview_points: int = DEFAULT_PREVIEW_POINTS) -> Tuple[Dict, Dict]:
    """The page's ``(first, data)`` blocks (JSON-ready dicts, module docstring); arguments as
    in :func:`build_page`."""
    strands.validate()
    strands.check_finite()
    S = strands.num_strands
    if S == 0 or strands.num_points == 0:
        raise ValueError("no strand points to show")
    shown = thin_strands(strands, int(max_points))
    lo, step = quantization_box(strands.points)
    colors = {"id": strand_id_colors(S)}
    if color is not None:
        colors["hair"] = check_strand_colors(color, S)
    data = {
        "points": base64.b64encode(encode_points(quantize(shown.points, lo, step), shown.counts)).decode("ascii"),
        "counts": _b64(shown.counts, "<u4"),
        "colors": {k: _b64(np.round(c * 255), "u1") for k, c in colors.items()},
        "lo": [float(v) for v in lo],
        "step": [float(v) for v in step],
    }
    if guide is not None:
        g = np.asarray(guide).reshape(-1)
        if g.shape != (S,):
            raise ValueError(f"guide must have shape ({S},), got {g.shape}")
        if g.any():
            data["guide"] = _b64(g.astype(bool), "u1")
    first = {"lo": data["lo"], "step": data["step"]}
    if bust:
        v, f = _bust_mesh()
        blo, bstep = quantization_box(v)
        first["bust"] = {"points": _b64(quantize(v, blo, bstep), "<i2"), "lo": [float(x) for x in blo],
                         "step": [float(x) for x in bstep], "index_bytes": 2 if len(v) < 65536 else 4}
        first["bust"]["faces"] = _b64(f, "<u2" if len(v) < 65536 else "<u4")
    pre = preview_strands(shown, int(preview_points))
    if pre is not None:
        m, ps = pre
        first["preview"] = {"strand_stride": m, "counts": _b64(ps.counts, "<u4"),
                            "points": _b64(quantize(ps.points, lo, step), "<i2"),
                            "colors": {k: _b64(np.round(c[::m] * 255), "u1") for k, c in colors.items()}}
    if photo is not None:
        data["photo"] = _image_uri(photo, "photo")
    if mask is not None:
        data["mask"] = _image_uri(mask, "mask")
    L = strands.lengths()
    nz = L[strands.counts > 1]
    stats = {"mean": float(nz.mean()), "median": float(np.median(nz)), "min": float(nz.min()),
             "max": float(nz.max())} if len(nz) else {"mean": 0.0, "median": 0.0, "min": 0.0, "max": 0.0}
    data["meta"] = {
        "title": str(title),
        "num_strands": S,
        "num_points": int(strands.num_points),
        "points_shown": int(shown.num_points),
        "num_guides": int(np.count_nonzero(guide)) if guide is not None else 0,
        "length_m": stats,
        "quant_step_m": float(step.max()),
        "default_color": default_mode(color),
        "fov_deg": camera.FOV_DEG,
        "cameras": camera.presets(strands.bbox()),
        "background": [245, 245, 245],
    }
    first["meta"] = data["meta"]
    return first, data


def _json_block(obj) -> str:
    # "<" escaped so no "</script>" can end the block; "://" escaped so the page names no URL
    return json.dumps(obj, separators=(",", ":")).replace("<", "\\u003c").replace("://", ":\\/\\/")


def build_page(strands: Strands, *, color=None, guide=None, photo=None, mask=None, title: str = "",
               bust: bool = True, max_points: int = DEFAULT_MAX_POINTS,
               preview_points: int = DEFAULT_PREVIEW_POINTS) -> str:
    """The viewer page as HTML text.

    Args:
        strands: world-frame strands (metres, root first).
        color: optional (S, 3) float sRGB in [0, 1] hair colour per strand (groom ``color``).
        guide: optional (S,) bool, True for guide strands (groom ``guide``).
        photo: optional (H, W, 3) uint8 RGB photo for the side panel.
        mask: optional (H, W) bool/uint8 hair mask for the side panel.
        title: shown in the page's title and header (e.g. the file name).
        bust: include the reference bust mesh.
        max_points: at most this many points are shown (see :func:`thin_strands`).
        preview_points: at most this many points in the first frame's preview strands
            (:func:`preview_strands`; no preview when the points shown fit).
    """
    first, data = page_data(strands, color=color, guide=guide, photo=photo, mask=mask, title=title,
                            bust=bust, max_points=max_points, preview_points=preview_points)
    template = TEMPLATE.read_text(encoding="utf-8")
    if template.count(FIRST_MARK) != 1 or template.count(DATA_MARK) != 1 or \
            template.index(FIRST_MARK) > template.index(DATA_MARK):
        raise RuntimeError(f"{TEMPLATE} must hold the marks {FIRST_MARK} and then {DATA_MARK}, once each")
    head, rest = template.split(FIRST_MARK)
    mid, tail = rest.split(DATA_MARK)  # split, not replace: a title may spell a mark
    return head + _json_block(first) + mid + _json_block(data) + tail


def write_page(path, strands: Strands, **kw) -> Path:
    """Write :func:`build_page` to ``path`` atomically; returns the path."""
    from pipeline.io.atomic import atomic_write

    html = build_page(strands, **kw)
    with atomic_write(path) as f:
        f.write(html.encode("utf-8"))
    return Path(path)


def write_run_viewer(result, path) -> Path:
    """``viewer.html`` of a :class:`pipeline.job.run.RunResult`: its strands, groom colour
    and guides when the run has them, and the aligned photo with its hair mask."""
    groom = getattr(result, "groom", None)
    inputs = result.inputs
    return write_page(path, result.strands, color=getattr(groom, "color", None),
                      guide=getattr(groom, "guide", None), photo=getattr(inputs, "image_fine", None),
                      mask=getattr(inputs, "mask_fine", None), title="hdhair run")
