"""Photo-like renders of synthetic hair: the RGB picture the photo pipeline would see.

:func:`photo_render` composes, in the grid's front-view image frame (uint8 sRGB, as a
warped photo in :func:`pipeline.photo.preprocess.preprocess`):

1. hair: two strand renders of :func:`kernels.raster.rasterize_strands` with the same
   z-buffer (hidden behind the bust) split the strand shading into its Kajiya-Kay
   diffuse part ``albedo * (ambient + k_d sin(T, L)) * ao`` and its specular part
   ``k_s sin(T, H)^p * ao`` (3-D strand tangent ``T``, light ``L``, half vector ``H``);
   hair colour = ``hair_rgb * diffuse + spec_rgb * specular`` (the highlight keeps the
   light's colour, slightly tinted by the hair's);
2. skin: the bust's Lambert shading (:func:`kernels.raster.shade_mesh`) times a skin tone,
   where the bust is seen and no hair covers it;
3. background: a linear gradient between two colours at a random angle plus smooth
   blotches, everywhere else;
4. sensor: a little Gaussian blur and noise, then sRGB encoding.

Appearance (hair colour and darkness, specular strength and sharpness, skin tone,
background, noise) is drawn per sample by :func:`draw_appearance` from the seed. With
``render="photo"`` :func:`pipeline.data.dataset.build_sample` filters the Gabor map on
this picture (as for photos: hair edges against skin and background) and takes the
luminance input from it with :func:`pipeline.photo.preprocess.luminance_map`.
"""
from __future__ import annotations

import functools
from typing import Dict, Optional

import numpy as np

from kernels.grid import HairGrid

#: hair base colours (linear RGB, albedo) and how often each is drawn
#: (levels set so the hair's median gray over the drawn appearances is near that of the
#: Figaro1k train photos' hair, 0.33: ``bench/bench_render_vs_photos.py --photos .../train``)
HAIR_PALETTE = {"black": ((0.060, 0.048, 0.040), 0.30), "dark_brown": ((0.170, 0.105, 0.066), 0.25),
                "brown": ((0.380, 0.230, 0.125), 0.18), "auburn": ((0.560, 0.240, 0.110), 0.07),
                "blonde": ((0.850, 0.650, 0.400), 0.12), "grey": ((0.650, 0.640, 0.630), 0.08)}
#: skin tones (linear RGB albedo), drawn uniformly between neighbours
SKIN_TONES = ((0.80, 0.58, 0.46), (0.66, 0.45, 0.33), (0.45, 0.28, 0.18), (0.22, 0.13, 0.08))


def draw_appearance(seed: int) -> Dict:
    """Random appearance of one sample (JSON-able dict): ``hair`` (palette name),
    ``hair_rgb`` (3,), ``k_diffuse``, ``ambient``, ``k_specular``, ``shininess``,
    ``albedo_var``, ``skin_rgb`` (3,), ``background`` ((3,), (3,) colours), ``bg_angle``
    (rad), ``blotch``, ``blur_px``, ``noise`` (sigma, 0..1 units)."""
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 0xC010])
    names = list(HAIR_PALETTE)
    p = np.array([HAIR_PALETTE[n][1] for n in names])
    name = names[int(rng.choice(len(names), p=p / p.sum()))]
    base = np.asarray(HAIR_PALETTE[name][0]) * np.exp(rng.normal(0.0, 0.3)) * np.exp(rng.normal(0.0, 0.05, 3))
    t = rng.uniform(0.0, len(SKIN_TONES) - 1)
    i = min(int(t), len(SKIN_TONES) - 2)
    skin = (1 - (t - i)) * np.asarray(SKIN_TONES[i]) + (t - i) * np.asarray(SKIN_TONES[i + 1])
    bg = [rng.uniform(0.01, 0.6) * np.exp(rng.normal(0.0, 0.15, 3)) for _ in range(2)]
    return {"hair": name, "hair_rgb": [float(x) for x in np.clip(base, 0.005, 0.9)],
            "k_diffuse": float(rng.uniform(0.7, 1.0)), "ambient": float(rng.uniform(0.25, 0.45)),
            "k_specular": float(rng.uniform(0.08, 0.35)), "shininess": float(rng.uniform(20.0, 120.0)),
            "albedo_var": float(rng.uniform(0.1, 0.4)),
            "skin_rgb": [float(x) for x in skin * np.exp(rng.normal(0.0, 0.05, 3))],
            "background": [[float(x) for x in np.clip(c, 0.0, 1.0)] for c in bg],
            "bg_angle": float(rng.uniform(0.0, 2 * np.pi)), "blotch": float(rng.uniform(0.0, 0.08)),
            "blur_px": float(rng.uniform(0.0, 0.8)), "noise": float(rng.uniform(0.0, 0.015))}


