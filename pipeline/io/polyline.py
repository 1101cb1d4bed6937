"""Polyline strands in OBJ (``v`` + ``l``/``p`` lines) and PLY (``vertex`` + ``strand`` +
``edge``).

OBJ writer: one ``v x y z`` per point (``%.9g``: float32 values round-trip exactly), one
``l a b`` line per segment (every OBJ reader keeps two-index lines; MeshLab and Blender 3.x
keep only the first segment of a longer ``l``) and ``p i`` for a 1-point strand. OBJ
reader: ``v`` (a 4th ``w`` ignored), ``l`` (``v/vt`` forms and negative relative indices
accepted) and ``p`` elements; an ``l`` whose first index equals the previous ``l``'s last
index continues that strand; other statements are ignored.

PLY writer: hairutil's layout (``vertex`` x, y, z in strand order, ``strand`` with
``nsegs``) plus an ``edge`` element (vertex1, vertex2 per segment) that mesh viewers
(Blender, MeshLab) draw; see :func:`save_ply` for the attributes. PLY has no up axis or
unit: the file is in metres, +y up. PLY reader: ascii and binary (both endians); the
strands come from, in this order, a ``strand`` element with ``nsegs`` (consecutive
vertices), a list element (``curve``/``strand``/``polyline``/``line`` with a
``vertex_indices`` list), or edges chained ``(a, b), (b, c)`` (vertices referenced by no
edge become 1-point strands), ordered by their first vertex. A file with faces (a mesh) is
refused.

Zero-point strands cannot be stored in either format: the writers raise unless
``drop_empty=True``.
"""
from __future__ import annotations

import os
import re
from typing import Dict, List, Tuple

import numpy as np

from kernels.strands import Strands

from .atomic import atomic_write
from .attrs import groom_arrays, per_strand_from_points, to_uchar
from .checks import (
    check_budget,
    check_finite_values,
    check_strand_budget,
    check_writable,
    make_strands,
    read_bytes,
    reader_errors,
)

#: memory a text reader may need per byte of text (Python lists of numbers)
TEXT_BYTES_FACTOR = 12
#: memory per row of a PLY list element read as Python objects
PLY_ROW_BYTES = 400
from .errors import StrandFileError

# ------------------------------------------------------------------ shared


def _strands_from_chains(verts: np.ndarray, chains: List[np.ndarray], path, singles=True):
    """``(Strands, vertex index per point)`` from vertex index chains; unreferenced
    vertices become 1-point strands when ``singles``; strands ordered by first vertex."""
    V = len(verts)
    used = np.zeros(V, bool)
    for c in chains:
        if c.size and (c.min() < 0 or c.max() >= V):
            raise StrandFileError(path, f"vertex index out of range (file has {V} vertices)")
        used[c] = True
    if singles:
        chains = chains + [np.array([i], np.int64) for i in np.nonzero(~used)[0]]
    chains.sort(key=lambda c: int(c[0]))
    if not chains:
        return make_strands(np.zeros((0, 3), np.float32), np.zeros(0, np.int64), path), np.zeros(0, np.int64)
    idx = np.concatenate(chains)
    return make_strands(verts[idx], np.array([c.size for c in chains], np.int64), path), idx


def chain_pairs(pairs: np.ndarray) -> List[np.ndarray]:
    """Chains from (E, 2) edges, continuing a chain while an edge starts where the
    previous one ended."""
    if len(pairs) == 0:
        return []
    a, b = pairs[:, 0], pairs[:, 1]
    brk = np.ones(len(pairs), bool)
    brk[1:] = a[1:] != b[:-1]
    starts = np.nonzero(brk)[0]
    ends = np.append(starts[1:], len(pairs))
    return [np.concatenate([[a[s]], b[s:e]]).astype(np.int64) for s, e in zip(starts, ends)]


