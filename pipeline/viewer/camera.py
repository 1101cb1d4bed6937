"""The viewer's orbit camera, the one definition both the page's JavaScript and Python use.

A camera is ``(target (3,), distance d, yaw, pitch)`` in world metres and degrees, with a
vertical field of view :data:`FOV_DEG` and perspective projection:

    eye     = target + d * (cos p sin y, sin p, cos p cos y)
    forward = (target - eye) / d,  right = (cos y, 0, -sin y),  up = right x forward

so yaw 0 / pitch 0 looks from +z at the face (world +x to the right), yaw 90 from +x (the
face points left on screen, like the side preview), yaw 180 from behind, pitch 90 from above
(the face at the bottom). A point p has camera coordinates
``c = (right.(p-eye), up.(p-eye), -forward.(p-eye))`` and, on a W x H canvas, pixel
``col = (1 + c_x / (-c_z * t * W/H)) * W / 2``, ``row = (1 - c_y / (-c_z * t)) * H / 2``
with ``t = tan(FOV/2)`` (rows downward, pixel centres at +0.5).

:func:`presets` fits the bounding sphere of the hair (its box's half diagonal) into the view.
"""
from __future__ import annotations

from typing import Dict

import numpy as np

FOV_DEG = 30.0
#: preset name -> (yaw, pitch) degrees
PRESETS = {"front": (0.0, 0.0), "side": (90.0, 0.0), "back": (180.0, 0.0), "top": (0.0, 90.0)}


def presets(bbox: np.ndarray) -> Dict[str, dict]:
    """Preset cameras framing the box ``bbox`` (2, 3) (min, max), as JSON-ready dicts
    ``{target, distance, yaw, pitch}``."""
    lo, hi = np.asarray(bbox, np.float64)
    target = 0.5 * (lo + hi)
    radius = max(0.5 * float(np.linalg.norm(hi - lo)), 1e-3)
    dist = 1.05 * radius / np.sin(np.radians(FOV_DEG / 2))
    return {k: {"target": [float(v) for v in target], "distance": float(dist), "yaw": y, "pitch": p}
            for k, (y, p) in PRESETS.items()}


def basis(cam: dict):
    """(eye, right, up, forward), each (3,) float64, of camera ``cam``."""
    y, p = np.radians(cam["yaw"]), np.radians(cam["pitch"])
    off = np.array([np.cos(p) * np.sin(y), np.sin(p), np.cos(p) * np.cos(y)])
    eye = np.asarray(cam["target"], np.float64) + cam["distance"] * off
    forward = -off
    right = np.array([np.cos(y), 0.0, -np.sin(y)])
    up = np.cross(right, forward)
    return eye, right, up, forward


def project(points: np.ndarray, cam: dict, width: int, height: int) -> np.ndarray:
    """World points (N, 3) -> (N, 3) float64 ``(col, row, depth)`` pixels on a ``width`` x
    ``height`` canvas (depth = distance along the view axis, metres)."""
    eye, right, up, forward = basis(cam)
    d = np.asarray(points, np.float64) - eye
    cx, cy, depth = d @ right, d @ up, d @ forward
    t = np.tan(np.radians(FOV_DEG / 2))
    col = (1.0 + cx / (depth * t * width / height)) * width / 2
    row = (1.0 - cy / (depth * t)) * height / 2
    return np.stack([col, row, depth], axis=1)