@functools.lru_cache(maxsize=4)
def _bust_view(size: int, grid: HairGrid):
    from kernels.raster import render_mesh_depth
    from pipeline.data.bust import bust_warp_mesh

    depth, mask, normal = render_mesh_depth(bust_warp_mesh("cpu"), grid, size)
    return depth, mask, normal


def _background(size: int, app: Dict, rng: np.random.Generator) -> np.ndarray:
    import cv2

    yy, xx = (np.mgrid[0:size, 0:size].astype(np.float32) + 0.5) / size - 0.5
    a = app["bg_angle"]
    t = np.clip(0.5 + np.cos(a) * xx + np.sin(a) * yy, 0.0, 1.0)[..., None]
    c0, c1 = (np.asarray(c, np.float32) for c in app["background"])
    img = (1 - t) * c0 + t * c1
    if app["blotch"] > 0:
        n = rng.normal(size=(size // 16 + 1, size // 16 + 1)).astype(np.float32)
        n = cv2.resize(n, (size, size), interpolation=cv2.INTER_CUBIC)
        img = img * (1.0 + app["blotch"] * n[..., None])
    return np.clip(img, 0.0, 1.0)


def photo_render(points, offsets, grid: HairGrid, size: int, *, seed: int = 0,
                 light_dir=None, appearance: Optional[Dict] = None):
    """Photo-like picture of strands (world ``points (P, 3)``, CSR ``offsets (S+1,)``) in
    the ``size x size`` front view of ``grid``.

    Returns ``(rgb (size, size, 3) uint8 sRGB, render)``: ``render`` is the
    :class:`kernels.raster.StrandRender` of the hair (mask, depth, dir2d, strand id, its
    diffuse luminance) with the bust as occluder. ``appearance`` defaults to
    :func:`draw_appearance` of ``seed``; ``light_dir`` to ``kernels.raster.DEFAULT_LIGHT``."""
    import cv2
    import torch

    from kernels.raster import DEFAULT_LIGHT, rasterize_strands, shade_mesh

    app = draw_appearance(seed) if appearance is None else appearance
    light = DEFAULT_LIGHT if light_dir is None else light_dir
    bdepth, bmask, bnormal = _bust_view(int(size), grid)
    common = dict(seed=seed, occluder_depth=bdepth, light_dir=light, albedo_var=app["albedo_var"])
    diff = rasterize_strands(points, offsets, grid, size, ambient=app["ambient"], k_diffuse=app["k_diffuse"],
                             k_specular=0.0, **common)
    spec = rasterize_strands(points, offsets, grid, size, ambient=0.0, k_diffuse=0.0, k_specular=1.0,
                             shininess=app["shininess"], **common)
    hair = diff.mask.cpu().numpy()
    D = diff.luminance.cpu().numpy()[..., None]
    S = spec.luminance.cpu().numpy()[..., None]
    hair_rgb = np.asarray(app["hair_rgb"], np.float32)
    spec_rgb = app["k_specular"] * (0.8 + 0.2 * hair_rgb / max(float(hair_rgb.max()), 1e-6))
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 0xC011])
    img = _background(int(size), app, rng)
    skin = shade_mesh(bnormal, bmask, light_dir=light, ambient=0.25).cpu().numpy()[..., None]
    bm = bmask.cpu().numpy() if isinstance(bmask, torch.Tensor) else np.asarray(bmask)
    img = np.where(bm[..., None], skin * np.asarray(app["skin_rgb"], np.float32), img)
    img = np.where(hair[..., None], hair_rgb * D + spec_rgb * S, img).astype(np.float32)
    if app["blur_px"] > 0.05:
        img = cv2.GaussianBlur(img, (0, 0), app["blur_px"])
    img = img + rng.normal(0.0, app["noise"], img.shape).astype(np.float32)
    srgb = np.clip(img, 0.0, 1.0) ** (1 / 2.2)
    return (srgb * 255.0 + 0.5).astype(np.uint8), diff


def luminance_from_photo(rgb: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The network's luminance input of a :func:`photo_render` picture: exactly the photo
    pipeline's (:func:`pipeline.photo.preprocess.luminance_map`; (N, N) float32 in [0, 1],
    zero off ``mask``)."""
    from pipeline.photo.preprocess import luminance_map

    return luminance_map(rgb, mask)

