"""Unsigned distance from points to a triangle mesh (Warp BVH closest-point query).

One thread per point: ``wp.mesh_query_point_no_sign`` finds the closest point on the
mesh within ``max_distance``; points farther than that read ``max_distance``. Works on
open meshes (a scalp patch), CPU and CUDA.
"""
from __future__ import annotations

import numpy as np
import torch
import warp as wp

from .field import check_points
from .interop import init, to_warp, torch_stream_scope, warp_device

wp.set_module_options({"enable_backward": False})


@wp.kernel
def _distance_kernel(mesh: wp.uint64, points: wp.array(dtype=wp.vec3), max_dist: float,
                     out: wp.array(dtype=float)):
    i = wp.tid()
    p = points[i]
    q = wp.mesh_query_point_no_sign(mesh, p, max_dist)
    d = max_dist
    if q.result:
        d = wp.min(wp.length(p - wp.mesh_eval_position(mesh, q.face, q.u, q.v)), max_dist)
    out[i] = d


class SurfaceMesh:
    """A triangle mesh ``vertices (V,3)``, ``faces (F,3)`` held as a Warp BVH on ``device``
    for many distance queries."""

    def __init__(self, vertices, faces, device="cpu"):
        init()
        v = np.ascontiguousarray(np.asarray(vertices, np.float32))
        f = np.ascontiguousarray(np.asarray(faces, np.int64))
        if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
            raise ValueError(f"mesh must be vertices (V,3) and faces (F>0,3), got {v.shape} and {f.shape}")
        if f.min() < 0 or f.max() >= len(v):
            raise ValueError(f"face indices must lie in [0, {len(v)})")
        self.device = torch.device(device)
        self._wdev = warp_device(self.device)
        self._pts = wp.array(v, dtype=wp.vec3, device=self._wdev)
        self._idx = wp.array(f.astype(np.int32).reshape(-1), dtype=wp.int32, device=self._wdev)
        self.mesh = wp.Mesh(points=self._pts, indices=self._idx)

    def distance(self, points, max_distance: float = 1.0) -> torch.Tensor:
        """(N,) float32 unsigned distance (metres) of points (N,3) to the mesh, capped at
        ``max_distance``, on the mesh's device."""
        p = check_points(points, self.device, "points")
        out = torch.empty(p.shape[0], dtype=torch.float32, device=self.device)
        if p.shape[0]:
            with torch_stream_scope(self.device):
                wp.launch(_distance_kernel, dim=p.shape[0], inputs=[self.mesh.id, to_warp(p, wp.vec3),
                                                                    float(max_distance)],
                          outputs=[to_warp(out)], device=self._wdev)
        return out
