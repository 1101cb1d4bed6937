"""Training samples: strands -> augmentation -> fields, 2-D maps, query points -> ``.npz``.

One sample (keys and dtypes: the sample-file table in ``docs/ARCHITECTURE.md``):
strands (procedural :func:`pipeline.data.synth.generate` or a user's strand files) ->
augmentation (horizontal flip about the bust mid-plane ``x = head_center x``, negating
the x of every vector; scale 0.95-1.05 about the head centre; rotation +-5 deg about the
vertical axis through it; then points that ended up inside the bust are pushed 0.5 mm
out) -> :func:`kernels.voxelize.voxelize` + :func:`kernels.fill.fill_holes` -> strand
renders at 256 and 512 (:func:`kernels.raster.rasterize_strands`, hair behind the bust
hidden by starting the z-buffer from the bust depth) -> undirected Gabor
orientation of the shaded 512 render pooled to 256
(:func:`pipeline.photo.orientation.pooled_orientation_map`, as for photos) ->
query points (:func:`kernels.sampling.sample_points` on the filled fields).

Determinism: sample ``k`` of a dataset with seed ``s`` uses :func:`sample_seed(s, k)`;
the same seed gives a bit-identical file content (meta holds no timings).
"""
from __future__ import annotations

import io
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, Iterable, List, Optional, Sequence, Tuple, Union

import numpy as np
import torch

from kernels.grid import HairGrid
from kernels.strands import Strands

#: 3: the Gabor map is filtered on the 512 render and pooled to 256 (2: on the 256 render)
DATASET_VERSION = 3
#: default query-point counts and the Gaussian offset (metres) of near-strand points
N_NEAR = 40000
N_UNIFORM = 10000
#: points drawn uniformly in depth along random pixel columns of the hair mask: they teach
#: the networks where the hair volume ends behind (and in front of) what the image shows
N_COLUMN = 20000
SIGMA = 0.005
FLIP_PROB = 0.5
SCALE_RANGE = (0.95, 1.05)
ROTATION_DEG = 5.0
#: ``light="random"``: the render's light direction is drawn per sample, azimuth (from +z
#: toward +x) and elevation (toward +y) uniform in these ranges, degrees; the fixed light
#: (``kernels.raster.DEFAULT_LIGHT``, azimuth 19 and elevation 30 deg) lies inside them
LIGHT_AZIMUTH_DEG = (-60.0, 60.0)
LIGHT_ELEVATION_DEG = (0.0, 60.0)
LIGHT_MODES = ("fixed", "random")
#: ``render``: "plain" (hair alone on black, as dataset version 3) or "photo" (hair colour,
#: specular highlight, the bust's skin and a background: :mod:`pipeline.data.synth_render`)
RENDER_MODES = ("plain", "photo")
#: strand file extensions ``--from-data`` picks up
STRAND_EXTS = (".data", ".hair", ".npz", ".ply", ".obj", ".abc", ".usd", ".usda", ".usdc")

SAMPLE_KEYS = ("occupancy", "orientation", "mask_256", "dir2d_256", "gabor_theta_256",
               "gabor_conf_256", "depth_256", "bust_depth_256", "luminance_512", "mask_512",
               "points", "points_occ", "points_ori", "strands_points", "strands_offsets", "meta")


def sample_seed(seed: int, k: int) -> int:
    """Seed of sample ``k`` in a dataset with ``seed``: a 31-bit hash of (seed, k)."""
    return int(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, int(k)]).generate_state(1)[0] & 0x7FFFFFFF)


# ----------------------------------------------------------------------------- augmentation
def draw_augmentation(seed: int) -> Dict:
    """Random augmentation parameters for ``seed``: ``{"flip", "scale", "rotation_deg"}``."""
    rng = np.random.default_rng([int(seed), 0xA06])
    return {"flip": bool(rng.random() < FLIP_PROB),
            "scale": float(rng.uniform(*SCALE_RANGE)),
            "rotation_deg": float(rng.uniform(-ROTATION_DEG, ROTATION_DEG))}


