"""Binary glTF 2.0 (``.glb``) strands: LINES primitives with per-vertex colour.

glTF is defined in metres with +y up, the same frame as the strands, so points are
written as they are and any glTF viewer (web pages, Blender, Unreal) shows the hair at
its true size.

Writer: one mesh ``hdhair_strands`` on one node; one shared ``POSITION`` (float VEC3,
with min/max) and ``COLOR_0`` (float VEC3, linear RGB as glTF requires: the strand's
sRGB ``color`` decoded, or :data:`~pipeline.io.attrs.DEFAULT_COLOR`) accessor; one
LINES primitive (mode 1) per strand set, a set being the strands sharing a
(``group_id``, ``guide``) pair, with uint32 indices (two per segment) and
``extras = {"group_id": g, "guide": bool}`` (the keys that were given). Widths are not stored (glTF lines have no
width). 1-point strands keep their vertex, which no line uses.

Reader (this layout and other files' LINES / LINE_STRIP primitives): points in metres;
strands are chained from each primitive's segments (a vertex no line uses is a 1-point
strand); ``guide``/``group_id`` from the primitives' extras and ``color`` from COLOR_0
where the file has them. Files with node transforms, sparse accessors, external
buffers or a mode other than lines are refused with a StrandFileError.
"""
from __future__ import annotations

import json
import os
import struct
from typing import Dict, List, Tuple

import numpy as np

from kernels.strands import Strands

from .atomic import atomic_write
from .attrs import DEFAULT_COLOR, groom_arrays, per_strand_from_points
from .checks import check_writable, make_strands, read_bytes, reader_errors
from .errors import StrandFileError
from .polyline import chain_pairs