def _prepare(strands, path, drop_empty, widths, guide, group_id, color):
    """Checked strands and groom attributes; zero-point strands dropped when asked."""
    check_writable(strands, path)
    groom = groom_arrays(strands, path, widths, guide, group_id, color)
    if drop_empty:
        groom = groom.for_strands(strands.counts > 0)
        strands = strands.compact()
    return check_writable(strands, path, allow_empty_strands=False), groom


# ------------------------------------------------------------------ OBJ


def save_obj(strands: Strands, path, *, widths=None, guide=None, group_id=None, color=None,
             drop_empty: bool = False) -> None:
    """Write an OBJ: ``v`` per point, one ``l a b`` line per segment and ``p i`` for a
    1-point strand, in point order (atomic). OBJ holds points only: the groom options are
    checked and not stored."""
    strands, _ = _prepare(strands, path, drop_empty, widths, guide, group_id, color)
    lines = ["# hdhair strands: %d strands, %d points (metres, +y up, face toward +z)"
             % (strands.num_strands, strands.num_points), "o hdhair_strands"]
    lines += ["v %.9g %.9g %.9g" % tuple(p) for p in strands.points.tolist()]
    e0 = np.nonzero(strands.segment_mask())[0]
    single = strands.offsets[:-1][strands.counts == 1]
    keys = np.concatenate([e0, single])
    texts = [f"l {a + 1} {a + 2}" for a in e0.tolist()] + [f"p {a + 1}" for a in single.tolist()]
    lines += [texts[i] for i in np.argsort(keys, kind="stable").tolist()]
    with atomic_write(path, "w", encoding="ascii", newline="\n") as f:
        f.write("\n".join(lines) + "\n")


def _obj_index(tok: str, nv: int, path, lineno: int) -> int:
    try:
        k = int(tok.split("/", 1)[0])
    except ValueError:
        raise StrandFileError(path, f"line {lineno}: bad vertex index {tok!r}") from None
    if k == 0:
        raise StrandFileError(path, f"line {lineno}: vertex index 0 (OBJ indices start at 1)")
    k = k - 1 if k > 0 else nv + k
    if not 0 <= k < nv:
        raise StrandFileError(path, f"line {lineno}: vertex index {tok} refers to no vertex "
                                    f"({nv} defined so far)")
    return k


@reader_errors("OBJ")
def load_obj(path) -> Strands:
    """Read polylines from an OBJ file -> Strands (see the module docstring)."""
    data = read_bytes(path)
    path = os.fspath(path)
    check_budget(path, TEXT_BYTES_FACTOR * len(data), f"parsing {len(data):,} bytes of OBJ text")
    if not data.strip():
        raise StrandFileError(path, "empty file")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise StrandFileError(path, "not a text OBJ file (invalid UTF-8)") from None
    verts: List[List[float]] = []
    chains: List[List[int]] = []
    prev_l = False
    for lineno, line in enumerate(text.splitlines(), 1):
        tok = line.split()
        if not tok:
            continue
        kind = tok[0]
        if kind == "v":
            if len(tok) < 4:
                raise StrandFileError(path, f"line {lineno}: vertex needs 3 coordinates")
            try:
                verts.append([float(tok[1]), float(tok[2]), float(tok[3])])
            except ValueError:
                raise StrandFileError(path, f"line {lineno}: bad vertex coordinate") from None
        elif kind in ("l", "p"):
            idx = [_obj_index(t, len(verts), path, lineno) for t in tok[1:]]
            if not idx:
                raise StrandFileError(path, f"line {lineno}: '{kind}' element without vertices")
            if kind == "p":
                chains.extend([i] for i in idx)
                prev_l = False
                continue
            if prev_l and chains[-1][-1] == idx[0] and len(idx) >= 2:
                chains[-1].extend(idx[1:])
            else:
                chains.append(idx)
            prev_l = True
            continue
        prev_l = prev_l and kind in ("#",)
    if not verts:
        raise StrandFileError(path, "no vertices ('v' lines) found")
    V = np.array(verts, np.float64)
    if not np.isfinite(V).all():
        i = int(np.argmax(~np.isfinite(V).all(axis=1)))
        raise StrandFileError(path, f"non-finite coordinate at vertex {i + 1}")
    if not chains:
        raise StrandFileError(path, "no polylines ('l' or 'p' elements) found")
    chains_np = [np.array(c, np.int64) for c in chains]
    order = sorted(range(len(chains_np)), key=lambda i: int(chains_np[i][0]))
    chains_np = [chains_np[i] for i in order]
    idx = np.concatenate(chains_np)
    return make_strands(V[idx].astype(np.float32), np.array([c.size for c in chains_np]), path)


