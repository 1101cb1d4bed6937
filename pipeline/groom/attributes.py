"""The groom attributes every strand writer accepts (the shared contract).

``widths`` (P,) float32 metres per point (or a scalar), ``guide`` (S,) bool per strand,
``group_id`` (S,) int32 per strand, ``color`` (S,3) float32 sRGB in [0,1] per strand;
any may be None. ``pipeline.io.save_strands(strands, path, **attrs.options())``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Optional

import numpy as np


@dataclass
class GroomAttributes:
    widths: Optional[np.ndarray] = None
    guide: Optional[np.ndarray] = None
    group_id: Optional[np.ndarray] = None
    color: Optional[np.ndarray] = None

    def options(self) -> Dict[str, np.ndarray]:
        """The four writer keyword options (all four keys; None where absent)."""
        return {"widths": self.widths, "guide": self.guide, "group_id": self.group_id, "color": self.color}

    def check(self, num_strands: int, num_points: int) -> "GroomAttributes":
        """Raise ValueError when a present field has the wrong shape, dtype range or
        non-finite values; returns self."""
        S, P = int(num_strands), int(num_points)
        if self.widths is not None:
            w = np.asarray(self.widths)
            if w.ndim not in (0, 1) or (w.ndim == 1 and w.shape[0] != P):
                raise ValueError(f"widths must be a scalar or ({P},), got {w.shape}")
            if not np.all(np.isfinite(w)) or np.any(w <= 0):
                raise ValueError("widths must be finite and > 0")
        for name, want in (("guide", (S,)), ("group_id", (S,)), ("color", (S, 3))):
            a = getattr(self, name)
            if a is not None and np.asarray(a).shape != want:
                raise ValueError(f"{name} must be {want}, got {np.asarray(a).shape}")
        if self.color is not None:
            c = np.asarray(self.color)
            if not np.all(np.isfinite(c)) or c.min() < 0 or c.max() > 1:
                raise ValueError("color must be sRGB values in [0, 1]")
        return self
