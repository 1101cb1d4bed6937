"""Strand-level curl detail from the photo (the job's ``curl`` stage).

- :mod:`.estimate`: curl period / radius per region of the hair mask from the 512 px
  Gabor map and luminance (a small fitted model, ``pipeline/assets/curl_model.json``);
- :mod:`.apply`: the curl operator on grown strands (helix about each path, parameters
  shared per clump, straight root, lengths kept, bust collisions) and the strand
  measures (arc/chord ratio, curvature histogram);
- :mod:`.braid`: three-strand braids and locks along the grown paths.

:func:`apply_curl` is what :func:`pipeline.job.run.run` calls between growth and the groom.
"""
from __future__ import annotations

from typing import Dict, Optional, Tuple, Union

import numpy as np

from kernels.strands import Strands

CURL_MODES = ("auto", "none")


class CurlSpecError(ValueError):
    """A ``curl`` argument that is neither "auto", "none" nor (radius_m, period_m)."""


def parse_curl(spec) -> Union[str, Tuple[float, float]]:
    """"auto" / "none" / ``(radius_m, period_m)`` (a pair, or "R_MM,P_MM" text in millimetres)."""
    if isinstance(spec, str):
        s = spec.strip().lower()
        if s in CURL_MODES:
            return s
        parts = s.split(",")
        if len(parts) == 2:
            try:
                r, p = (float(x) / 1000.0 for x in parts)
            except ValueError:
                r = p = float("nan")
            spec = (r, p)
        else:
            raise CurlSpecError(f"curl must be 'auto', 'none' or 'RADIUS_MM,PERIOD_MM' (e.g. 6,25), got {spec!r}")
    try:
        r, p = (float(x) for x in spec)
    except (TypeError, ValueError):
        raise CurlSpecError(f"curl must be 'auto', 'none' or (radius_m, period_m), got {spec!r}") from None
    if not (np.isfinite(r) and np.isfinite(p) and 0 <= r <= 0.05 and 0.002 <= p <= 0.3):
        raise CurlSpecError(f"curl radius must be in [0, 50] mm and period in [2, 300] mm, got "
                            f"{r * 1000:g} mm, {p * 1000:g} mm")
    return (r, p)


def photo_curl_estimate(inputs, model=None):
    """:class:`.estimate.CurlEstimate` of preprocessed photo inputs: their 512 px Gabor map
    (``theta_fine`` / ``confidence_fine`` when preprocessing kept them, else filtered here)
    and luminance."""
    from pipeline.curl.estimate import estimate_curl

    theta = getattr(inputs, "theta_fine", None)
    conf = getattr(inputs, "confidence_fine", None)
    mask = np.asarray(inputs.mask_fine, bool)
    if theta is None or conf is None or theta.shape != mask.shape:
        from pipeline.photo.orientation import REFINE_SIGMA, orientation_map

        theta, conf = orientation_map(inputs.image_fine, mask, refine_sigma=REFINE_SIGMA * mask.shape[0] / 256)
    return estimate_curl(theta, conf, mask, model=model, luminance=getattr(inputs, "luminance_fine", None))


#: strands per braid / per lock when the photo shows braids / dreadlocks
STRANDS_PER_BRAID = 500
STRANDS_PER_LOCK = 150