# ------------------------------------------------------------------ PLY

_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
              "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}
_LIST_ELEMENTS = ("curve", "curves", "strand", "strands", "polyline", "line", "lines", "hair")


def save_ply(strands: Strands, path, *, widths=None, guide=None, group_id=None, color=None,
             ascii: bool = False, drop_empty: bool = False) -> None:
    """Write a PLY (binary little-endian unless ``ascii``; atomic) laid out as hairutil
    reads it, plus edges for mesh viewers: ``vertex`` (float x, y, z; uchar red, green,
    blue when ``color`` is given; float thickness = ``widths`` in metres when given),
    ``strand`` (ushort nsegs = points - 1, or uint when a strand has more than 65,535
    segments; uchar guide and int group_id when given) and ``edge`` (int vertex1,
    vertex2 for every segment)."""
    strands, groom = _prepare(strands, path, drop_empty, widths, guide, group_id, color)
    P, S = strands.num_points, strands.num_strands
    if P >= 2**31:
        raise StrandFileError(path, "too many points for int32 PLY edge indices")
    e0 = np.nonzero(strands.segment_mask())[0].astype(np.int64)
    nsegs = strands.counts - 1
    seg_t = "u2" if not S or int(nsegs.max()) <= 65535 else "u4"
    vfields = [("x", "f4"), ("y", "f4"), ("z", "f4")]
    if groom.color is not None:
        vfields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    if groom.widths is not None:
        vfields += [("thickness", "f4")]
    sfields = [("nsegs", seg_t)]
    if groom.guide is not None:
        sfields += [("guide", "u1")]
    if groom.group_id is not None:
        sfields += [("group_id", "i4")]
    vert = np.zeros(P, [(n, "<" + t) for n, t in vfields])
    for j, c in enumerate("xyz"):
        vert[c] = strands.points[:, j]
    if groom.color is not None:
        rgb = np.repeat(to_uchar(groom.color), strands.counts, axis=0)
        for j, c in enumerate(("red", "green", "blue")):
            vert[c] = rgb[:, j]
    if groom.widths is not None:
        vert["thickness"] = groom.widths
    strand = np.zeros(S, [(n, "<" + t) for n, t in sfields])
    strand["nsegs"] = nsegs
    if groom.guide is not None:
        strand["guide"] = groom.guide
    if groom.group_id is not None:
        strand["group_id"] = groom.group_id
    edges = np.zeros(len(e0), [("vertex1", "<i4"), ("vertex2", "<i4")])
    edges["vertex1"], edges["vertex2"] = e0, e0 + 1
    tname = {"f4": "float", "u1": "uchar", "u2": "ushort", "u4": "uint", "i4": "int"}
    fmt = "ascii" if ascii else "binary_little_endian"
    head = [f"ply", f"format {fmt} 1.0", f"comment hdhair strands: {S} strands (metres, +y up, "
            "face toward +z)", f"element vertex {P}"]
    head += [f"property {tname[t]} {n}" for n, t in vfields]
    head += [f"element strand {S}"] + [f"property {tname[t]} {n}" for n, t in sfields]
    head += [f"element edge {len(e0)}", "property int vertex1", "property int vertex2", "end_header"]
    with atomic_write(path, "wb") as f:
        f.write(("\n".join(head) + "\n").encode("ascii"))
        for arr in (vert, strand, edges):
            if ascii:
                f.write(_ascii_rows(arr).encode("ascii"))
            else:
                f.write(arr.tobytes())


