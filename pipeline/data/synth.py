"""Procedural hairstyles on the reference bust: the project's training strands.

``generate(style, seed)`` returns ``kernels.Strands`` in the world frame (metres, +y up,
face toward +z), root first, every strand with exactly ``points_per_strand`` points at
equal spacing, every point inside ``HairGrid.default()`` and outside the bust.

Method (docs/CONVENTIONS.md section 4), vectorised over all strands with numpy:

1. Roots: ``n_strands`` evenly spaced scalp points (a farthest-point subset of the
   bust's 10k shipped roots, or ``bust.scalp_roots(n)`` above 10k).
2. Regions: parting side (sign of ``x - parting_x``) and a bangs patch behind the front
   hairline; strands only borrow shape from guides of their own region.
3. Guides (a few hundred, farthest-point subset of the roots) grown by follow-the-leader
   with a fixed segment length: the direction starts as the scalp normal blended with a
   combing field (away from the parting, back/down, bangs forward), is pulled toward
   the combing field while near the root, and bends toward gravity with curvature
   ``gravity * (remaining_length / stiffness)^2`` (the weight of the hair below), so
   short hair stands out and long hair falls over the shoulders and back; every new
   point is pushed 3 mm + ``volume`` out of the bust and out of a keep-out zone over
   the eyes and face.
4. Children: root-relative offsets of the 4 nearest guides, inverse-distance weights.
5. Curl (helix about the strand, radius ramping up toward the tip), waves, clumping
   toward a clump-centre strand, frizz noise and a few fly-aways.
6. Final collision pass, cut (strand length, an optional horizontal bob line, the grid
   box: strands end inside the box) and resampling to equal spacing.

Families (:data:`STYLES`): buzz, short, bob, shoulder, long_straight, long_wavy, curly
(:data:`BASE_STYLES`, dataset version 3), coily (tight helices: 0.6-1.1 cm pitch, 2.5-5 mm
radius, lifted off the scalp, little gravity: a large volume) and long_curly (55-95 cm,
looser spirals falling past the shoulders) by the method above; ponytail, bun and braids
(:data:`TIED_STYLES`: gathered at a tie point) by :mod:`pipeline.data.synth_tied`, with
step 6 shared.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np

from kernels.curves import blend_guides
from kernels.strands import Strands
from pipeline.data import bust
from pipeline.data import synth_ops as ops
from pipeline.data.synth_bust import (
    Geometry,
    collide,
    final_collision,
    geometry,
    inside_bust,
    resample_outside,
    scalp_roots,
    smooth_noise,
    unit,
)
from pipeline.data.synth_tied import TIED_STYLES, generate_tied

#: bump when the generator's output for a given (style, seed) changes
GENERATOR_VERSION = 2

#: every family the generator draws
STYLES = ("buzz", "short", "bob", "shoulder", "long_straight", "long_wavy", "curly",
          "ponytail", "bun", "braids", "coily", "long_curly")
#: the families of dataset version 3 (the shipped weights' training data): the default
#: mix of :func:`pipeline.data.dataset.build_dataset` and of ``generate(None, seed)``
BASE_STYLES = STYLES[:7]
PARTINGS = ("none", "side", "centre")

_MAX_STRANDS = 200_000
_MAX_POINTS = 10_000
_BASE_OFFSET = 0.003  # guide distance from the skin (m)
_GUIDE_EXTEND = 1.5  # guides grow this much past their own length (children may be longer)


@dataclass(frozen=True)
class StyleParams:
    """Continuous parameters of one hairstyle (lengths in cm where named ``_cm``, else
    metres; angles in radians)."""

    style: str = "shoulder"
    length_min_cm: float = 20.0  # strand length range (stretched length, before box cut)
    length_max_cm: float = 35.0
    length_noise: float = 0.3  # amplitude of the smooth spatial length variation (0..1)
    nape_taper: float = 0.0  # shorter toward the nape / lower scalp (0..1)
    length_jitter: float = 0.08  # per-strand relative shortening (0..0.5)
    parting: str = "side"  # 'none' | 'side' | 'centre'
    parting_x: float = 0.03  # parting line x relative to the head mid-plane (m)
    comb_side: float = 0.8  # combing away from the parting
    comb_back: float = 0.3  # combing toward the back (-z)
    comb_forward: float = 0.0  # combing radially away from the crown whorl (short styles)
    comb_length: float = 0.06  # how far from the root the combing field acts (m)
    lift: float = 0.3  # root direction: 0 = along the combing field, 1 = scalp normal
    bangs: bool = False
    bangs_length_cm: float = 10.0
    bangs_width: float = 0.6  # half-width of the bangs patch in scalp azimuth (rad)
    bangs_sweep: float = 0.0  # sideways sweep of the bangs (-1..1, + toward +x)
    cut_y: float = 0.0  # bob cut line height at the head centre (m); 0 = no cut line
    cut_tilt: float = 0.0  # cut line slope dy/dz: > 0 longer at the front
    curl_radius: float = 0.0  # helix radius at full strength (m)
    curl_period: float = 0.03  # helix pitch along the strand (m)
    curl_onset: float = 0.03  # arc length over which the curl ramps in (m)
    curl_growth: float = 0.5  # relative radius growth from root to tip
    wave_amplitude: float = 0.0  # planar wave amplitude (m)
    wave_period: float = 0.08  # planar wave period along the strand (m)
    clump_strength: float = 0.3  # pull toward the clump centre strand at the tip (0..1)
    clump_count: int = 300
    clump_power: float = 1.5  # ramp exponent of the clump pull along the strand
    frizz: float = 0.001  # smooth noise amplitude at the tip (m)
    flyaway_fraction: float = 0.01
    gravity: float = 30.0  # bending toward gravity (1/m at remaining length = stiffness)
    stiffness: float = 0.1  # bending length (m): longer = stiffer
    volume: float = 0.006  # extra distance of outer guide layers from the skin (m)
    asymmetry: float = 0.0  # global sideways combing (-1..1)
    n_guides: int = 300
    # tied-up styles (TIED_STYLES; length_*_cm is then the length past the tie)
    tie_elevation: float = 0.3  # tie direction from the head centre: elevation above horizontal (rad)
    tie_azimuth: float = 0.0  # ... azimuth from straight back (-z), + toward +x (rad); twin braids: +-
    tie_radius: float = 0.01  # radius of the gathered bundle at the tie (m)
    tail_spread: float = 0.6  # relative growth of the ponytail's radius toward the tips
    bun_radius: float = 0.03  # outer radius of the bun's coil (m)
    n_braids: int = 1  # 1 (down the back) or 2 (behind the ears)
    braid_period: float = 0.05  # braid length of one full three-strand cycle (m)
    braid_width: float = 0.01  # half-width of the braid's figure-eight (m)
    braid_end_cm: float = 5.0  # loose end below the braid (cm)

    def __post_init__(self):
        if self.style not in STYLES:
            raise ValueError(f"StyleParams: unknown style {self.style!r}; choose from {STYLES}")
        if self.parting not in PARTINGS:
            raise ValueError(f"StyleParams: parting must be one of {PARTINGS}, got {self.parting!r}")
        for name in ("length_min_cm", "length_max_cm", "bangs_length_cm", "curl_period",
                     "wave_period", "stiffness"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"StyleParams: {name} must be a positive number, got {v!r}")
        if self.length_min_cm > self.length_max_cm:
            raise ValueError("StyleParams: length_min_cm must not exceed length_max_cm")
        if self.length_max_cm > 200:
            raise ValueError(f"StyleParams: length_max_cm {self.length_max_cm} exceeds 200 cm")
        for name in ("length_noise", "nape_taper", "lift", "clump_strength", "flyaway_fraction",
                     "comb_side", "comb_back", "comb_forward"):
            v = getattr(self, name)
            if not (np.isfinite(v) and 0.0 <= v <= 1.0):
                raise ValueError(f"StyleParams: {name} must be in [0, 1], got {v!r}")
        for name in ("curl_radius", "wave_amplitude", "frizz", "volume", "gravity",
                     "comb_length", "curl_onset", "curl_growth", "clump_power", "length_jitter"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"StyleParams: {name} must be a non-negative number, got {v!r}")
        if self.curl_radius > 0.05 or self.wave_amplitude > 0.05 or self.frizz > 0.02:
            raise ValueError("StyleParams: curl_radius / wave_amplitude (<= 5 cm) or frizz (<= 2 cm) too large")
        if self.length_jitter > 0.5:
            raise ValueError(f"StyleParams: length_jitter must be <= 0.5, got {self.length_jitter}")
        if not (-1 <= self.asymmetry <= 1 and -1 <= self.bangs_sweep <= 1):
            raise ValueError("StyleParams: asymmetry and bangs_sweep must be in [-1, 1]")
        if not (1 <= int(self.n_guides) <= 5000 and 1 <= int(self.clump_count) <= 20000):
            raise ValueError("StyleParams: n_guides must be in [1, 5000], clump_count in [1, 20000]")
        if abs(self.parting_x) > 0.07:
            raise ValueError(f"StyleParams: |parting_x| must be <= 0.07 m, got {self.parting_x}")
        for name, lo, hi in (("tie_elevation", -0.6, 1.5), ("tie_azimuth", -1.6, 1.6),
                             ("tie_radius", 0.003, 0.03), ("tail_spread", 0.0, 3.0),
                             ("bun_radius", 0.015, 0.07), ("braid_period", 0.015, 0.12),
                             ("braid_width", 0.004, 0.03), ("braid_end_cm", 0.0, 30.0)):
            v = getattr(self, name)
            if not (np.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"StyleParams: {name} must be in [{lo}, {hi}], got {v!r}")
        if int(self.n_braids) not in (1, 2):
            raise ValueError(f"StyleParams: n_braids must be 1 or 2, got {self.n_braids!r}")


# ---------------------------------------------------------------------- parameter families
def sample_params(style: str, rng: np.random.Generator) -> StyleParams:
    """Draw the continuous parameters of one ``style`` hairstyle from ``rng``."""
    if style not in STYLES:
        raise ValueError(f"sample_params: unknown style {style!r}; choose from {STYLES}")
    u = rng.uniform

    def parting(options=("side", "centre"), p=None):
        kind = str(rng.choice(options, p=p))
        if kind == "side":
            x = float(rng.choice([-1.0, 1.0]) * u(0.02, 0.05))
        elif kind == "centre":
            x = float(u(-0.006, 0.006))
        else:
            x = 0.0
        return kind, x

    common = dict(style=style, asymmetry=float(u(-0.25, 0.25)), flyaway_fraction=float(u(0.0, 0.03)))
    if style == "buzz":
        lo = u(0.5, 1.2)
        kind, px = parting(("none",))
        return StyleParams(length_min_cm=lo, length_max_cm=min(lo + u(0.3, 1.0), 2.0), length_noise=u(0.1, 0.3),
                           nape_taper=u(0.2, 0.6), parting=kind, parting_x=px, comb_side=0.0,
                           comb_back=u(0.2, 0.6), comb_forward=u(0.0, 0.6), comb_length=0.05, lift=u(0.3, 0.7),
                           clump_strength=u(0.0, 0.15), frizz=u(0.0003, 0.001), gravity=u(15, 30),
                           stiffness=u(0.06, 0.1), volume=u(0.0, 0.002), n_guides=250, **common)
    if style == "short":
        lo = u(3.0, 5.5)
        kind, px = parting(("none", "side"), p=(0.5, 0.5))
        return StyleParams(length_min_cm=lo, length_max_cm=min(lo + u(2.0, 5.0), 10.0), length_noise=u(0.2, 0.5),
                           nape_taper=u(0.3, 0.8), parting=kind, parting_x=px, comb_side=u(0.4, 0.9),
                           comb_back=u(0.3, 0.8), comb_forward=u(0.0, 0.5) if kind == "none" else 0.0,
                           comb_length=u(0.03, 0.06), lift=u(0.15, 0.5), bangs=bool(rng.random() < 0.25),
                           bangs_length_cm=u(3.0, 7.0), bangs_width=u(0.4, 0.8), bangs_sweep=u(-0.6, 0.6),
                           wave_amplitude=u(0.0, 0.004), wave_period=u(0.03, 0.06),
                           curl_radius=u(0.003, 0.006) if rng.random() < 0.15 else 0.0, curl_period=u(0.015, 0.025),
                           clump_strength=u(0.2, 0.5), clump_count=int(rng.integers(200, 500)),
                           frizz=u(0.0005, 0.002), gravity=u(20, 40), stiffness=u(0.06, 0.1),
                           volume=u(0.002, 0.008), **common)
    if style == "bob":
        kind, px = parting()
        return StyleParams(length_min_cm=u(14.0, 17.0), length_max_cm=u(19.0, 22.0), length_noise=u(0.1, 0.3),
                           length_jitter=u(0.02, 0.06), parting=kind, parting_x=px, comb_side=u(0.5, 1.0),
                           comb_back=u(0.0, 0.3), comb_length=u(0.04, 0.08), lift=u(0.1, 0.3),
                           bangs=bool(rng.random() < 0.5), bangs_length_cm=u(7.0, 12.0), bangs_width=u(0.5, 0.8),
                           bangs_sweep=u(-0.4, 0.4), cut_y=u(1.57, 1.64), cut_tilt=u(-0.3, 0.5),
                           wave_amplitude=u(0.0, 0.006) if rng.random() < 0.4 else 0.0, wave_period=u(0.05, 0.1),
                           clump_strength=u(0.2, 0.5), clump_count=int(rng.integers(200, 400)),
                           frizz=u(0.0005, 0.0015), gravity=u(30, 60), stiffness=u(0.08, 0.12),
                           volume=u(0.004, 0.012), **common)
    if style == "shoulder":
        kind, px = parting(("side", "centre", "none"), p=(0.45, 0.4, 0.15))
        return StyleParams(length_min_cm=u(20.0, 25.0), length_max_cm=u(28.0, 35.0), length_noise=u(0.2, 0.4),
                           parting=kind, parting_x=px, comb_side=u(0.5, 1.0), comb_back=u(0.1, 0.6),
                           comb_length=u(0.04, 0.08), lift=u(0.1, 0.3), bangs=bool(rng.random() < 0.3),
                           bangs_length_cm=u(8.0, 14.0), bangs_width=u(0.5, 0.8), bangs_sweep=u(-0.5, 0.5),
                           wave_amplitude=u(0.0, 0.01) if rng.random() < 0.5 else 0.0, wave_period=u(0.06, 0.12),
                           clump_strength=u(0.2, 0.6), clump_count=int(rng.integers(150, 400)),
                           frizz=u(0.0005, 0.002), gravity=u(40, 80), stiffness=u(0.08, 0.12),
                           volume=u(0.004, 0.012), **common)
    if style in ("long_straight", "long_wavy"):
        kind, px = parting(("side", "centre", "none"), p=(0.45, 0.4, 0.15))
        wavy = style == "long_wavy"
        return StyleParams(length_min_cm=u(35.0, 45.0), length_max_cm=u(50.0, 70.0), length_noise=u(0.2, 0.4),
                           parting=kind, parting_x=px, comb_side=u(0.5, 1.0), comb_back=u(0.2, 0.7),
                           comb_length=u(0.04, 0.08), lift=u(0.05, 0.25), bangs=bool(rng.random() < 0.3),
                           bangs_length_cm=u(8.0, 16.0), bangs_width=u(0.5, 0.8), bangs_sweep=u(-0.5, 0.5),
                           wave_amplitude=u(0.01, 0.025) if wavy else u(0.0, 0.002),
                           wave_period=u(0.06, 0.12) if wavy else u(0.1, 0.2),
                           clump_strength=u(0.3, 0.7) if wavy else u(0.2, 0.5), clump_count=int(rng.integers(150, 350)),
                           frizz=u(0.001, 0.003) if wavy else u(0.0005, 0.0015), gravity=u(60, 120),
                           stiffness=u(0.08, 0.12), volume=u(0.006, 0.016) if wavy else u(0.003, 0.01), **common)
    if style in TIED_STYLES:
        return _sample_tied(style, rng, common)
    if style == "coily":
        kind, px = parting(("none", "side", "centre"), p=(0.7, 0.15, 0.15))
        return StyleParams(length_min_cm=u(14.0, 20.0), length_max_cm=u(25.0, 40.0), length_noise=u(0.2, 0.4),
                           parting=kind, parting_x=px, comb_side=u(0.0, 0.3), comb_back=u(0.0, 0.3),
                           comb_length=u(0.02, 0.04), lift=u(0.6, 0.9), curl_radius=u(0.0025, 0.005),
                           curl_period=u(0.006, 0.011), curl_onset=u(0.003, 0.01), curl_growth=u(0.2, 0.6),
                           clump_strength=u(0.2, 0.5), clump_count=int(rng.integers(600, 1500)),
                           clump_power=u(0.5, 1.0), frizz=u(0.001, 0.003), gravity=u(3.0, 10.0),
                           stiffness=u(0.15, 0.25), volume=u(0.03, 0.06), **common)
    if style == "long_curly":
        kind, px = parting(("side", "centre", "none"), p=(0.4, 0.4, 0.2))
        return StyleParams(length_min_cm=u(55.0, 65.0), length_max_cm=u(75.0, 95.0), length_noise=u(0.2, 0.4),
                           parting=kind, parting_x=px, comb_side=u(0.4, 0.9), comb_back=u(0.2, 0.6),
                           comb_length=u(0.04, 0.08), lift=u(0.1, 0.3), bangs=bool(rng.random() < 0.15),
                           bangs_length_cm=u(10.0, 16.0), bangs_width=u(0.5, 0.8), bangs_sweep=u(-0.5, 0.5),
                           curl_radius=u(0.005, 0.011), curl_period=u(0.035, 0.06), curl_onset=u(0.04, 0.1),
                           curl_growth=u(0.3, 0.8), clump_strength=u(0.4, 0.7),
                           clump_count=int(rng.integers(200, 450)), clump_power=u(0.7, 1.2),
                           frizz=u(0.001, 0.003), gravity=u(60, 120), stiffness=u(0.08, 0.12),
                           volume=u(0.01, 0.025), **common)
    # curly
    kind, px = parting(("none", "side", "centre"), p=(0.5, 0.25, 0.25))
    return StyleParams(length_min_cm=u(15.0, 25.0), length_max_cm=u(30.0, 50.0), length_noise=u(0.2, 0.4),
                       parting=kind, parting_x=px, comb_side=u(0.2, 0.6), comb_back=u(0.1, 0.5),
                       comb_length=u(0.03, 0.05), lift=u(0.3, 0.6), bangs=bool(rng.random() < 0.2),
                       bangs_length_cm=u(8.0, 14.0), bangs_width=u(0.5, 0.8), bangs_sweep=u(-0.5, 0.5),
                       curl_radius=u(0.006, 0.018), curl_period=u(0.015, 0.035), curl_onset=u(0.01, 0.04),
                       curl_growth=u(0.3, 1.0), clump_strength=u(0.4, 0.8), clump_count=int(rng.integers(250, 600)),
                       clump_power=u(0.5, 1.0), frizz=u(0.001, 0.004), gravity=u(15, 40), stiffness=u(0.1, 0.16),
                       volume=u(0.01, 0.03), **common)


def _sample_tied(style: str, rng: np.random.Generator, common: dict) -> StyleParams:
    """Parameters of the tied-up families (TIED_STYLES); ``common`` as in sample_params."""
    u = rng.uniform
    hair = dict(length_noise=u(0.2, 0.4), length_jitter=u(0.03, 0.1), parting="none", parting_x=0.0,
                frizz=u(0.0005, 0.0015), clump_strength=0.0, stiffness=u(0.08, 0.14), **common)
    if style == "ponytail":
        lo = u(20.0, 35.0)
        return StyleParams(length_min_cm=lo, length_max_cm=lo + u(8.0, 20.0), tie_elevation=u(-0.35, 0.9),
                           tie_azimuth=u(-0.15, 0.15), tie_radius=u(0.008, 0.014), tail_spread=u(0.3, 1.5),
                           wave_amplitude=u(0.0, 0.008) if rng.random() < 0.4 else 0.0,
                           wave_period=u(0.05, 0.1), gravity=u(20, 60), **hair)
    if style == "bun":
        lo = u(20.0, 30.0)
        return StyleParams(length_min_cm=lo, length_max_cm=lo + u(8.0, 15.0), tie_elevation=u(0.1, 1.2),
                           tie_azimuth=u(-0.15, 0.15), tie_radius=u(0.007, 0.011), bun_radius=u(0.025, 0.04),
                           **hair)
    n = 1 if rng.random() < 0.5 else 2
    lo = u(30.0, 40.0)
    return StyleParams(length_min_cm=lo, length_max_cm=lo + u(10.0, 20.0), n_braids=n,
                       tie_elevation=u(-0.4, 0.15) if n == 1 else u(-0.45, -0.1),
                       tie_azimuth=u(-0.1, 0.1) if n == 1 else u(0.9, 1.15),
                       tie_radius=u(0.008, 0.012), braid_period=u(0.045, 0.065), braid_width=u(0.008, 0.012),
                       braid_end_cm=u(3.0, 8.0), gravity=u(60, 120), **hair)


# ---------------------------------------------------------------------- fields on the scalp
def _comb(p: np.ndarray, side: np.ndarray, bang: np.ndarray, prm: StyleParams, geo: Geometry) -> np.ndarray:
    """Unit combing directions (N, 3) tangent to the head at points ``p`` for strands on
    parting side ``side`` (N,) (+-1, 0 without a parting) and the bangs mask (N,)."""
    q = p - geo.center
    out = unit(q)
    t = np.zeros_like(p)
    t[:, 1] = -(1.0 - 0.6 * prm.comb_back)
    t[:, 2] = -prm.comb_back
    t[:, 0] = 0.5 * prm.asymmetry
    if prm.parting != "none":
        # the parting runs from the forehead to the crown; behind it hair just falls
        front = ops.smoothstep((q[:, 2] + 0.07) / 0.05)
        t[:, 0] += 1.5 * prm.comb_side * side * front
    if prm.comb_forward > 0:
        crown = np.array([0.0, 0.075, -0.06])
        t += prm.comb_forward * 1.5 * unit(q - crown)
    if bang.any():
        b = np.zeros((int(bang.sum()), 3))
        b[:, 0] = prm.bangs_sweep
        b[:, 1] = -0.5
        b[:, 2] = 1.0
        t[bang] = b
    t = t - np.sum(t * out, axis=1, keepdims=True) * out
    weak = np.linalg.norm(t, axis=1) < 1e-6
    if weak.any():
        d = np.array([0.0, -1.0, 0.0]) - out[weak][:, 1:2] * out[weak]
        t[weak] = d + 1e-3 * out[weak]
    return unit(t)


# ---------------------------------------------------------------------- guides
def _grow_guides(roots, normals, length, side, bang, face_side, offset, prm: StyleParams,
                 geo: Geometry, n_seg: int) -> np.ndarray:
    """Follow-the-leader growth of guide strands -> curves (G, n_seg+1, 3) covering
    ``_GUIDE_EXTEND * length`` (gravity acts on the weight of ``length``)."""
    G = len(roots)
    seg = _GUIDE_EXTEND * length / n_seg
    x = roots.astype(np.float64).copy()
    comb0 = _comb(x, side, bang, prm, geo)
    d = unit(prm.lift * normals + (1.0 - prm.lift) * comb0)
    down = np.array([0.0, -1.0, 0.0])
    out = np.empty((G, n_seg + 1, 3))
    out[:, 0] = x
    for k in range(n_seg):
        s = k * seg
        beta = 0.35 * np.exp(-s / max(prm.comb_length, 1e-4))
        if beta.max() > 1e-3:
            d = unit(d + beta[:, None] * _comb(x, side, bang, prm, geo))
        rem = np.maximum(length - s, 0.0)
        kappa = np.minimum(prm.gravity * (rem / prm.stiffness) ** 2, 400.0)
        cos_t = np.clip(d @ down, -1.0, 1.0)
        theta = np.arccos(cos_t)
        a = np.minimum(kappa * seg, theta)
        gp = down[None, :] - cos_t[:, None] * d
        gn = np.linalg.norm(gp, axis=1, keepdims=True)
        gp = np.where(gn > 1e-9, gp / np.maximum(gn, 1e-12), 0.0)
        d = unit(np.cos(a)[:, None] * d + np.sin(a)[:, None] * gp)
        xn = x + seg[:, None] * d
        for _ in range(2):
            xn = collide(xn, offset, face_side, geo).astype(np.float64)
            xn = x + seg[:, None] * unit(xn - x)
        d = unit(xn - x)
        x = xn
        out[:, k + 1] = x
    return out


# ---------------------------------------------------------------------- main entry points
def generate_from_params(params: StyleParams, seed: int = 0, n_strands: int = 10000,
                         points_per_strand: int = 100) -> Strands:
    """Strands (``n_strands`` x ``points_per_strand``, world metres, root first, equal
    spacing) of the hairstyle ``params``; ``seed`` drives every random choice.

    The stages of the module docstring, one function each, in the order they draw from
    the one random generator."""
    if not isinstance(params, StyleParams):
        raise TypeError(f"generate_from_params: params must be StyleParams, got {type(params).__name__}")
    n_strands, pps = int(n_strands), int(points_per_strand)
    if not 1 <= n_strands <= _MAX_STRANDS:
        raise ValueError(f"n_strands must be in [1, {_MAX_STRANDS}], got {n_strands}")
    if not 2 <= pps <= _MAX_POINTS:
        raise ValueError(f"points_per_strand must be in [2, {_MAX_POINTS}], got {pps}")
    prm = params
    if prm.style in TIED_STYLES:
        return generate_tied(prm, seed, n_strands, pps)
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 7])
    geo = geometry()
    roots, normals = scalp_roots(n_strands)
    reg = _regions(prm, roots, geo)
    drape = _drape_lengths(prm, roots, reg.bang, geo, rng)
    curves = _children(prm, roots, normals, drape, reg, geo, rng, pps)
    arc, tt = _arc_fraction(curves)  # of the blended children: every later stage's parameter
    clumps = _clumps(prm, roots, reg.label, rng)
    curves = _curl_and_waves(prm, curves, normals, arc, tt, clumps, rng)
    curves = _clump_pull(prm, curves, tt, clumps, rng)
    curves = _frizz(prm, curves, arc, tt, rng)
    # final collision (roots stay on the scalp), smoothing out the kinks it makes
    curves = final_collision(curves, reg.face_side, geo)
    return _cut(prm, curves, reg.bang, geo, rng, pps)


@dataclass(frozen=True)
class _Regions:
    """Per-strand regions (S,): parting side (+-1, 0 without a parting), the bangs patch,
    the guide-sharing label, and the side of the face the strand keeps to (+-1)."""

    side: np.ndarray
    bang: np.ndarray
    label: np.ndarray
    face_side: np.ndarray


def _regions(prm: StyleParams, roots: np.ndarray, geo: Geometry) -> _Regions:
    """Parting side and bangs patch of every root (S, 3); strands only borrow shape from
    guides of their own region (``label``)."""
    S = len(roots)
    q = roots - geo.center
    if prm.parting == "none":
        side = np.zeros(S)
    else:
        side = np.where(roots[:, 0] >= geo.cx + prm.parting_x, 1.0, -1.0)
    u_az, _ = bust.scalp_param(roots)
    bang = np.zeros(S, bool)
    if prm.bangs:
        bang = (np.abs(u_az) < prm.bangs_width) & (roots[:, 1] < geo.front_hairline_y + 0.04) & (q[:, 2] > 0.03)
    label = (side > 0).astype(np.int64) + 2 * bang
    # the side of the face every strand keeps to
    face_side = np.where(roots[:, 0] >= geo.cx, 1.0, -1.0)
    if prm.parting != "none":
        face_side = side.copy()
    if prm.bangs and prm.bangs_sweep != 0:
        face_side[bang] = np.sign(prm.bangs_sweep)
    return _Regions(side, bang, label, face_side)


def _drape_lengths(prm: StyleParams, roots: np.ndarray, bang: np.ndarray, geo: Geometry,
                   rng: np.random.Generator) -> np.ndarray:
    """Drape length (S,) (m) of every strand: its length (smooth spatial variation, nape
    taper, the bangs' own length) shortened by the helix of its curl."""
    dirs = unit(roots - geo.center)
    t = np.clip(0.5 + 0.5 * prm.length_noise * smooth_noise(dirs, rng), 0.0, 1.0)
    length = 0.01 * (prm.length_min_cm + (prm.length_max_cm - prm.length_min_cm) * t)
    height = np.clip((roots[:, 1] - 1.66) / (1.82 - 1.66), 0.0, 1.0)
    length *= 1.0 - 0.6 * prm.nape_taper * (1.0 - height)
    length[bang] = 0.01 * prm.bangs_length_cm * (1.0 + 0.15 * smooth_noise(dirs[bang], rng)) if bang.any() else 0.0
    # curls shorten the drape: the centre line of a helix is shorter than the strand
    helix = np.sqrt(1.0 + (2 * np.pi * prm.curl_radius * (1 + 0.5 * prm.curl_growth) / prm.curl_period) ** 2)
    return length / helix


def _children(prm: StyleParams, roots: np.ndarray, normals: np.ndarray, drape: np.ndarray, reg: _Regions,
              geo: Geometry, rng: np.random.Generator, pps: int) -> np.ndarray:
    """Guides grown on a farthest-point subset of the roots (every region gets a few),
    then every strand as the root-relative blend of its 4 nearest guides of its region,
    sampled at its own arc length (guides grow ``_GUIDE_EXTEND`` x longer for this)
    -> curves (S, M, 3) float32."""
    S = len(roots)
    label = reg.label
    G = min(int(prm.n_guides), S)
    top = int(np.argmax(roots[:, 1]))
    gidx = ops.farthest_point_sampling(roots, G, start=top)
    for lab in np.unique(label):  # every region gets at least a few guides
        have = np.count_nonzero(label[gidx] == lab)
        if have < 3:
            cand = np.nonzero(label == lab)[0]
            extra = cand[ops.farthest_point_sampling(roots[cand], min(3, len(cand)))]
            gidx = np.unique(np.concatenate([gidx, extra]))
    g_off = _BASE_OFFSET + prm.volume * np.sqrt(rng.random(len(gidx)))
    n_seg = 64 if drape.max() > 0.12 else 32
    guides = _grow_guides(roots[gidx], normals[gidx], drape[gidx], reg.side[gidx], reg.bang[gidx],
                          reg.face_side[gidx], g_off, prm, geo, n_seg)

    M_base = 32 if drape.max() < 0.06 else max(64, min(pps, 128))
    M = int(np.clip(max(M_base, int(np.ceil(drape.max() / prm.curl_period * 10)) if prm.curl_radius > 0 else 0),
                    2, 300))
    idx, w = ops.nearest_weighted(roots, roots[gidx], 4, label, label[gidx])
    rel = np.ascontiguousarray((guides - guides[:, :1]).astype(np.float32))  # (G, n_seg+1, 3)
    seg_g = _GUIDE_EXTEND * drape[gidx] / n_seg
    scale = (drape[:, None] / seg_g[idx]).astype(np.float32)  # (S, k) guide points per unit t
    return blend_guides(roots.astype(np.float32), rel, idx, w, scale, M).numpy()


@dataclass(frozen=True)
class _Clumps:
    """Clump centre strands ``centre`` (C,), every strand's clump ``of`` (S,), and the
    per-clump curl phase and frame rotation (C,) (radians)."""

    centre: np.ndarray
    of: np.ndarray
    phase: np.ndarray
    rot: np.ndarray


def _clumps(prm: StyleParams, roots: np.ndarray, label: np.ndarray, rng: np.random.Generator) -> _Clumps:
    """Clump centres (farthest-point subset of the roots) and every strand's nearest one
    of its region."""
    S = len(roots)
    C = min(int(prm.clump_count), S)
    cidx = ops.farthest_point_sampling(roots, C, start=int(rng.integers(S)))
    cl_of, _ = ops.nearest_weighted(roots, roots[cidx], 1, label, label[cidx])
    cl_of = cl_of[:, 0]
    clump_phase = rng.uniform(0, 2 * np.pi, C)
    clump_rot = rng.uniform(0, 2 * np.pi, C)
    return _Clumps(cidx, cl_of, clump_phase, clump_rot)


def _arc_fraction(curves: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Arc length (S, M) along the curves and its fraction of each strand's total (0..1)."""
    arc = ops.arc_lengths(curves)  # (S, M)
    total = np.maximum(arc[:, -1], 1e-6)
    return arc, arc / total[:, None]


def _curl_and_waves(prm: StyleParams, curves: np.ndarray, normals: np.ndarray, arc: np.ndarray, tt: np.ndarray,
                    clumps: _Clumps, rng: np.random.Generator) -> np.ndarray:
    """Curl (a helix about the strand whose radius ramps up toward the tip) and waves, in a
    twist-free frame along each strand, with per-clump periods and phases; ``arc``, ``tt``
    (S, M): arc length and its fraction along the uncurled strands."""
    if not (prm.curl_radius > 0 or prm.wave_amplitude > 0):
        return curves
    S, C, cl_of = len(curves), len(clumps.centre), clumps.of
    _, N, B = ops.transport_frames(curves, normals)
    rot = (clumps.rot[cl_of] + rng.normal(0, 0.3, S))[:, None]
    if prm.curl_radius > 0:
        period = prm.curl_period * np.exp(rng.normal(0, 0.08, C))[cl_of][:, None]
        radius = prm.curl_radius * np.exp(rng.normal(0, 0.15, C))[cl_of][:, None]
        r = radius * ops.smoothstep(arc / max(prm.curl_onset, 1e-4)) * (1 + prm.curl_growth * tt)
        phi = 2 * np.pi * arc / period + clumps.phase[cl_of][:, None] + rng.normal(0, 0.4, S)[:, None] + rot
        curves = curves + (r * np.cos(phi))[..., None] * N + (r * np.sin(phi))[..., None] * B
    if prm.wave_amplitude > 0:
        per = prm.wave_period * np.exp(rng.normal(0, 0.1, C))[cl_of][:, None]
        amp = prm.wave_amplitude * np.exp(rng.normal(0, 0.2, C))[cl_of][:, None]
        a = amp * ops.smoothstep(arc / 0.05)
        phi = 2 * np.pi * arc / per + clumps.phase[cl_of][:, None] + rng.normal(0, 0.3, S)[:, None]
        lat = np.cos(rot)[..., None] * N + np.sin(rot)[..., None] * B
        curves = curves + (a * np.sin(phi))[..., None] * lat
    return curves.astype(np.float32)


def _clump_pull(prm: StyleParams, curves: np.ndarray, tt: np.ndarray, clumps: _Clumps,
                rng: np.random.Generator) -> np.ndarray:
    """Every strand pulled toward its clump's centre strand, more toward the tip (``tt``)."""
    if not prm.clump_strength > 0:
        return curves
    cs = clumps.centre[clumps.of]
    pull = prm.clump_strength * np.clip(rng.normal(1.0, 0.2, len(curves)), 0.3, 1.5)[:, None] * tt ** prm.clump_power
    return curves + pull[..., None].astype(np.float32) * (curves[cs] - curves)


def _frizz(prm: StyleParams, curves: np.ndarray, arc: np.ndarray, tt: np.ndarray,
           rng: np.random.Generator) -> np.ndarray:
    """Smooth per-strand noise along ``arc`` growing toward the tip (``tt``), stronger on
    fly-aways."""
    if not (prm.frizz > 0 or prm.flyaway_fraction > 0):
        return curves
    S = len(curves)
    amp = np.full(S, prm.frizz)
    fly = rng.random(S) < prm.flyaway_fraction
    amp[fly] = amp[fly] * 4.0 + 0.004
    noise = np.zeros_like(curves)
    for _ in range(3):
        freq = rng.uniform(1 / 0.08, 1 / 0.02, S)[:, None]
        ph = rng.uniform(0, 2 * np.pi, S)[:, None]
        vec = rng.normal(size=(S, 3)).astype(np.float32) / np.sqrt(3.0)
        noise += np.sin(2 * np.pi * freq * arc + ph)[..., None].astype(np.float32) * vec[:, None, :]
    return curves + (amp[:, None] * tt ** 1.5)[..., None].astype(np.float32) * noise


def _cut(prm: StyleParams, curves: np.ndarray, bang: np.ndarray, geo: Geometry, rng: np.random.Generator,
         pps: int) -> Strands:
    """Cut at the strand's own length (jittered), the bob line, the bust and the grid box,
    then resample to ``pps`` equally spaced points."""
    inside = inside_bust(curves)
    arc = ops.arc_lengths(curves)
    keep = arc[:, -1] * (1.0 - prm.length_jitter * rng.random(len(curves)))
    if prm.cut_y > 0:
        cut = prm.cut_y - prm.cut_tilt * (curves[..., 2] - geo.center[2])
        below = (curves[..., 1] < cut) & ~bang[:, None]
        keep = np.minimum(keep, ops.first_crossing_arc(curves, arc, below))
    keep = np.minimum(keep, ops.first_crossing_arc(curves, arc, inside))
    keep = np.minimum(keep, ops.first_crossing_arc(curves, arc, ops.outside_box(curves, geo.lo, geo.hi)))
    return resample_outside(curves, keep, pps)


def generate(style: Optional[str] = None, seed: int = 0, n_strands: int = 10000,
             points_per_strand: int = 100, **overrides) -> Strands:
    """One procedural hairstyle as ``Strands`` (``n_strands`` x ``points_per_strand``).

    ``style`` is one of :data:`STYLES` (``None`` picks one of :data:`BASE_STYLES` from
    ``seed``); parameters are
    drawn by :func:`sample_params` from ``seed`` and any ``StyleParams`` field can be
    fixed by keyword (``generate("bob", 3, bangs=True)``)."""
    rng = np.random.default_rng(int(seed) & 0xFFFFFFFF)
    if style is None:
        style = BASE_STYLES[int(rng.integers(len(BASE_STYLES)))]
    params = sample_params(style, rng)
    if overrides:
        names = {f.name for f in dataclasses.fields(StyleParams)}
        unknown = sorted(set(overrides) - names)
        if unknown:
            raise ValueError(f"generate: unknown StyleParams field(s) {unknown}")
        if "style" in overrides:
            raise ValueError("generate: pass the style as the first argument, not as an override")
        params = dataclasses.replace(params, **overrides)
    return generate_from_params(params, seed, n_strands, points_per_strand)