def _weave(strands: Strands, kind: str, seed: int, rep: Dict) -> Tuple[Strands, Dict]:
    """Braids or locks along the grown paths (:mod:`.braid`)."""
    from pipeline.curl import braid as B
    from pipeline.curl.apply import arc_chord_ratio

    S = strands.num_strands
    before = arc_chord_ratio(strands)
    if kind == "braids":
        n = int(np.clip(S // STRANDS_PER_BRAID, 1, max(S // 3, 1)))
        width, period = 0.6 * B.BRAID_WIDTH_M, 0.8 * B.BRAID_PERIOD_M
        out = B.braid_strands(strands, B.group_braids(strands, n, width=width, seed=seed), width=width, period=period)
        rep.update({"braids": n, "braid_width_mm": 1000 * width, "braid_period_mm": 1000 * period})
    else:
        n = int(np.clip(S // STRANDS_PER_LOCK, 1, max(S // 3, 1)))
        out = B.lock_strands(strands, n, seed=seed)
        rep.update({"locks": n, "lock_radius_mm": 1000 * B.LOCK_RADIUS_M})
    after = arc_chord_ratio(out)
    rep.update({"applied": True, "kind": kind, "strands_curled": int(S),
                "arc_chord_median_before": float(np.median(before)) if before.size else None,
                "arc_chord_median_after": float(np.median(after)) if after.size else None,
                "num_points_after": int(out.num_points)})
    return out, rep


def apply_curl(strands: Strands, inputs, spec="auto", seed: int = 0, grid=None,
               estimate=None, clumps: Optional[dict] = None) -> Tuple[Strands, Dict]:
    """Curl the grown strands as ``spec`` says -> ``(strands, report)``; the report is the
    job's ``"curl"`` section (mode, the photo's estimate, what was applied). ``"none"``
    returns the very same strands object. ``clumps`` (a dict), when the helix was applied,
    receives the ``"guide"`` / ``"group_id"`` of :func:`pipeline.groom.structure.guides_and_clumps`
    the curl was shared by (of the grown strands; the curled strands keep their order), for
    the groom stage to reuse."""
    from kernels.grid import HairGrid
    from pipeline.curl.apply import GROWTH, STRAIGHT_M, arc_chord_ratio, clump_params, curl_strands
    from pipeline.groom.structure import guides_and_clumps

    mode = parse_curl(spec)
    rep: Dict = {"mode": mode if isinstance(mode, str) else "fixed"}
    if mode == "none" or strands.num_strands == 0:
        rep["applied"] = False
        return strands, rep
    grid = HairGrid.default() if grid is None else grid
    if mode == "auto":
        est = photo_curl_estimate(inputs) if estimate is None else estimate
        rep["estimate"] = est.to_dict()
        if est.kind in ("braids", "locks"):
            return _weave(strands, est.kind, seed, rep)
        if not est.curly:
            rep["applied"] = False
            return strands, rep
        # per strand: the region of its lower half (the point at 75 % of its length)
        size = est.image_size
        mid = strands.resample(n=5, smooth=False).to_padded(5)[0][:, 3]
        rows = np.asarray(grid.world_to_pixel(mid.astype(np.float64), size))[:, 1]
        reg = est.region_of_rows(rows)
        r = np.array([g.radius_m if g.curly else 0.0 for g in est.regions])[reg]
        P = np.array([g.period_m if g.curly else 1.0 for g in est.regions])[reg]
        e = np.array([g.ellipticity for g in est.regions])[reg]
    else:
        (r, P), e = mode, 1.0
    guide, group = guides_and_clumps(strands, seed=seed)
    if clumps is not None:
        clumps.update(guide=guide, group_id=group)
    params = clump_params(group, r, P, seed, ellipticity=e)
    before = arc_chord_ratio(strands)
    out = curl_strands(strands, params)
    after = arc_chord_ratio(out)
    on = params.radius > 0
    rep.update({"applied": True, "kind": "curl", "strands_curled": int(np.count_nonzero(on)),
                "radius_mm_median": float(1000 * np.median(params.radius[on])) if on.any() else 0.0,
                "period_mm_median": float(1000 * np.median(params.period[on])) if on.any() else 0.0,
                "ellipticity_median": float(np.median(params.ellipticity[on])) if on.any() else 1.0,
                "straight_root_mm": 1000 * STRAIGHT_M, "radius_growth_to_tip": GROWTH, "lengths": "kept",
                "arc_chord_median_before": float(np.median(before)) if before.size else None,
                "arc_chord_median_after": float(np.median(after)) if after.size else None,
                "num_points_after": int(out.num_points)})
    return out, rep
