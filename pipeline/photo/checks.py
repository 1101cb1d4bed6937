"""Sanity checks of a photo's face and hair mask: warnings, not errors.

Each warning is ``{"code": str, "message": str}``; ``pipeline.job.run`` puts the list under
``"warnings"`` in ``report.json`` and the CLI prints them on stderr.

| code | when |
| --- | --- |
| ``mask_area`` | mask area / interocular distance^2 outside ``AREA_RATIO_RANGE`` |
| ``mask_border`` | the mask touches ``BORDER_SIDES`` or more of the photo's four borders |
| ``small_face`` | face box side below ``MIN_FACE_PX`` photo pixels |
| ``yaw`` | rough yaw (``FaceBox.yaw_deg``) beyond ``MAX_YAW_DEG`` |
| ``no_face`` | no face found; the photo was aligned from the mask (``pipeline.photo.mask_align``) |

``AREA_RATIO_RANGE``: the 1st and 99th percentiles (0.27 and 43) of the ratio over the
ground-truth masks of 585 training photos with a detected face (Figaro1k + LFW train;
median 3.7), widened a little: 0.25 .. 45.
"""
from __future__ import annotations

from typing import Dict, List, Optional

import numpy as np

AREA_RATIO_RANGE = (0.25, 45.0)
BORDER_SIDES = 3
MIN_FACE_PX = 80.0
MAX_YAW_DEG = 30.0


def _w(code: str, message: str) -> Dict[str, str]:
    return {"code": code, "message": message}


def border_sides(mask: np.ndarray) -> List[str]:
    """Names of the photo borders (top, bottom, left, right) that the (H,W) mask touches."""
    m = np.asarray(mask, bool)
    sides = {"top": m[0].any(), "bottom": m[-1].any(), "left": m[:, 0].any(), "right": m[:, -1].any()}
    return [k for k, v in sides.items() if v]


def input_warnings(mask: np.ndarray, face=None, aligned_from_mask: bool = False) -> List[Dict[str, str]]:
    """Warnings for a hair mask (H,W) bool in the photo's pixels and the
    :class:`pipeline.photo.face.FaceBox` used (None when there was none)."""
    out: List[Dict[str, str]] = []
    mask = np.asarray(mask, bool)
    if aligned_from_mask:
        out.append(_w("no_face", "no face found: the photo was aligned from the hair mask (its top and width "
                                 "against the bust's); check preprocess.png, or pass --aligned with a photo "
                                 "already in the bust frame"))
    sides = border_sides(mask)
    if len(sides) >= BORDER_SIDES:
        out.append(_w("mask_border", f"the hair mask touches {len(sides)} borders of the photo ({', '.join(sides)}): "
                                     "it probably includes background; check mask.png"))
    if face is not None:
        if face.size < MIN_FACE_PX:
            out.append(_w("small_face", f"the face is only {face.size:.0f} px across (less than {MIN_FACE_PX:.0f}): "
                                        "alignment and hair detail will be poor; use a larger photo"))
        iod = face.interocular
        if iod > 0:
            ratio = float(mask.sum()) / iod ** 2
            lo, hi = AREA_RATIO_RANGE
            if not lo <= ratio <= hi:
                kind = "small" if ratio < lo else "large"
                out.append(_w("mask_area", f"the hair mask is {kind} for the face: {int(mask.sum())} px is "
                                           f"{ratio:.2f} interocular distances squared (expected {lo}..{hi}); "
                                           "check mask.png"))
        yaw = face.yaw_deg
        if abs(yaw) > MAX_YAW_DEG:
            out.append(_w("yaw", f"the head is turned about {abs(yaw):.0f} deg (more than {MAX_YAW_DEG:.0f}): "
                                 "the networks expect a frontal portrait"))
    return out


def format_warning(w: Dict[str, str]) -> str:
    """One stderr line for a warning."""
    return f"warning [{w['code']}]: {w['message']}"


def strict_json(obj, reasons: Optional[Dict[str, str]] = None, _path: str = ""):
    """A copy of ``obj`` (dicts, lists, numbers, strings) with every non-finite float
    replaced by None; ``reasons`` (when given) gets ``dotted.path -> why`` for each."""
    if isinstance(obj, dict):
        return {k: strict_json(v, reasons, f"{_path}.{k}" if _path else str(k)) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict_json(v, reasons, f"{_path}[{i}]") for i, v in enumerate(obj)]
    if isinstance(obj, (float, np.floating)):
        f = float(obj)
        if not np.isfinite(f):
            if reasons is not None:
                reasons[_path] = f"not a number ({f}): nothing to score"
            return None
        return f
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj
