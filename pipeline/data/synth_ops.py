"""Vectorised numpy helpers of the procedural hair generator (:mod:`pipeline.data.synth`).

Everything here works on whole strand batches at once: padded curves ``(S, M, 3)``
(world metres, root first), per-strand scalars ``(S,)``. Nothing here knows about
hairstyles; :mod:`pipeline.data.synth` composes these operations.
"""
from __future__ import annotations

import functools
from typing import Tuple

import numpy as np


def farthest_point_sampling(x: np.ndarray, n: int, start: int = 0) -> np.ndarray:
    """Indices (n,) of ``n`` points of ``x`` (M, 3) chosen greedily farthest from the
    already chosen set, starting at index ``start``; evenly spread subsets."""
    m = len(x)
    if not 1 <= n <= m:
        raise ValueError(f"farthest_point_sampling: n must be in [1, {m}], got {n}")
    # one contiguous array per coordinate: ~20x faster than summing over the (M, 3) rows,
    # same float64 arithmetic in the same order, so the same choice of points
    cols = [np.ascontiguousarray(c) for c in np.asarray(x, np.float64).T]
    idx = np.empty(n, np.int64)
    idx[0] = start
    dist = np.empty(m)
    tmp = np.empty(m)
    sq = np.empty(m)

    def dist_to(j, out):
        np.subtract(cols[0], cols[0][j], out=out)
        np.multiply(out, out, out=out)
        for c in cols[1:]:
            np.subtract(c, c[j], out=sq)
            np.multiply(sq, sq, out=sq)
            out += sq
        return out

    dist_to(start, dist)
    for i in range(1, n):
        j = int(np.argmax(dist))
        idx[i] = j
        np.minimum(dist, dist_to(j, tmp), out=dist)
    return idx


def nearest_weighted(query: np.ndarray, ref: np.ndarray, k: int,
                     query_labels: np.ndarray, ref_labels: np.ndarray,
                     label_penalty: float = 1.0, power: float = 2.0) -> Tuple[np.ndarray, np.ndarray]:
    """``k`` nearest ``ref`` points of every ``query`` point with inverse-distance weights.

    Pairs with different labels get ``label_penalty`` (m) added to their distance, so a
    strand only borrows shape from guides of its own region (parting side, bangs)
    unless none is near. Returns ``(index (Q, k) int64, weights (Q, k) float32)``
    (weights sum to 1, ``w ~ 1 / (d + 1 mm)^power``)."""
    k = min(int(k), len(ref))
    # exact pairwise distances, coordinate by coordinate (no BLAS: see Strands.transformed)
    d2 = np.zeros((len(query), len(ref)))
    for c in range(3):
        d2 += (query[:, c:c + 1] - ref[None, :, c]) ** 2
    d = np.sqrt(d2)
    d = d + label_penalty * (query_labels[:, None] != ref_labels[None, :])
    idx = np.argpartition(d, k - 1, axis=1)[:, :k] if k < d.shape[1] else np.tile(np.arange(k), (len(d), 1))
    dk = np.take_along_axis(d, idx, axis=1)
    w = 1.0 / (dk + 1e-3) ** power
    w /= w.sum(axis=1, keepdims=True)
    return idx.astype(np.int64), w.astype(np.float32)


def arc_lengths(curves: np.ndarray) -> np.ndarray:
    """Cumulative arc length (S, M) of padded curves (S, M, 3), 0 at the root."""
    seg = np.linalg.norm(np.diff(curves, axis=1), axis=2)
    return np.concatenate([np.zeros((len(curves), 1), seg.dtype), np.cumsum(seg, axis=1)], axis=1)


def resample_curves(curves: np.ndarray, keep: np.ndarray, n: int) -> np.ndarray:
    """Cut every curve (S, M, 3) at arc length ``keep`` (S,) and resample the kept part
    at ``n`` points of equal arc-length spacing (linear interpolation along the
    polyline) -> (S, n, 3) float32 (:func:`kernels.curves.resample_curves`, CPU)."""
    from kernels.curves import resample_curves as _resample

    return _resample(np.ascontiguousarray(curves, np.float32), np.asarray(keep, np.float64), n).numpy()


def first_crossing_arc(curves: np.ndarray, arc: np.ndarray, bad: np.ndarray) -> np.ndarray:
    """Arc length (S,) of the last good point before the first ``bad`` (S, M) point of
    every curve (the root counts as good); the full length where no point is bad."""
    bad = bad.copy()
    bad[:, 0] = False
    any_bad = bad.any(axis=1)
    first = np.argmax(bad, axis=1)
    out = arc[:, -1].copy()
    rows = np.nonzero(any_bad)[0]
    out[rows] = arc[rows, first[rows] - 1]
    return out