def draw_light(seed: int) -> Tuple[float, float, float]:
    """Unit light direction for sample ``seed`` under ``light="random"`` (world frame, toward
    the light): azimuth and elevation uniform in :data:`LIGHT_AZIMUTH_DEG` and
    :data:`LIGHT_ELEVATION_DEG`. Independent of the flip: a flipped sample is not lit from
    the mirrored side."""
    rng = np.random.default_rng([int(seed), 0x11E])
    az = np.deg2rad(rng.uniform(*LIGHT_AZIMUTH_DEG))
    el = np.deg2rad(rng.uniform(*LIGHT_ELEVATION_DEG))
    return (float(np.sin(az) * np.cos(el)), float(np.sin(el)), float(np.cos(az) * np.cos(el)))


def check_light_mode(light: str) -> str:
    """``light`` if it is one of :data:`LIGHT_MODES`, else ValueError naming them."""
    if light not in LIGHT_MODES:
        raise ValueError(f"light must be one of {', '.join(LIGHT_MODES)}, got {light!r}")
    return light


def check_render_mode(render: str) -> str:
    """``render`` if it is one of :data:`RENDER_MODES`, else ValueError naming them."""
    if render not in RENDER_MODES:
        raise ValueError(f"render must be one of {', '.join(RENDER_MODES)}, got {render!r}")
    return render


def sample_light(seed: int, light: str) -> Tuple[float, float, float]:
    """The light direction a sample of ``seed`` is rendered with: ``"fixed"`` the default
    light (unit), ``"random"`` :func:`draw_light`."""
    if check_light_mode(light) == "random":
        return draw_light(seed)
    from kernels.raster import DEFAULT_LIGHT

    v = np.asarray(DEFAULT_LIGHT, np.float64)
    return tuple(float(x) for x in v / np.linalg.norm(v))


def _check_aug(aug: Dict) -> Dict:
    out = {"flip": bool(aug.get("flip", False)), "scale": float(aug.get("scale", 1.0)),
           "rotation_deg": float(aug.get("rotation_deg", 0.0))}
    if not (np.isfinite(out["scale"]) and 0.5 <= out["scale"] <= 2.0):
        raise ValueError(f"augmentation scale must be in [0.5, 2], got {out['scale']}")
    if not (np.isfinite(out["rotation_deg"]) and abs(out["rotation_deg"]) <= 45):
        raise ValueError(f"augmentation rotation_deg must be in [-45, 45], got {out['rotation_deg']}")
    unknown = set(aug) - {"flip", "scale", "rotation_deg", "center"}
    if unknown:
        raise ValueError(f"unknown augmentation keys {sorted(unknown)}")
    return out


def apply_augmentation(strands: Strands, aug: Dict) -> Strands:
    """Flip about ``x = head_center x`` (if ``aug["flip"]``), then scale and rotate about
    the vertical axis through :func:`pipeline.data.bust.head_center` (rotation ``+`` turns +z
    toward +x); points inside the bust are pushed out to 0.5 mm."""
    from pipeline.data.bust import bust_sdf, head_center, push_outside

    aug = _check_aug(aug)
    c = head_center()
    s = strands.flipped_x(float(c[0])) if aug["flip"] else strands
    if aug["scale"] != 1.0 or aug["rotation_deg"] != 0.0:
        a = np.deg2rad(aug["rotation_deg"])
        R = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
        s = s.similarity(scale=aug["scale"], rotation=R, center=c)
        if s.num_points:
            inside = bust_sdf(s.points) < 0.0
            if inside.any():
                p = s.points.copy()
                p[inside] = push_outside(p[inside], offset=0.0005)
                s = s.with_points(p)
    return s


# ----------------------------------------------------------------------------- one sample
def _clean(strands: Strands) -> Strands:
    if not isinstance(strands, Strands):
        raise TypeError(f"build_sample needs kernels.Strands, got {type(strands).__name__}")
    strands.check_finite("build_sample strands")
    s = strands.filter_by_length(min_points=2)
    if s.num_strands == 0:
        raise ValueError("build_sample: no strand with at least 2 points")
    return s


def build_sample(strands: Strands, *, grid: Optional[HairGrid] = None, seed: int = 0,
                 augment: Union[bool, Dict] = True, n_near: int = N_NEAR,
                 n_uniform: int = N_UNIFORM, sigma: float = SIGMA, n_column: int = N_COLUMN,
                 style: Optional[str] = None,
                 source: Optional[str] = None, extra_meta: Optional[Dict] = None,
                 n_orient: int = 180, light: str = "fixed", render: str = "plain", device=None,
                 timings: Optional[Dict] = None) -> Dict[str, np.ndarray]:
    """Build one training sample (numpy arrays; keys :data:`SAMPLE_KEYS`).

    ``augment``: True (random from ``seed``), False (none) or an explicit dict
    ``{"flip": bool, "scale": float, "rotation_deg": float}``. ``sigma`` in metres.
    ``n_orient``: Gabor bank size for the undirected map. ``light``: "fixed" (every render
    lit by ``kernels.raster.DEFAULT_LIGHT``, as dataset version 3 was built) or "random"
    (:func:`draw_light`; the luminance and the Gabor map change, the fields do not).
    ``render``: "plain" (the luminance of the strand shading, Gabor map filtered on it) or
    "photo" (:func:`pipeline.data.synth_render.photo_render`: the Gabor map and the
    luminance input come from a photo-like picture through the photo pipeline's own
    functions; meta gains ``render`` and ``appearance``; fields and masks do not change).
    ``timings`` (optional dict) receives seconds per stage."""
    from kernels.fill import fill_holes
    from kernels.voxelize import voxelize
    from pipeline.photo.orientation import pooled_orientation_map

    grid = HairGrid.default() if grid is None else grid
    dev = torch.device("cpu") if device is None else torch.device(device)
    tm = timings if timings is not None else {}
    t0 = time.perf_counter()

    def lap(name):
        nonlocal t0
        t = time.perf_counter()
        tm[name] = tm.get(name, 0.0) + t - t0
        t0 = t

    light_dir = sample_light(seed, light)
    check_render_mode(render)
    strands = _clean(strands)
    if augment is True:
        aug = draw_augmentation(seed)
    elif augment is False or augment is None:
        aug = {"flip": False, "scale": 1.0, "rotation_deg": 0.0}
    else:
        aug = _check_aug(augment)
    strands = apply_augmentation(strands, aug)
    lap("augment")
    pts, off = strands.to_torch(dev)
    vf = voxelize((pts, off), grid)
    ori, occ = fill_holes(vf.orientation, vf.occupancy)
    lap("voxelize_fill")
    maps = _render_maps(pts, off, grid, seed, light_dir, render)
    lap("raster")
    theta, conf = pooled_orientation_map(maps.r512.luminance.cpu().numpy() if maps.photo is None else maps.photo,
                                         maps.mask256, maps.r512.mask.cpu().numpy(), n_orient=n_orient)
    lap("gabor")
    q_pts, q_occ, q_ori = _query_points(pts, off, grid, ori, occ, maps.mask256, n_near, n_uniform, sigma,
                                        n_column, seed)
    lap("sample_points")
    meta = _sample_meta(strands, grid, seed, aug, style=style, source=source, extra_meta=extra_meta,
                        n_near=n_near, n_uniform=n_uniform, n_column=n_column, sigma=sigma, n_orient=n_orient,
                        light=light, light_dir=light_dir, render=render, appearance=maps.appearance)
    sample = _pack(strands, ori, occ, maps, theta, conf, q_pts, q_occ, q_ori, meta)
    lap("pack")
    return sample


@dataclass
class _Maps:
    """The 2-D renders of one sample: strands at 256 and 512 px (``StrandRender``), the
    bust depth at 256 px, the 256 px hair mask, and with ``render="photo"`` the photo-like
    picture (512 px RGB) and its appearance parameters."""

    r256: object
    r512: object
    bust_depth: np.ndarray
    mask256: np.ndarray
    photo: Optional[np.ndarray] = None
    appearance: Optional[Dict] = None


def _render_maps(pts, off, grid: HairGrid, seed: int, light_dir, render: str) -> _Maps:
    """Strand renders at 256 and 512 px, hair hidden behind the bust left out as in a photo
    (``render="photo"``: the 512 px one is the photo-like picture's)."""
    from kernels.raster import rasterize_strands
    from pipeline.data.bust import bust_depth_map

    bust_depth, _ = bust_depth_map(256, grid)
    bust_depth_512, _ = bust_depth_map(512, grid)
    r256 = rasterize_strands(pts, off, grid, 256, seed=seed, occluder_depth=bust_depth,
                             light_dir=light_dir)
    photo = appearance = None
    if render == "photo":
        from pipeline.data.synth_render import draw_appearance, photo_render

        appearance = draw_appearance(seed)
        photo, r512 = photo_render(pts, off, grid, 512, seed=seed, light_dir=light_dir, appearance=appearance)
    else:
        r512 = rasterize_strands(pts, off, grid, 512, seed=seed, occluder_depth=bust_depth_512,
                                 light_dir=light_dir)
    return _Maps(r256, r512, bust_depth, r256.mask.cpu().numpy(), photo, appearance)


def _query_points(pts, off, grid: HairGrid, ori, occ, mask256: np.ndarray, n_near: int, n_uniform: int,
                  sigma: float, n_column: int, seed: int):
    """The query points with their ground truth -> ``(points (N, 3), occupancy (N,),
    orientation (N, 3))`` tensors: Gaussian-decayed around the strands and uniform in the
    box (:func:`kernels.sampling.sample_points`), then ``n_column`` along random hair-mask
    pixel columns (:func:`column_points`, nearest-voxel ground truth)."""
    from kernels.sampling import sample_points

    sp = sample_points((pts, off), grid, n_near, n_uniform, sigma, seed, orientation=ori, occupancy=occ)
    q_pts, q_occ, q_ori = sp.points, sp.occupancy, sp.orientation
    if n_column > 0 and mask256.any():
        from kernels.field import nearest_field

        c_pts = column_points(mask256, grid, n_column, seed)
        c_t = torch.as_tensor(c_pts, device=occ.device)
        q_pts = torch.cat([q_pts, c_t.to(q_pts.device)])
        q_occ = torch.cat([q_occ, nearest_field(occ, c_t, grid).round().to(q_occ.dtype).to(q_occ.device)])
        q_ori = torch.cat([q_ori, nearest_field(ori, c_t, grid).to(q_ori.dtype).to(q_ori.device)])
    return q_pts, q_occ, q_ori


def _sample_meta(strands: Strands, grid: HairGrid, seed: int, aug: Dict, *, style, source, extra_meta,
                 n_near, n_uniform, n_column, sigma, n_orient, light, light_dir, render, appearance) -> Dict:
    """The sample's ``meta`` (style, seed, versions, augmentation, sampling and light
    parameters; ``render`` and ``appearance`` for other than plain renders)."""
    from pipeline.data.bust import BUST_VERSION, head_center

    c = head_center()
    meta = {"style": style, "seed": int(seed), "source": source,
            "dataset_version": DATASET_VERSION, "bust_version": BUST_VERSION,
            "augmentation": {**aug, "center": [float(x) for x in c]},
            "n_near": int(n_near), "n_uniform": int(n_uniform), "n_column": int(n_column),
            "sigma": float(sigma),
            "n_orient": int(n_orient),
            "light": light, "light_dir": [float(x) for x in light_dir],
            "grid_scale": grid.scale, "num_strands": strands.num_strands,
            "orientation_encoding": "dir2d: directed unit (world x, world y); gabor_theta: "
                                    "undirected angle in [0, pi) CCW from +x as displayed"}
    if render != "plain":  # plain samples keep the meta of dataset version 3
        meta["render"] = render
        meta["appearance"] = appearance
    if extra_meta:
        meta.update(extra_meta)
    return meta


def _pack(strands: Strands, ori, occ, maps: _Maps, theta, conf, q_pts, q_occ, q_ori, meta: Dict) -> Dict:
    """The sample's arrays in their stored dtypes (:data:`SAMPLE_KEYS`)."""
    from pipeline.photo.preprocess import luminance_map, normalize_luminance

    f16 = np.float16
    r256, r512 = maps.r256, maps.r512
    return {
        "occupancy": occ.cpu().numpy().astype(np.uint8),
        "orientation": ori.cpu().numpy().astype(f16),
        "mask_256": maps.mask256.astype(np.uint8),
        "dir2d_256": r256.dir2d.cpu().numpy().astype(f16),
        "gabor_theta_256": theta.astype(f16),
        "gabor_conf_256": conf.astype(f16),
        "depth_256": r256.depth.cpu().numpy().astype(f16),
        "bust_depth_256": maps.bust_depth.astype(f16),
        "luminance_512": (normalize_luminance(r512.luminance.cpu().numpy(), r512.mask.cpu().numpy())
                          if maps.photo is None else luminance_map(maps.photo, r512.mask.cpu().numpy())).astype(f16),
        "mask_512": r512.mask.cpu().numpy().astype(np.uint8),
        "points": q_pts.cpu().numpy().astype(np.float32),
        "points_occ": q_occ.cpu().numpy().astype(np.uint8),
        "points_ori": q_ori.cpu().numpy().astype(f16),
        "strands_points": strands.points.astype(np.float32),
        "strands_offsets": strands.offsets.astype(np.int64),
        "meta": np.array(json.dumps(meta, sort_keys=True)),
    }


def column_points(mask: np.ndarray, grid: HairGrid, n: int, seed: int) -> np.ndarray:
    """(n, 3) float32 world points: a random pixel of the (S, S) ``mask`` (uniform inside
    the pixel) at a uniform random depth through the whole grid."""
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 0xC01])
    size = mask.shape[0]
    iy, ix = np.nonzero(mask)
    k = rng.integers(0, len(ix), size=n)
    q = np.stack([ix[k] + rng.random(n), iy[k] + rng.random(n), rng.random(n) * grid.D], axis=1)
    return grid.pixel_to_world(q, size).astype(np.float32)


# ----------------------------------------------------------------------------- files
#: keys written without compression: float32 point clouds that deflate by < 10% for
#: most of the write time (strands_points: 12 MB raw, 10.9 MB deflated, ~0.4 s)
STORED_KEYS = ("strands_points", "points")
#: deflate level of the other keys (1: ~2x faster than zlib's default 6, files < 5% larger)
COMPRESS_LEVEL = 1


def write_sample(path, sample: Dict[str, np.ndarray]) -> Path:
    """Write a sample as an ``.npz`` (a zip of ``.npy`` members, readable by
    ``np.load``) atomically (temp file + ``os.replace``). Members are deflated at
    :data:`COMPRESS_LEVEL` except :data:`STORED_KEYS`, which are stored as they are."""
    import zipfile

    path = Path(path)
    missing = [k for k in SAMPLE_KEYS if k not in sample]
    if missing:
        raise ValueError(f"write_sample {path}: missing keys {missing}")
    if not path.parent.is_dir():
        raise ValueError(f"write_sample {path}: directory {path.parent} does not exist")
    from pipeline.io.atomic import atomic_write

    with atomic_write(path) as f:
        with zipfile.ZipFile(f, mode="w", compression=zipfile.ZIP_DEFLATED, compresslevel=COMPRESS_LEVEL,
                             allowZip64=True) as zf:
            for k in SAMPLE_KEYS:
                buf = io.BytesIO()
                np.lib.format.write_array(buf, np.asanyarray(sample[k]), allow_pickle=False)
                # a fixed timestamp: the same sample gives the same file bytes
                info = zipfile.ZipInfo(k + ".npy", date_time=(1980, 1, 1, 0, 0, 0))
                info.external_attr = 0o644 << 16
                stored = k in STORED_KEYS
                zf.writestr(info, buf.getbuffer(),
                            compress_type=zipfile.ZIP_STORED if stored else zipfile.ZIP_DEFLATED,
                            compresslevel=None if stored else COMPRESS_LEVEL)
    return path