def _ascii_rows(arr: np.ndarray) -> str:
    """One text line per record; floats as %.9g (float32 round-trips exactly)."""
    if not len(arr):
        return ""
    cols = []
    for name in arr.dtype.names:
        col = arr[name]
        cols.append(["%.9g" % v for v in col.tolist()] if col.dtype.kind == "f" else list(map(str, col.tolist())))
    return "".join(" ".join(r) + "\n" for r in zip(*cols))


def _ply_header(data: bytes, path):
    if not data:
        raise StrandFileError(path, "empty file")
    if not data.startswith(b"ply"):
        raise StrandFileError(path, f"wrong magic {data[:3]!r} (expected b'ply')")
    m = re.search(rb"end_header\r?\n", data[:65536])
    if m is None:
        raise StrandFileError(path, "no 'end_header' line in the first 64 KiB")
    lines = data[:m.start()].decode("ascii", "replace").splitlines()
    fmt, elements = None, []
    for raw in lines[1:]:
        t = raw.split()
        if not t or t[0] in ("comment", "obj_info"):
            continue
        if t[0] == "format" and len(t) >= 2:
            fmt = t[1]
        elif t[0] == "element" and len(t) == 3:
            try:
                n = int(t[2])
            except ValueError:
                raise StrandFileError(path, f"bad element count {t[2]!r}") from None
            if n < 0:
                raise StrandFileError(path, f"negative count {n} for element {t[1]!r}")
            elements.append([t[1], n, []])
        elif t[0] == "property" and elements:
            if len(t) == 5 and t[1] == "list" and t[2] in _PLY_TYPES and t[3] in _PLY_TYPES:
                elements[-1][2].append((t[4], _PLY_TYPES[t[2]], _PLY_TYPES[t[3]]))
            elif len(t) == 3 and t[1] in _PLY_TYPES:
                elements[-1][2].append((t[2], _PLY_TYPES[t[1]], None))
            else:
                raise StrandFileError(path, f"unsupported property line {raw.strip()!r}")
        else:
            raise StrandFileError(path, f"unexpected header line {raw.strip()!r}")
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise StrandFileError(path, f"unsupported PLY format {fmt!r}")
    return fmt, elements, m.end()


def _read_ply_binary(data, pos, elements, end, path):
    out = {}
    for name, n, props in elements:
        if all(p[2] is None for p in props):
            dt = np.dtype([(p[0], end + p[1]) for p in props])
            if n * dt.itemsize > len(data) - pos:
                raise StrandFileError(path, f"truncated: element {name!r} needs {n * dt.itemsize} bytes, "
                                            f"{len(data) - pos} remain")
            out[name] = np.frombuffer(data, dt, n, pos)
            pos += n * dt.itemsize
            continue
        min_size = sum(np.dtype(p[1]).itemsize for p in props)
        if n * min_size > len(data) - pos:
            raise StrandFileError(path, f"truncated: element {name!r} has {n} entries, the file is too short")
        rows = []
        for _ in range(n):
            row = {}
            for pname, t1, t2 in props:
                dt1 = np.dtype(end + t1)
                if pos + dt1.itemsize > len(data):
                    raise StrandFileError(path, f"truncated inside element {name!r}")
                v = np.frombuffer(data, dt1, 1, pos)[0]
                pos += dt1.itemsize
                if t2 is None:
                    row[pname] = v
                    continue
                k = int(v)
                dt2 = np.dtype(end + t2)
                if k < 0 or k * dt2.itemsize > len(data) - pos:
                    raise StrandFileError(path, f"bad list length {k} in element {name!r}")
                row[pname] = np.frombuffer(data, dt2, k, pos).astype(np.int64)
                pos += k * dt2.itemsize
            rows.append(row)
        out[name] = rows
    return out


