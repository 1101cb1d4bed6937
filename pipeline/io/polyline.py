"""Polyline strands in OBJ (``v`` + ``l``/``p`` lines) and PLY (``vertex`` + ``edge``).

OBJ writer: one ``v x y z`` per point (``%.9g``: float32 values round-trip exactly), one
``l i j k ...`` line per strand of >= 2 points and ``p i`` for a 1-point strand. OBJ
reader: ``v`` (a 4th ``w`` ignored), ``l`` (``v/vt`` forms and negative relative
indices accepted) and ``p`` elements; an ``l`` whose first index equals the previous
``l``'s last index continues that strand (tools that export one segment per line);
other statements are ignored.

PLY writer: ``binary_little_endian`` (or ``ascii=True``), ``element vertex`` (float x, y,
z, in strand order) and ``element edge`` (int vertex1, vertex2) for every segment.
PLY reader: ascii and binary (both endians); strands are rebuilt from edges by chaining
consecutive edges ``(a, b), (b, c)``; vertices referenced by no edge become 1-point
strands; alternatively a list element (``curve``/``strand``/``polyline``/``line`` with a
``vertex_indices`` list) gives one strand per entry. Strands are ordered by their first
vertex, which reproduces what the writer wrote.

Zero-point strands cannot be stored in either format: the writers raise unless
``drop_empty=True``.
"""
from __future__ import annotations

import os
import re
from typing import List

import numpy as np

from kernels.strands import Strands

from .atomic import atomic_write
from .checks import check_writable, make_strands, read_bytes
from .errors import StrandFileError

# ------------------------------------------------------------------ shared


def _strands_from_chains(verts: np.ndarray, chains: List[np.ndarray], path, singles=True) -> Strands:
    """Strands from vertex index chains; unreferenced vertices become 1-point strands."""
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
        return make_strands(np.zeros((0, 3), np.float32), np.zeros(0, np.int64), path)
    idx = np.concatenate(chains)
    return make_strands(verts[idx], np.array([c.size for c in chains], np.int64), path)


def _chain_pairs(pairs: np.ndarray) -> List[np.ndarray]:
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


def _prepare(strands, path, drop_empty):
    if isinstance(strands, Strands) and drop_empty:
        strands = strands.compact()
    return check_writable(strands, path, allow_empty_strands=False)


# ------------------------------------------------------------------ OBJ


def save_obj(strands: Strands, path, drop_empty: bool = False) -> None:
    """Write an OBJ with one ``l`` (or ``p``) element per strand (atomic)."""
    strands = _prepare(strands, path, drop_empty)
    lines = ["# hdhair strands: %d strands, %d points" % (strands.num_strands, strands.num_points)]
    lines += ["v %.9g %.9g %.9g" % tuple(p) for p in strands.points.tolist()]
    for i, c in enumerate(strands.counts.tolist()):
        o = int(strands.offsets[i]) + 1
        if c == 1:
            lines.append(f"p {o}")
        else:
            lines.append("l " + " ".join(map(str, range(o, o + c))))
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


def load_obj(path) -> Strands:
    """Read polylines from an OBJ file -> Strands (see the module docstring)."""
    data = read_bytes(path)
    path = os.fspath(path)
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


def save_ply(strands: Strands, path, ascii: bool = False, drop_empty: bool = False) -> None:
    """Write a PLY with ``vertex`` (x, y, z float) and ``edge`` (vertex1, vertex2 int)
    elements, binary little-endian unless ``ascii`` (atomic)."""
    strands = _prepare(strands, path, drop_empty)
    P = strands.num_points
    m = strands.segment_mask()
    e0 = np.nonzero(m)[0].astype(np.int64)
    if P >= 2**31:
        raise StrandFileError(path, "too many points for int32 PLY edge indices")
    edges = np.stack([e0, e0 + 1], axis=1)
    fmt = "ascii" if ascii else "binary_little_endian"
    header = (f"ply\nformat {fmt} 1.0\ncomment hdhair strands: {strands.num_strands} strands\n"
              f"element vertex {P}\nproperty float x\nproperty float y\nproperty float z\n"
              f"element edge {len(edges)}\nproperty int vertex1\nproperty int vertex2\nend_header\n")
    with atomic_write(path, "wb") as f:
        f.write(header.encode("ascii"))
        if ascii:
            f.write("".join("%.9g %.9g %.9g\n" % tuple(p) for p in strands.points.tolist()).encode())
            f.write("".join("%d %d\n" % tuple(e) for e in edges.tolist()).encode())
        else:
            f.write(strands.points.astype("<f4").tobytes())
            f.write(edges.astype("<i4").tobytes())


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


def load_ply(path) -> Strands:
    """Read polylines from a PLY file -> Strands (see the module docstring)."""
    data = read_bytes(path)
    path = os.fspath(path)
    fmt, elements, pos = _ply_header(data, path)
    names = [e[0] for e in elements]
    if "vertex" not in names:
        raise StrandFileError(path, "no 'vertex' element")
    vprops = [p[0] for p in elements[names.index("vertex")][2]]
    if not all(c in vprops for c in "xyz"):
        raise StrandFileError(path, "vertex element lacks x, y, z properties")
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
    for name in _LIST_ELEMENTS:
        if name in el and isinstance(el[name], list):
            rows = el[name]
            key = next((k for k in ("vertex_indices", "vertex_index", "indices") if rows and k in rows[0]), None)
            if rows and key is None:
                raise StrandFileError(path, f"element {name!r} has no vertex_indices list")
            chains = [r[key] for r in rows if len(r[key])]
            return _strands_from_chains(verts, chains, path, singles=False)
    if "edge" in el and not isinstance(el["edge"], list):
        e = el["edge"]
        if "vertex1" in e.dtype.names if hasattr(e, "dtype") else "vertex1" in e:
            pairs = np.stack([np.asarray(e["vertex1"]), np.asarray(e["vertex2"])], axis=1)
        else:
            raise StrandFileError(path, "edge element lacks vertex1/vertex2")
        pairs = pairs.astype(np.int64)
        if pairs.size and (pairs.min() < 0 or pairs.max() >= len(verts)):
            raise StrandFileError(path, f"edge vertex index out of range (file has {len(verts)} vertices)")
        return _strands_from_chains(verts, _chain_pairs(pairs), path)
    # vertices only: a point cloud, each vertex a 1-point strand
    return _strands_from_chains(verts, [], path)