def load_sample(path) -> Dict[str, np.ndarray]:
    """Read a sample file -> dict of numpy arrays (``meta`` as a 0-d str array).
    Raises ValueError naming the file when it is unreadable or lacks keys."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except Exception as e:  # zipfile / format errors of a truncated file
        raise ValueError(f"{path}: not a readable sample file ({e})") from e
    missing = [k for k in SAMPLE_KEYS if k not in data]
    if missing:
        raise ValueError(f"{path}: missing keys {missing}")
    return data


def sample_meta(sample: Dict[str, np.ndarray]) -> Dict:
    return json.loads(str(sample["meta"]))


def sample_path(out_dir, k: int) -> Path:
    return Path(out_dir) / f"sample_{int(k):06d}.npz"


def _strand_files(from_data) -> List[Path]:
    d = Path(from_data)
    if not d.is_dir():
        raise ValueError(f"--from-data {d}: not a directory")
    files = sorted(p for p in d.iterdir() if p.is_file() and p.suffix.lower() in STRAND_EXTS)
    if not files:
        raise ValueError(f"--from-data {d}: no strand files ({', '.join(STRAND_EXTS)})")
    return files


def _parse_shard(shard) -> Tuple[int, int]:
    if isinstance(shard, str):
        try:
            i, n = (int(x) for x in shard.split("/"))
        except ValueError:
            raise ValueError(f"shard must look like I/N, got {shard!r}") from None
    else:
        i, n = (int(x) for x in shard)
    if n < 1 or not 0 <= i < n:
        raise ValueError(f"shard index must satisfy 0 <= I < N, got {i}/{n}")
    return i, n


def _check_resumed(path: Path, meta: Dict, seed: int, k: int, synth: bool, light: str = "fixed",
                   render: str = "plain") -> None:
    """A file kept on resume must be the sample this build would write: same dataset seed
    and index, and from the same kind of source (generator or strand files). Otherwise the
    folder holds another dataset, and mixing them (a held-out set among training samples,
    say) must not pass silently."""
    got = (meta.get("dataset_seed"), meta.get("index"), meta.get("source") == "synth")
    if got != (int(seed), int(k), synth):
        kind = "the generator" if synth else "strand files"
        raise ValueError(
            f"{path} belongs to another dataset (dataset seed {got[0]}, index {got[1]}, source "
            f"{meta.get('source')!r}); this build writes sample {k} of seed {seed} from {kind}: "
            f"use an empty output folder or the seed that folder was built with")
    got_light = meta.get("light", "fixed")  # samples built before the option: fixed light
    if got_light != light:
        raise ValueError(f"{path} was rendered with light {got_light!r}; this build asks for {light!r}: "
                         f"use an empty output folder or the same --light")
    got_render = meta.get("render", "plain")
    if got_render != render:
        raise ValueError(f"{path} was rendered with render {got_render!r}; this build asks for {render!r}: "
                         f"use an empty output folder or the same --render")


def build_dataset(out_dir, count: int, seed: int = 0, shard=(0, 1), from_data=None,
                  progress: bool = True, n_strands: int = 10000,
                  styles: Optional[Sequence[str]] = None, deadline: Optional[float] = None,
                  **sample_kw) -> List[Path]:
    """Write samples ``k in range(count)`` with ``k % N == I`` for ``shard=(I, N)`` into
    ``out_dir`` as ``sample_XXXXXX.npz``. Resumable: an existing file that loads is kept
    (ValueError if it is another dataset's: another seed, index or kind of source).

    Strands: sample ``k`` is ``pipeline.data.synth.generate(styles[k % len(styles)],
    sample_seed(seed, k), n_strands)`` (styles default ``synth.BASE_STYLES``, the mix of
    dataset version 3), or with
    ``from_data`` the ``k % F``-th strand file of that directory (sorted).
    ``deadline`` (a ``time.time()`` value) stops the shard before it starts a sample after
    that moment, so a time-boxed run ends cleanly and a later run resumes it. A kept file
    must also have been lit and rendered the same way (``light`` and ``render`` in
    ``sample_kw``, defaults "fixed" and "plain").
    Returns the paths of this shard's samples that exist on return."""
    count = int(count)
    if count < 0 or count > 10_000_000:
        raise ValueError(f"count must be in [0, 1e7], got {count}")
    i, n = _parse_shard(shard)
    light = check_light_mode(sample_kw.get("light", "fixed"))  # before anything is written
    render = check_render_mode(sample_kw.get("render", "plain"))
    if from_data is None:
        from pipeline.data import synth

        styles = tuple(styles) if styles else tuple(synth.BASE_STYLES)
        unknown = [st for st in styles if st not in synth.STYLES]
        if unknown:
            raise ValueError(f"unknown style(s) {unknown}; choose from {', '.join(synth.STYLES)}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = _strand_files(from_data) if from_data is not None else None
    ks = list(range(i, count, n))
    it: Iterable[int] = ks
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(ks, desc=f"synth {i}/{n}", unit="sample")
        it = bar
    paths = []
    for k in it:
        p = sample_path(out, k)
        if p.exists():
            try:
                kept = load_sample(p)
            except ValueError:
                kept = None  # damaged: rebuild
            if kept is not None:
                _check_resumed(p, sample_meta(kept), seed, k, files is None, light, render)
                paths.append(p)
                continue
        if deadline is not None and time.time() >= deadline:
            continue  # past the deadline: list what exists, build nothing more
        sk = sample_seed(seed, k)
        if files is None:
            style = styles[k % len(styles)]
            strands = synth.generate(style, seed=sk, n_strands=n_strands)
            extra = {"generator_version": getattr(synth, "GENERATOR_VERSION", None),
                     "n_strands": int(n_strands), "dataset_seed": int(seed), "index": k}
            source = "synth"
        else:
            from pipeline.io.formats import load_strands

            f = files[k % len(files)]
            strands = load_strands(f)
            style, source = f.stem, str(f.name)
            extra = {"dataset_seed": int(seed), "index": k}
        write_sample(p, build_sample(strands, seed=sk, style=style, source=source,
                                     extra_meta=extra, **sample_kw))
        paths.append(p)
    if bar is not None:
        bar.close()
    return paths


# ----------------------------------------------------------------------------- torch
class HairDataset(torch.utils.data.Dataset):
    """Samples of a directory as dicts of float32 tensors (masks and occupancy 0/1,
    angles in radians). ``keys``: which sample keys to load (default: every fixed-shape
    key, i.e. all but ``meta`` and the ragged ``strands_*``).

    ``cache``: a dict shared by the caller (it may outlive this object, e.g. across a
    re-listing of a folder that is still being filled) that keeps each loaded sample's
    arrays in their stored dtypes (about 2.6 MB a sample for the IRHairNet training keys),
    so every sample is read from disk once. Use it with ``num_workers=0``: a DataLoader
    worker fills its own copy of the dict, not the caller's."""

    DEFAULT_KEYS = tuple(k for k in SAMPLE_KEYS if k not in ("meta", "strands_points", "strands_offsets"))

    def __init__(self, root, keys: Optional[Sequence[str]] = None, cache: Optional[dict] = None):
        self.root = Path(root)
        if not self.root.is_dir():
            raise ValueError(f"HairDataset: {self.root} is not a directory")
        self.files = sorted(self.root.glob("sample_*.npz"))
        self.keys = tuple(keys) if keys is not None else self.DEFAULT_KEYS
        bad = [k for k in self.keys if k not in SAMPLE_KEYS or k == "meta"]
        if bad:
            raise ValueError(f"HairDataset: unknown or non-array keys {bad}")
        self.cache = cache

    def __len__(self) -> int:
        return len(self.files)

    def _read(self, path: Path) -> Dict[str, np.ndarray]:
        try:
            with np.load(path, allow_pickle=False) as z:
                return {k: np.asarray(z[k]) for k in self.keys}
        except KeyError as e:
            raise ValueError(f"{path}: missing key {e}") from None

    def _arrays(self, path: Path) -> Dict[str, np.ndarray]:
        """The sample's arrays: from ``cache`` when there, else read (and cached)."""
        if self.cache is None:
            return self._read(path)
        key = (str(path), self.keys)
        if key not in self.cache:
            self.cache[key] = self._read(path)
        return self.cache[key]

    def __getitem__(self, idx: int) -> Dict[str, torch.Tensor]:
        return {k: torch.from_numpy(v.astype(np.float32)) for k, v in self._arrays(self.files[idx]).items()}

    def preload(self, threads: int = 8) -> int:
        """Read every sample not yet in ``cache`` with ``threads`` threads (zlib releases
        the GIL). Returns the bytes the cache holds for this folder's files and keys."""
        if self.cache is None:
            raise ValueError("HairDataset.preload needs a cache dict (HairDataset(..., cache={}))")
        from kernels.interop import run_threads

        held = run_threads([lambda p=p: self._arrays(p) for p in self.files], max_workers=max(1, int(threads)))
        return sum(v.nbytes for arrays in held for v in arrays.values())


# ----------------------------------------------------------------------------- threads
def set_threads(n: int) -> None:
    """Intra-op threads of torch and OpenCV in this process (``n >= 1``).

    Sample building is many short operations; on a small or busy machine the thread
    pools' hand-offs cost more than they give (measured on a loaded 2-core machine: 1
    thread ~1.4x the samples/minute of torch's default), so ``hdhair synth`` and
    ``bench/bench_synth.py`` default to 1 and scale out with shards in parallel
    processes (``--shard I/N``, or ``scripts/train_recipe.py data --workers``)."""
    import cv2

    n = int(n)
    if n < 1:
        raise ValueError(f"threads must be >= 1, got {n}")
    torch.set_num_threads(n)
    cv2.setNumThreads(n)