def outside_box(curves: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(S, M) bool: points outside the axis-aligned box [lo, hi]."""
    return np.any((curves < lo) | (curves > hi), axis=2)


def transport_frames(curves: np.ndarray, ref: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Parallel-transport frames along padded curves (S, M, 3).

    ``ref`` (S, 3) seeds the first normal (projected off the first tangent). Returns unit
    ``(T, N, B)`` each (S, M, 3) float32: tangent, normal, binormal, twist-free
    (:func:`kernels.curves.transport_frames`, CPU)."""
    from kernels.curves import transport_frames as _frames

    T, N, B = _frames(np.ascontiguousarray(curves, np.float32), np.ascontiguousarray(ref, np.float32))
    return T.numpy(), N.numpy(), B.numpy()


def smoothstep(x: np.ndarray) -> np.ndarray:
    """Cubic ramp 0 -> 1 on [0, 1], clamped outside."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


class SdfGrid:
    """The bust SDF sampled once on a regular grid, with trilinear lookups of the
    distance and its gradient: a fast collider for millions of strand points.

    ``sdf_fn`` maps (N, 3) float points to (N,) signed distances (negative inside).
    Outside the sampled box (the bust's bounds plus ``margin``) the distance reads as
    ``margin`` (far) with zero gradient, so keep ``margin`` above every offset used."""

    def __init__(self, sdf_fn, lo, hi, spacing: float = 0.005, margin: float = 0.03):
        lo = np.asarray(lo, np.float64) - margin
        hi = np.asarray(hi, np.float64) + margin
        n = np.ceil((hi - lo) / spacing).astype(int) + 1
        if np.prod(n) > 20_000_000:
            raise ValueError(f"SdfGrid: {tuple(n)} samples is too many; raise the spacing")
        self.lo, self.h, self.n, self.margin = lo, float(spacing), n, float(margin)
        axes = [lo[i] + spacing * np.arange(n[i]) for i in range(3)]
        X, Y, Z = np.meshgrid(*axes, indexing="ij")
        pts = np.stack([X, Y, Z], axis=-1).reshape(-1, 3).astype(np.float32)
        vol = np.concatenate([np.asarray(sdf_fn(pts[i:i + 500_000]), np.float32)
                              for i in range(0, len(pts), 500_000)]).reshape(tuple(n))
        g = np.stack(np.gradient(vol, spacing), axis=-1)
        self.table = np.concatenate([vol[..., None], g], axis=-1).astype(np.float32)  # (nx,ny,nz,4)
        self._torch_table = None  # kernels.sdf_grid.SdfGridTable, made on first use

    def _table(self):
        from kernels.sdf_grid import SdfGridTable

        if self._torch_table is None:
            self._torch_table = SdfGridTable(self.table, self.lo, self.h, self.margin, "cpu")
        return self._torch_table

    def query(self, p: np.ndarray, cutoff: float = np.inf) -> Tuple[np.ndarray, np.ndarray]:
        """-> ``(distance (N,), gradient (N, 3))`` by trilinear interpolation
        (:class:`kernels.sdf_grid.SdfGridTable`, CPU).

        With a finite ``cutoff`` (m) only points that may lie closer than ``cutoff`` are
        interpolated (a nearest-sample Lipschitz test); the others get the nearest
        sample's distance (> ``cutoff``) and a zero gradient."""
        p = np.ascontiguousarray(p, np.float32).reshape(-1, 3)
        d, g = self._table().query(p, cutoff=cutoff)
        return d.numpy(), g.numpy()

    def push(self, p: np.ndarray, offset, iters: int = 6) -> np.ndarray:
        """Points (N, 3) closer than ``offset`` (scalar or (N,), metres) to the bust moved
        out along the gradient to distance ``offset``; others unchanged (new float32
        array; :class:`kernels.sdf_grid.SdfGridTable`, CPU)."""
        p = np.ascontiguousarray(p, np.float32).reshape(-1, 3)
        if np.ndim(offset) == 0:
            return self._table().push(p, float(offset), iters=iters).numpy()
        off = np.array(np.broadcast_to(np.asarray(offset, np.float32), (len(p),)))
        return self._table().push(p, off, iters=iters).numpy()


@functools.lru_cache(maxsize=2)
def bust_sdf_grid(spacing: float = 0.005) -> SdfGrid:
    """The reference bust's :class:`SdfGrid` (built once per process, ~1 s)."""
    from pipeline.data import bust

    v = bust.bust_arrays()[0]
    return SdfGrid(bust.bust_sdf, v.min(axis=0), v.max(axis=0), spacing=spacing)