def _read_ply_ascii(data, pos, elements, path):
    try:
        tokens = data[pos:].decode("ascii").split()
    except UnicodeDecodeError:
        raise StrandFileError(path, "non-ASCII bytes in the body of an ascii PLY") from None
    out, t = {}, 0
    for name, n, props in elements:
        if all(p[2] is None for p in props):
            k = n * len(props)
            if k > len(tokens) - t:
                raise StrandFileError(path, f"truncated: element {name!r} needs {k} values, "
                                            f"{len(tokens) - t} remain")
            try:
                vals = np.array(tokens[t:t + k], dtype=np.float64).reshape(n, len(props))
            except ValueError:
                raise StrandFileError(path, f"bad number in element {name!r}") from None
            t += k
            out[name] = {p[0]: vals[:, j] for j, p in enumerate(props)}
            continue
        if n > len(tokens) - t:
            raise StrandFileError(path, f"truncated: element {name!r} has {n} entries")
        rows = []
        try:
            for _ in range(n):
                row = {}
                for pname, _t1, t2 in props:
                    if t >= len(tokens):
                        raise StrandFileError(path, f"truncated inside element {name!r}")
                    if t2 is None:
                        row[pname] = float(tokens[t])
                        t += 1
                        continue
                    k = int(tokens[t])
                    if k < 0 or k > len(tokens) - t - 1:
                        raise StrandFileError(path, f"bad list length {k} in element {name!r}")
                    row[pname] = np.array([int(x) for x in tokens[t + 1:t + 1 + k]], np.int64)
                    t += 1 + k
                rows.append(row)
        except ValueError:
            raise StrandFileError(path, f"bad number in element {name!r}") from None
        out[name] = rows
    return out


@reader_errors("PLY")
def load_ply_file(path) -> Tuple[Strands, Dict]:
    """Read polylines from a PLY file -> ``(Strands, attrs)`` (see the module docstring);
    attrs: ``widths`` (P,) from a vertex ``thickness``, ``color`` (S, 3) from vertex
    red/green/blue when each strand has one colour, ``guide`` / ``group_id`` (S,) from the
    strand element, where the file holds them."""
    data = read_bytes(path)
    path = os.fspath(path)
    fmt, elements, pos = _ply_header(data, path)
    counts = {e[0]: e[1] for e in elements}
    if counts.get("face", 0) > 0:
        raise StrandFileError(path, f"a surface mesh ({counts['face']} faces), not hair strands: "
                                    "PLY strands are vertices with a 'strand' (nsegs) or 'edge' element")
    names = [e[0] for e in elements]
    if "vertex" not in names:
        raise StrandFileError(path, "no 'vertex' element")
    vprops = [p[0] for p in elements[names.index("vertex")][2]]
    if not all(c in vprops for c in "xyz"):
        raise StrandFileError(path, "vertex element lacks x, y, z properties")
    for name, n, props in elements:
        pnames = [p[0] for p in props]
        if len(set(pnames)) != len(pnames):
            raise StrandFileError(path, f"element {name!r} repeats a property name")
        if not props and n:
            raise StrandFileError(path, f"element {name!r} has {n} entries but no properties")
    if len(set(names)) != len(names):
        raise StrandFileError(path, "an element name appears twice in the header")
    # what parsing allocates; every entry takes at least one byte of the file, so counts
    # larger than the file are bounded by its size here and refused as truncated later
    nbytes = sum(PLY_ROW_BYTES * min(n, len(data)) for _, n, props in elements if any(p[2] for p in props))
    nbytes += (TEXT_BYTES_FACTOR * len(data) if fmt == "ascii" else 0)
    V = min(counts.get("vertex", 0), len(data))
    check_strand_budget(path, V, V, nbytes)
    if fmt == "ascii":
        el = _read_ply_ascii(data, pos, elements, path)
    else:
        el = _read_ply_binary(data, pos, elements, "<" if fmt.endswith("little_endian") else ">", path)
    v = el["vertex"]
    if isinstance(v, list):
        raise StrandFileError(path, "list properties in the vertex element are not supported")
    verts = np.stack([np.asarray(v[c], np.float64) for c in "xyz"], axis=1)
    bad = ~np.isfinite(verts).all(axis=1)
    if bad.any():
        raise StrandFileError(path, f"non-finite coordinate at vertex {int(np.argmax(bad))}")
    verts = verts.astype(np.float32)
    strand_el = el.get("strand")
    order = None  # vertex index of each strand point, when the strands reorder the vertices
    if strand_el is not None and not isinstance(strand_el, list) and "nsegs" in _fields(strand_el):
        nsegs = np.asarray(strand_el["nsegs"], np.float64)
        if nsegs.size and (nsegs.min() < 0 or not np.all(nsegs == np.round(nsegs))):
            raise StrandFileError(path, "strand nsegs must be whole numbers >= 0")
        n = nsegs.astype(np.int64) + 1
        if int(n.sum()) != len(verts):
            raise StrandFileError(path, f"strand nsegs add up to {int(n.sum())} points but the file "
                                        f"has {len(verts)} vertices")
        strands = make_strands(verts, n, path)
    else:
        strands, order = _ply_chains(el, verts, path)
    attrs = {}
    vp = order if order is not None else slice(None)
    if all(c in vprops for c in ("red", "green", "blue")):
        rgb = np.stack([np.asarray(v[c], np.float64) for c in ("red", "green", "blue")], axis=1)[vp]
        scale = 255.0 if dict((p[0], p[1]) for p in elements[names.index("vertex")][2])["red"] == "u1" else 1.0
        check_finite_values(rgb, "vertex colour (red, green, blue)", path)
        col = per_strand_from_points(rgb, strands)
        if col is not None:
            attrs["color"] = np.clip(col / scale, 0, 1).astype(np.float32)
    if "thickness" in vprops:
        with np.errstate(over="ignore", invalid="ignore"):
            w = np.asarray(v["thickness"], np.float64)[vp].astype(np.float32)
        check_finite_values(w, "vertex thickness", path)
        attrs["widths"] = np.ascontiguousarray(w)
    if strand_el is not None and not isinstance(strand_el, list) and order is None:
        if "guide" in _fields(strand_el):
            attrs["guide"] = np.asarray(strand_el["guide"]) != 0
        if "group_id" in _fields(strand_el):
            attrs["group_id"] = np.asarray(strand_el["group_id"]).astype(np.int32)
    return strands, attrs


