"""Strands: ragged hair strands in CSR layout, the one strand type of the project.

``points (P, 3) float32`` world positions in metres and ``offsets (S+1,) int64`` with
``offsets[0] == 0`` and ``offsets[-1] == P``; strand ``i`` is
``points[offsets[i]:offsets[i+1]]``, root first. Strands with a single point are kept
(USC-HairSalon uses them for "no hair at this root"); strands with zero points are
allowed only as the result of filtering and are dropped by :meth:`Strands.compact`.

Arrays are numpy on the host; :meth:`to_torch` / :meth:`from_torch` move them to any
torch device.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Optional, Sequence, Tuple

import numpy as np


class StrandsError(ValueError):
    """Raised for strand data that violates the CSR invariants."""


@dataclass
class Strands:
    points: np.ndarray  # (P, 3) float32
    offsets: np.ndarray  # (S+1,) int64

    def __post_init__(self):
        self.points = np.ascontiguousarray(np.asarray(self.points, dtype=np.float32).reshape(-1, 3))
        self.offsets = np.ascontiguousarray(np.asarray(self.offsets, dtype=np.int64).reshape(-1))
        self.validate()

    # ------------------------------------------------------------------ construction
    @classmethod
    def empty(cls) -> "Strands":
        return cls(np.zeros((0, 3), np.float32), np.zeros(1, np.int64))

    @classmethod
    def from_list(cls, strands: Iterable[np.ndarray]) -> "Strands":
        """From a sequence of (n_i, 3) arrays."""
        arrs = [np.asarray(s, dtype=np.float32).reshape(-1, 3) for s in strands]
        lengths = np.array([len(a) for a in arrs], dtype=np.int64)
        offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
        points = np.concatenate(arrs, axis=0) if arrs else np.zeros((0, 3), np.float32)
        return cls(points, offsets)

    @classmethod
    def from_lengths(cls, points: np.ndarray, lengths: np.ndarray) -> "Strands":
        """From flat points (P, 3) and per-strand point counts (S,)."""
        lengths = np.asarray(lengths, dtype=np.int64)
        return cls(points, np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64))

    @classmethod
    def from_padded(cls, padded: np.ndarray, lengths: np.ndarray) -> "Strands":
        """From a padded (S, L, 3) array and per-strand lengths (S,) (entries past a
        strand's length are ignored)."""
        padded = np.asarray(padded)
        lengths = np.asarray(lengths, dtype=np.int64)
        if padded.ndim != 3 or padded.shape[-1] != 3:
            raise StrandsError(f"padded strands must be (S, L, 3), got {padded.shape}")
        if lengths.shape != (padded.shape[0],):
            raise StrandsError(f"lengths must be ({padded.shape[0]},), got {lengths.shape}")
        if lengths.size and (lengths.min() < 0 or lengths.max() > padded.shape[1]):
            raise StrandsError("lengths out of range for the padded array")
        mask = np.arange(padded.shape[1])[None, :] < lengths[:, None]
        return cls.from_lengths(padded[mask], lengths)

    # ------------------------------------------------------------------ invariants
    def validate(self) -> None:
        o, p = self.offsets, self.points
        if o.ndim != 1 or o.size < 1:
            raise StrandsError("offsets must be a 1-D array with at least one entry")
        if o[0] != 0:
            raise StrandsError(f"offsets[0] must be 0, got {o[0]}")
        if o[-1] != len(p):
            raise StrandsError(f"offsets[-1] ({o[-1]}) must equal the point count ({len(p)})")
        if o.size > 1 and np.any(np.diff(o) < 0):
            raise StrandsError("offsets must be non-decreasing")

    def check_finite(self, what: str = "strands") -> None:
        """Raise StrandsError if any coordinate is NaN or infinite."""
        bad = ~np.isfinite(self.points).all(axis=1)
        if bad.any():
            i = int(np.argmax(bad))
            s = int(np.searchsorted(self.offsets, i, side="right") - 1)
            raise StrandsError(f"{what}: non-finite coordinate at point {i} (strand {s})")

    # ------------------------------------------------------------------ basic queries
    @property
    def num_strands(self) -> int:
        return int(self.offsets.size - 1)

    @property
    def num_points(self) -> int:
        return int(self.points.shape[0])

    def __len__(self) -> int:
        return self.num_strands

    def __getitem__(self, i: int) -> np.ndarray:
        if not -self.num_strands <= i < self.num_strands:
            raise IndexError(i)
        i %= max(self.num_strands, 1)
        return self.points[self.offsets[i] : self.offsets[i + 1]]

    def __iter__(self):
        for i in range(self.num_strands):
            yield self[i]

    @property
    def counts(self) -> np.ndarray:
        """Points per strand (S,) int64."""
        return np.diff(self.offsets)

    def strand_ids(self) -> np.ndarray:
        """Strand index of every point (P,) int64."""
        return np.repeat(np.arange(self.num_strands, dtype=np.int64), self.counts)

    def roots(self) -> np.ndarray:
        """First point of every non-empty strand (S', 3)."""
        nz = self.counts > 0
        return self.points[self.offsets[:-1][nz]]

    def tips(self) -> np.ndarray:
        nz = self.counts > 0
        return self.points[self.offsets[1:][nz] - 1]

    def segment_mask(self) -> np.ndarray:
        """(P-1,) bool: True where points k and k+1 belong to the same strand."""
        if self.num_points < 2:
            return np.zeros(0, bool)
        m = np.ones(self.num_points - 1, bool)
        ends = self.offsets[1:-1] - 1  # last point of strands 0..S-2
        ends = ends[(ends >= 0) & (ends < self.num_points - 1)]
        m[ends] = False
        return m

    def segment_lengths(self) -> np.ndarray:
        """(P-1,) float64 length of every point-to-next-point step (0 across strands)."""
        if self.num_points < 2:
            return np.zeros(0)
        d = np.diff(self.points, axis=0)
        d = np.sqrt(np.einsum("ij,ij->i", d, d, dtype=np.float64))
        d[~self.segment_mask()] = 0.0
        return d

    def arc_lengths(self) -> np.ndarray:
        """(P,) float64 arc length from the strand's root to every point."""
        return self._arc_and_lengths()[0]

    def _arc_and_lengths(self):
        """(arc_lengths (P,), lengths (S,)) from a single pass over the segments."""
        if self.num_points == 0:
            return np.zeros(0), np.zeros(self.num_strands)
        g = np.concatenate([[0.0], np.cumsum(self.segment_lengths())])
        starts = np.repeat(self.offsets[:-1], self.counts)
        return g - g[starts], self._lengths_from_cumsum(g)

    def lengths(self) -> np.ndarray:
        """Polyline length of every strand (S,) float64 in metres."""
        if self.num_points == 0:
            return np.zeros(self.num_strands)
        return self._lengths_from_cumsum(np.concatenate([[0.0], np.cumsum(self.segment_lengths())]))

    def _lengths_from_cumsum(self, g: np.ndarray) -> np.ndarray:
        lo = np.clip(self.offsets[:-1], 0, self.num_points - 1)
        hi = np.clip(self.offsets[1:] - 1, 0, self.num_points - 1)
        out = g[hi] - g[lo]
        out[self.counts == 0] = 0.0
        return out

    def tangents(self) -> np.ndarray:
        """Unit root->tip tangents per point (P, 3) float32 (central differences inside a
        strand, one-sided at the ends; zero for single-point strands)."""
        P = self.num_points
        t = np.zeros((P, 3), np.float64)
        if P < 2:
            return t.astype(np.float32)
        seg = np.diff(self.points.astype(np.float64), axis=0) * self.segment_mask()[:, None]
        t[:-1] += seg  # forward difference
        t[1:] += seg  # backward difference
        n = np.linalg.norm(t, axis=1, keepdims=True)
        return np.where(n > 0, t / np.maximum(n, 1e-30), 0.0).astype(np.float32)

    def bbox(self) -> np.ndarray:
        """``[[min xyz], [max xyz]]`` (2, 3) float32; raises on empty strands."""
        if self.num_points == 0:
            raise StrandsError("bounding box of an empty strand set")
        return np.stack([self.points.min(axis=0), self.points.max(axis=0)])

    # ------------------------------------------------------------------ padded view
    def to_padded(self, max_len: Optional[int] = None, fill: float = 0.0) -> Tuple[np.ndarray, np.ndarray]:
        """-> ``(padded (S, L, 3) float32, lengths (S,) int64)``; L = longest strand (or
        ``max_len``, truncating longer strands)."""
        counts = self.counts
        L = int(counts.max()) if counts.size else 0
        if max_len is not None:
            L = int(max_len)
        lengths = np.minimum(counts, L)
        out = np.full((self.num_strands, L, 3), fill, np.float32)
        mask = np.arange(L)[None, :] < lengths[:, None]
        idx = self.offsets[:-1, None] + np.arange(L)[None, :]
        out[mask] = self.points[idx[mask]]
        return out, lengths

    # ------------------------------------------------------------------ set operations
    def subset(self, index) -> "Strands":
        """Strands selected by a boolean mask (S,) or an index array, in that order."""
        index = np.asarray(index)
        if index.dtype == bool:
            if index.shape != (self.num_strands,):
                raise StrandsError(f"mask must be ({self.num_strands},), got {index.shape}")
            index = np.nonzero(index)[0]
        index = index.astype(np.int64)
        if index.size and (index.min() < -self.num_strands or index.max() >= self.num_strands):
            raise IndexError("strand index out of range")
        index %= max(self.num_strands, 1)
        counts = self.counts[index]
        starts = self.offsets[:-1][index]
        total = int(counts.sum())
        rel = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
        pts = self.points[np.repeat(starts, counts) + rel]
        return Strands.from_lengths(pts, counts)

    def filter_by_length(self, min_length: float = 0.0, max_length: float = np.inf,
                         min_points: int = 0) -> "Strands":
        """Keep strands with ``min_length <= length <= max_length`` (metres) and at least
        ``min_points`` points."""
        L = self.lengths()
        return self.subset((L >= min_length) & (L <= max_length) & (self.counts >= min_points))

    def compact(self) -> "Strands":
        """Drop strands with zero points."""
        return self.subset(self.counts > 0)

    @staticmethod
    def concatenate(items: Sequence["Strands"]) -> "Strands":
        items = list(items)
        if not items:
            return Strands.empty()
        pts = np.concatenate([s.points for s in items], axis=0)
        counts = np.concatenate([s.counts for s in items])
        return Strands.from_lengths(pts, counts)

    def copy(self) -> "Strands":
        return Strands(self.points.copy(), self.offsets.copy())

    def with_points(self, points: np.ndarray) -> "Strands":
        """Same topology, new points (P, 3)."""
        points = np.asarray(points, dtype=np.float32)
        if points.shape != self.points.shape:
            raise StrandsError(f"points must be {self.points.shape}, got {points.shape}")
        return Strands(points, self.offsets.copy())

    # ------------------------------------------------------------------ transforms
    def transformed(self, matrix: np.ndarray) -> "Strands":
        """Apply a 4x4 (or 3x4) affine matrix to every point (rigid, similarity, ...)."""
        m = np.asarray(matrix, dtype=np.float64)
        if m.shape not in ((4, 4), (3, 4)):
            raise StrandsError(f"transform must be 4x4 or 3x4, got {m.shape}")
        a = self.points.astype(np.float64)
        # p @ A.T written out per column: a BLAS call here wakes OpenBLAS's thread pool,
        # which stalls badly on a busy 2-core machine (~0.4 s instead of 10 ms per 1M points)
        p = a[:, 0:1] * m[:3, 0] + a[:, 1:2] * m[:3, 1] + a[:, 2:3] * m[:3, 2] + m[:3, 3]
        return self.with_points(p.astype(np.float32))

    def similarity(self, scale: float = 1.0, rotation: Optional[np.ndarray] = None,
                   translation=(0.0, 0.0, 0.0), center=None) -> "Strands":
        """``p' = s R (p - c) + c + t`` with rotation matrix R (3, 3) and centre c (3,)."""
        R = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64)
        c = np.zeros(3) if center is None else np.asarray(center, dtype=np.float64)
        m = np.eye(4)
        m[:3, :3] = scale * R
        m[:3, 3] = c - scale * R @ c + np.asarray(translation, dtype=np.float64)
        return self.transformed(m)

    def flipped_x(self, center_x: float = 0.0) -> "Strands":
        """Mirror across the plane ``x = center_x`` (horizontal flip of the front view)."""
        p = self.points.copy()
        p[:, 0] = 2.0 * center_x - p[:, 0]
        return self.with_points(p)

    # ------------------------------------------------------------------ resampling
    def resample(self, n: Optional[int] = None, step: Optional[float] = None,
                 smooth: bool = True) -> "Strands":
        """Resample every strand at equal arc length.

        Give exactly one of ``n`` (points per strand, >= 2) or ``step`` (metres; a
        strand of length L gets ``floor(L/step) + 1`` points spaced ``step`` apart from
        the root, the remainder shorter than one step at the tip is dropped).
        With ``smooth`` the strand is the uniform Catmull-Rom spline through the input
        points (C1, passes through every input point; end tangents by quadratic
        extrapolation), sampled 4x per input segment, and targets are placed at equal
        arc length along that dense curve; without it, along the input polyline.
        Strands with fewer than two points or zero length are kept as their root only.
        """
        if (n is None) == (step is None):
            raise ValueError("give exactly one of n or step")
        if smooth and self.num_points:
            # evaluate the spline densely, then place targets at equal arc length on it
            return self._densified(4).resample(n=n, step=step, smooth=False)
        if n is not None and int(n) < 2:
            raise ValueError(f"n must be >= 2, got {n}")
        if step is not None and not (np.isfinite(step) and step > 0):
            raise ValueError(f"step must be a positive number, got {step}")
        S = self.num_strands
        if S == 0:
            return Strands.empty()
        counts = self.counts
        arc, L = self._arc_and_lengths()
        ok = (counts >= 2) & (L > 0)
        if n is not None:
            new_counts = np.where(ok, int(n), np.minimum(counts, 1))
        else:
            new_counts = np.where(ok, np.floor(L / step + 1e-9).astype(np.int64) + 1,
                                  np.minimum(counts, 1))
        new_counts = new_counts.astype(np.int64)
        total = int(new_counts.sum())
        sid = np.repeat(np.arange(S), new_counts)
        j = np.arange(total) - np.repeat(np.cumsum(new_counts) - new_counts, new_counts)
        if n is not None:
            denom = np.maximum(new_counts[sid] - 1, 1)
            s = L[sid] * j / denom
        else:
            s = np.minimum(j * float(step), L[sid])
        out = np.empty((total, 3), np.float64)
        # strands kept as a single root
        single = ~ok[sid]
        out[single] = self.points[self.offsets[:-1][sid[single]]]
        m = ~single
        if m.any():
            out[m] = self._evaluate_arc(sid[m], s[m], arc, L)
        return Strands.from_lengths(out.astype(np.float32), new_counts)

    def _densified(self, factor: int) -> "Strands":
        """Catmull-Rom spline through each strand sampled ``factor`` times per segment
        (the input points are kept; strands with < 2 points or zero length unchanged)."""
        counts = self.counts
        ok = (counts >= 2) & (self.lengths() > 0)
        if not ok.any() or factor <= 1:
            return self
        P = self.points
        new_counts = np.where(ok, (counts - 1) * factor + 1, counts).astype(np.int64)
        new_off = np.concatenate([[0], np.cumsum(new_counts)])
        sid = self.strand_ids()
        local = np.arange(self.num_points) - self.offsets[:-1][sid]
        stride = np.where(ok, factor, 1)[sid]
        pos = new_off[:-1][sid] + local * stride
        out = np.empty((int(new_off[-1]), 3), np.float32)
        out[pos] = P
        # segments k -> k+1 of smooth strands, with neighbours k-1 and k+2
        seg = np.nonzero(self.segment_mask() & ok[sid[:-1]])[0]
        if seg.size:
            s_id = sid[seg]
            start, end = self.offsets[:-1][s_id], self.offsets[1:][s_id] - 1  # first/last point
            three = (end - start) >= 2
            p1, p2 = P[seg], P[seg + 1]
            p0 = P[np.maximum(seg - 1, 0)]
            p3 = P[np.minimum(seg + 2, len(P) - 1)]
            # phantom end points by quadratic extrapolation (linear for 2-point strands)
            a0 = seg == start
            if a0.any():
                q = np.where(three[a0, None], 3 * p1[a0] - 3 * p2[a0] + p3[a0], 2 * p1[a0] - p2[a0])
                p0[a0] = q
            a3 = seg + 1 == end
            if a3.any():
                q = np.where(three[a3, None], 3 * p2[a3] - 3 * p1[a3] + p0[a3], 2 * p2[a3] - p1[a3])
                # p0 of a 3+-point strand's last segment is a real point unless it is also the first
                p3[a3] = q
            base = pos[seg]
            for j in range(1, factor):
                t = j / factor
                t2, t3 = t * t, t * t * t
                w0 = 0.5 * (-t + 2 * t2 - t3)
                w1 = 0.5 * (2 - 5 * t2 + 3 * t3)
                w2 = 0.5 * (t + 4 * t2 - 3 * t3)
                w3 = 0.5 * (t3 - t2)
                out[base + j] = w0 * p0 + w1 * p1 + w2 * p2 + w3 * p3
        return Strands(out, new_off)

    def _evaluate_arc(self, sid: np.ndarray, s: np.ndarray, arc: np.ndarray, L: np.ndarray) -> np.ndarray:
        """Positions at arc length ``s`` along strands ``sid`` (both (K,)) on the polyline,
        given the per-point arc lengths and per-strand lengths."""
        big = float(L.max()) * 2.0 + 1.0
        pid = self.strand_ids()
        key = arc + pid * big
        start = self.offsets[:-1][sid]
        last_seg = self.offsets[1:][sid] - 2  # index of the last segment's first point
        k = np.searchsorted(key, s + sid * big, side="right") - 1
        k = np.clip(k, start, last_seg)
        seglen = arc[k + 1] - arc[k]
        t = np.where(seglen > 0, (s - arc[k]) / np.where(seglen > 0, seglen, 1.0), 0.0)
        return self._evaluate_segment(sid, k, np.clip(t, 0.0, 1.0))

    def _evaluate_segment(self, sid: np.ndarray, k: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Point at parameter ``t`` in [0, 1] on the polyline segment ``k`` -> ``k+1``."""
        P = self.points
        t = np.asarray(t, dtype=np.float32)
        return P[k] + t[:, None] * (P[k + 1] - P[k])

    # ------------------------------------------------------------------ torch
    def to_torch(self, device="cpu"):
        """-> ``(points (P, 3) float32 tensor, offsets (S+1,) int64 tensor)`` on ``device``.
        Shares memory with the arrays on the CPU when they are writable; read-only arrays
        (as ``load_strands`` returns them) are copied, since torch tensors are always writable."""
        import torch

        def _t(a):
            return torch.from_numpy(a if a.flags.writeable else a.copy()).to(device)

        return _t(self.points), _t(self.offsets)

    @classmethod
    def from_torch(cls, points, offsets) -> "Strands":
        """From torch tensors on any device (copied to host numpy)."""
        return cls(points.detach().to("cpu", dtype=__import__("torch").float32).numpy(),
                   offsets.detach().to("cpu").numpy().astype(np.int64))

    def __repr__(self) -> str:
        return f"Strands(num_strands={self.num_strands}, num_points={self.num_points})"

    def equals(self, other: "Strands", atol: float = 0.0) -> bool:
        """Same topology and points equal within ``atol``."""
        return (np.array_equal(self.offsets, other.offsets)
                and self.points.shape == other.points.shape
                and bool(np.allclose(self.points, other.points, atol=atol, rtol=0)))