MAGIC = 0x46546C67  # "glTF"
JSON_CHUNK, BIN_CHUNK = 0x4E4F534A, 0x004E4942
FLOAT, UINT, USHORT, UBYTE = 5126, 5125, 5123, 5121
LINES, LINE_LOOP, LINE_STRIP = 1, 2, 3
_COMPONENT = {5120: "i1", 5121: "u1", 5122: "i2", 5123: "u2", 5125: "u4", 5126: "f4"}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    """sRGB in [0, 1] -> linear RGB (IEC 61966-2-1)."""
    c = np.asarray(c, np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(c: np.ndarray) -> np.ndarray:
    """Linear RGB in [0, 1] -> sRGB (inverse of :func:`srgb_to_linear`)."""
    c = np.clip(np.asarray(c, np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, c * 12.92, 1.055 * c ** (1 / 2.4) - 0.055)


def encode_glb(strands: Strands, path="<bytes>", *, widths=None, guide=None, group_id=None,
               color=None) -> bytes:
    """The ``.glb`` bytes of ``strands`` (see the module docstring)."""
    check_writable(strands, path)
    groom = groom_arrays(strands, path, widths, guide, group_id, color)
    S, P = strands.num_strands, strands.num_points
    if P >= 2**32:
        raise StrandFileError(path, "too many points for uint32 glTF indices")
    srgb = groom.color if groom.color is not None else np.broadcast_to(np.asarray(DEFAULT_COLOR, np.float32), (S, 3))
    vcol = np.repeat(srgb_to_linear(srgb).astype("<f4"), strands.counts, axis=0)
    gid = groom.group_id if groom.group_id is not None else np.zeros(S, np.int32)
    gd = groom.guide if groom.guide is not None else np.zeros(S, bool)
    seg_start = np.nonzero(strands.segment_mask())[0]
    seg_strand = strands.strand_ids()[seg_start] if P else np.zeros(0, np.int64)
    blobs: List[bytes] = []
    views, accessors = [], []

    def add(arr: np.ndarray, target: int, ctype: int, atype: str, minmax=False) -> int:
        offset = sum(len(b) for b in blobs)
        raw = arr.tobytes()
        blobs.append(raw + b"\0" * (-len(raw) % 4))
        views.append({"buffer": 0, "byteOffset": offset, "byteLength": len(raw), "target": target})
        acc = {"bufferView": len(views) - 1, "componentType": ctype, "count": int(len(arr)), "type": atype}
        if minmax and len(arr):
            acc["min"] = arr.min(axis=0).astype(float).tolist()
            acc["max"] = arr.max(axis=0).astype(float).tolist()
        accessors.append(acc)
        return len(accessors) - 1

    pos = add(np.ascontiguousarray(strands.points, "<f4"), 34962, FLOAT, "VEC3", minmax=True)
    col = add(np.ascontiguousarray(vcol), 34962, FLOAT, "VEC3")
    prims = []
    keys = sorted({(int(g), bool(b)) for g, b in zip(gid.tolist(), gd.tolist())}) if S else []
    for g, b in keys:
        sel = seg_start[(gid[seg_strand] == g) & (gd[seg_strand] == b)]
        if not sel.size:
            continue
        idx = np.stack([sel, sel + 1], axis=1).astype("<u4").reshape(-1)
        ind = add(idx, 34963, UINT, "SCALAR")
        extras = {k: v for k, v, given in (("group_id", g, groom.group_id is not None),
                                           ("guide", b, groom.guide is not None)) if given}
        prim = {"mode": LINES, "attributes": {"POSITION": pos, "COLOR_0": col}, "indices": ind, "material": 0}
        prims.append(dict(prim, extras=extras) if extras else prim)
    if not prims:  # no segment at all: the points alone, as a POINTS primitive
        prims.append({"mode": 0, "attributes": {"POSITION": pos, "COLOR_0": col}, "material": 0})
    binary = b"".join(blobs)
    doc = {
        "asset": {"version": "2.0", "generator": "hdhair"},
        "scene": 0, "scenes": [{"nodes": [0]}],
        "nodes": [{"name": "hdhair_strands", "mesh": 0}],
        "meshes": [{"name": "hdhair_strands", "primitives": prims,
                    "extras": {"strands": S, "points": P, "units": "m"}}],
        "materials": [{"name": "hair", "pbrMetallicRoughness": {
            "baseColorFactor": [1.0, 1.0, 1.0, 1.0], "metallicFactor": 0.0, "roughnessFactor": 0.5}}],
        "accessors": accessors, "bufferViews": views, "buffers": [{"byteLength": len(binary)}],
    }
    js = json.dumps(doc, separators=(",", ":")).encode("utf-8")
    js += b" " * (-len(js) % 4)
    total = 12 + 8 + len(js) + 8 + len(binary)
    return b"".join([struct.pack("<III", MAGIC, 2, total), struct.pack("<II", len(js), JSON_CHUNK), js,
                     struct.pack("<II", len(binary), BIN_CHUNK), binary])


def save_glb(strands: Strands, path, *, widths=None, guide=None, group_id=None, color=None) -> None:
    """Write a ``.glb`` file (atomic); ``widths`` is checked and not stored."""
    payload = encode_glb(strands, path, widths=widths, guide=guide, group_id=group_id, color=color)
    with atomic_write(path, "wb") as f:
        f.write(payload)


def _chunks(data: bytes, path) -> Tuple[Dict, bytes]:
    if len(data) < 12:
        raise StrandFileError(path, f"truncated: {len(data)} bytes, shorter than the 12-byte GLB header")
    magic, version, total = struct.unpack_from("<III", data, 0)
    if magic != MAGIC:
        raise StrandFileError(path, f"wrong magic {data[:4]!r} (expected b'glTF')")
    if version != 2:
        raise StrandFileError(path, f"glTF version {version}, only 2 is supported")
    if total != len(data):
        raise StrandFileError(path, f"header says {total} bytes, file has {len(data)}")
    pos, doc, binary = 12, None, b""
    while pos < total:
        if pos + 8 > total:
            raise StrandFileError(path, "truncated chunk header")
        n, kind = struct.unpack_from("<II", data, pos)
        if n > total - pos - 8:
            raise StrandFileError(path, f"chunk of {n} bytes runs past the end of the file")
        body = data[pos + 8:pos + 8 + n]
        if kind == JSON_CHUNK and doc is None:
            try:
                doc = json.loads(body.decode("utf-8"))
            except (UnicodeDecodeError, ValueError) as exc:
                raise StrandFileError(path, f"JSON chunk is not valid JSON: {exc}") from None
        elif kind == BIN_CHUNK and not binary:
            binary = body
        pos += 8 + n + (-n % 4 if pos + 8 + n < total else 0)
    if not isinstance(doc, dict):
        raise StrandFileError(path, "no JSON chunk")
    return doc, binary


def _accessor(doc, binary, i, path) -> np.ndarray:
    try:
        acc = doc["accessors"][i]
        if "sparse" in acc:
            raise StrandFileError(path, f"accessor {i}: sparse accessors are not supported")
        view = doc["bufferViews"][acc["bufferView"]]
        if doc["buffers"][view.get("buffer", 0)].get("uri") is not None:
            raise StrandFileError(path, "external buffers (uri) are not supported in .glb")
        dt = np.dtype("<" + _COMPONENT[acc["componentType"]])
        width = _WIDTH[acc["type"]]
        count = int(acc["count"])
        start = int(view.get("byteOffset", 0)) + int(acc.get("byteOffset", 0))
        stride = int(view.get("byteStride", 0)) or dt.itemsize * width
    except StrandFileError:
        raise
    except (KeyError, IndexError, TypeError, ValueError) as exc:
        raise StrandFileError(path, f"accessor {i} is malformed ({exc!r})") from None
    end = int(view.get("byteOffset", 0)) + int(view["byteLength"])
    if count < 0 or start < 0 or end > len(binary) or (count and start + stride * (count - 1) + dt.itemsize * width > end):
        raise StrandFileError(path, f"accessor {i} ({count} x {acc['type']}) runs past its buffer view")
    if count == 0:
        return np.zeros((0, width) if width > 1 else 0, dt)
    if stride < dt.itemsize * width or stride % dt.itemsize:
        raise StrandFileError(path, f"accessor {i}: byteStride {stride} is smaller than an element or "
                                    "not a multiple of the component size")
    if stride % dt.itemsize:
        raise StrandFileError(path, f"accessor {i}: byteStride {stride} is not a multiple of the component size")
    flat = np.frombuffer(binary, dt, offset=start, count=(stride * (count - 1)) // dt.itemsize + width)
    out = np.array(np.lib.stride_tricks.as_strided(flat, shape=(count, width), strides=(stride, dt.itemsize)))
    if acc.get("normalized") and dt.kind in "iu":
        out = out.astype(np.float64) / np.iinfo(dt).max
    return out if width > 1 else out.reshape(-1)


@reader_errors("glTF .glb")
def load_glb_file(path) -> Tuple[Strands, Dict]:
    """Read a ``.glb`` -> ``(Strands, attrs)`` (see the module docstring). Primitives
    that share a POSITION accessor share its vertices: their chains are merged and ordered
    by first vertex, and vertices no line uses become 1-point strands (which is how the
    writer's strands come back in order)."""
    data = read_bytes(path)
    path = os.fspath(path)
    doc, binary = _chunks(data, path)
    for n in doc.get("nodes", []):
        if any(k in n for k in ("matrix", "translation", "rotation", "scale")):
            raise StrandFileError(path, f"node {n.get('name', '?')!r} has a transform; only untransformed "
                                        "line meshes are read")
    groups: Dict[int, list] = {}  # POSITION accessor -> [(chains, extras, COLOR_0 accessor)]
    for mesh in doc.get("meshes", []):
        for prim in mesh.get("primitives", []):
            mode = prim.get("mode", 4)
            if mode not in (0, LINES, LINE_STRIP):
                raise StrandFileError(path, f"primitive mode {mode} is not lines (a surface mesh, not strands)")
            attrs = prim.get("attributes", {})
            if "POSITION" not in attrs:
                raise StrandFileError(path, "primitive without POSITION")
            n = len(_accessor(doc, binary, attrs["POSITION"], path))
            if mode == 0:
                idx = np.zeros(0, np.int64)
            elif "indices" in prim:
                idx = _accessor(doc, binary, prim["indices"], path).astype(np.int64)
            else:
                idx = np.arange(n)
            if idx.size and (idx.min() < 0 or idx.max() >= n):
                raise StrandFileError(path, f"index out of range ({n} vertices)")
            if mode == LINES:
                if idx.size % 2:
                    raise StrandFileError(path, "LINES primitive with an odd index count")
                pairs = idx.reshape(-1, 2)
            else:
                pairs = np.stack([idx[:-1], idx[1:]], axis=1) if idx.size > 1 else np.zeros((0, 2), np.int64)
            ex = prim.get("extras")
            ex = ex if isinstance(ex, dict) else {}
            owner = (bool(ex["guide"]) if "guide" in ex else None,
                     int(ex["group_id"]) if "group_id" in ex else None)
            groups.setdefault(attrs["POSITION"], []).append((chain_pairs(pairs), owner, attrs.get("COLOR_0")))
    if not groups:
        raise StrandFileError(path, "no line primitives found")
    pts_all, counts_all, col_all, owners = [], [], [], []
    have_col = True
    for pos_acc, items in groups.items():
        pts = _accessor(doc, binary, pos_acc, path).astype(np.float64).reshape(-1, 3)
        chains = [(c, owner) for cs, owner, _ in items for c in cs]
        used = np.zeros(len(pts), bool)
        for c, _ in chains:
            used[c] = True
        chains += [(np.array([i]), (None, None)) for i in np.nonzero(~used)[0]]
        chains.sort(key=lambda t: int(t[0][0]))
        if not chains:
            continue
        order = np.concatenate([c for c, _ in chains])
        pts_all.append(pts[order])
        counts_all.append(np.array([c.size for c, _ in chains], np.int64))
        owners += [o for _, o in chains]
        cacc = {c for _, _, c in items}
        if len(cacc) == 1 and None not in cacc:
            col_all.append(_accessor(doc, binary, cacc.pop(), path).astype(np.float64)[:, :3][order])
        else:
            have_col = False
    strands = make_strands(np.concatenate(pts_all).astype(np.float32), np.concatenate(counts_all), path)
    out = {}
    if have_col and col_all:
        col = per_strand_from_points(np.concatenate(col_all), strands)
        if col is not None:
            out["color"] = linear_to_srgb(col).astype(np.float32)
    for j, (key, dtype) in enumerate((("guide", bool), ("group_id", np.int32))):
        if owners and all(o[j] is not None for o in owners):
            out[key] = np.array([o[j] for o in owners], dtype)
    return strands, out


def load_glb(path) -> Strands:
    return load_glb_file(path)[0]