def _fields(element) -> tuple:
    return element.dtype.names if hasattr(element, "dtype") else tuple(element)


def _ply_chains(el, verts, path):
    """Strands from a list element (vertex_indices) or from chained edges; returns the
    strands and the vertex index of each of their points."""
    V = len(verts)
    for name in _LIST_ELEMENTS:
        if name in el and isinstance(el[name], list):
            rows = el[name]
            key = next((k for k in ("vertex_indices", "vertex_index", "indices") if rows and k in rows[0]), None)
            if rows and key is None:
                raise StrandFileError(path, f"element {name!r} has no vertex_indices list")
            chains = [r[key] for r in rows if len(r[key])]
            return _strands_from_chains(verts, chains, path, singles=False)
    chains = []
    if "edge" in el and not isinstance(el["edge"], list):
        e = el["edge"]
        if not {"vertex1", "vertex2"} <= set(_fields(e)):
            raise StrandFileError(path, "edge element lacks vertex1/vertex2")
        pairs = np.stack([np.asarray(e["vertex1"]), np.asarray(e["vertex2"])], axis=1).astype(np.int64)
        if pairs.size and (pairs.min() < 0 or pairs.max() >= V):
            raise StrandFileError(path, f"edge vertex index out of range (file has {V} vertices)")
        chains = chain_pairs(pairs)
    # vertices that no edge uses: 1-point strands (a bare point cloud gives only these)
    return _strands_from_chains(verts, chains, path)


def load_ply(path) -> Strands:
    """Read polylines from a PLY file -> Strands (attributes dropped)."""
    return load_ply_file(path)[0]
