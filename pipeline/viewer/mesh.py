"""Mesh decimation by vertex clustering, for the bust shown in the viewer page."""
from __future__ import annotations

from typing import Tuple

import numpy as np


def cluster_decimate(vertices: np.ndarray, faces: np.ndarray, cell: float) -> Tuple[np.ndarray, np.ndarray]:
    """Merge the vertices in each cube of side ``cell`` (metres) into their mean and drop
    the faces that collapse.

    Args:
        vertices: (V, 3) float positions.
        faces: (F, 3) int triangles.
        cell: cluster size in metres (> 0).
    Returns:
        ``(vertices (V', 3) float32, faces (F', 3) int32)``; every new vertex lies within
        ``cell * sqrt(3)`` of each original vertex merged into it.
    """
    if not cell > 0:
        raise ValueError(f"cell must be > 0, got {cell!r}")
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    key = np.floor((v - v.min(axis=0)) / cell).astype(np.int64)
    _, cluster, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    cluster = cluster.reshape(-1)
    nv = np.zeros((len(counts), 3))
    np.add.at(nv, cluster, v)
    nv /= counts[:, None]
    nf = cluster[f]
    keep = (nf[:, 0] != nf[:, 1]) & (nf[:, 1] != nf[:, 2]) & (nf[:, 0] != nf[:, 2])
    nf = nf[keep]
    # one copy of each triangle (same vertex set), whatever its winding
    _, first = np.unique(np.sort(nf, axis=1), axis=0, return_index=True)
    nf = nf[np.sort(first)]
    used = np.unique(nf)
    remap = np.full(len(nv), -1, np.int64)
    remap[used] = np.arange(len(used))
    return nv[used].astype(np.float32), remap[nf].astype(np.int32)
