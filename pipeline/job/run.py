"""The main job: one portrait photo in, a 3-D strand model, a report and previews out.

``run(image, ...)`` chains the stages

    preprocess (align, mask, Gabor orientation, luminance, bust depth)
    -> IRHairNet (occupancy + 3-D orientation fields at x1/x2/x4 resolution)
    -> strands: GrowingNet ("net") or the Warp tracer ("trace"), grown from blue-noise roots
       on the covered scalp with bust collisions during growth (``rooting="scalp"``,
       :mod:`pipeline.groom.grow`), or seeded in the occupied volume, pruned and oriented
       (``rooting="volume"``, the earlier behaviour)
    -> curl: strand-level curl estimated from the photo (:mod:`pipeline.curl`; ``curl=``)
    -> groom attributes: guides, clumps, tapered widths, the photo's hair colour
    -> metrics (incl. the asset numbers), exports, previews

and returns a :class:`RunResult`. Every output file is written into a temporary folder
inside ``out_dir`` and moved into place only when the whole run succeeded, so a failed
run leaves nothing half-written.
"""
from __future__ import annotations

import json
import math
import shutil
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, Optional, Sequence

import numpy as np
import torch

from kernels.grid import BASE_VOXEL_SIZE, HairGrid
from kernels.strands import Strands
from pipeline.groom.attributes import GroomAttributes
from pipeline.io.formats import FORMATS as STRAND_FORMATS
from pipeline.job.models import cached_model
from pipeline.paths import EXAMPLE_IMAGE, WEIGHTS_DIR  # noqa: F401  (re-exported: the CLI's default photo)

#: Formats written by default; "usd" and "abc" need the optional extras.
DEFAULT_FORMATS = ("data", "hair", "ply", "npz")
KNOWN_FORMATS = tuple(ext.lstrip(".") for ext in STRAND_FORMATS)  # every writer of pipeline.io
GROWERS = ("net", "trace")
ROOTINGS = ("scalp", "volume")
#: the choices and defaults of :func:`run` (the CLI builds its options from these)
DEFAULT_GROWER = "net"
DEFAULT_ROOTING = "scalp"
DEFAULT_STRANDS = 10000
MAX_STRANDS = 1_000_000
RESOLUTIONS = (1, 2, 4)  # field resolution multipliers (1: 96x128x128)
DEFAULT_FIT = True  # the photo fit (pipeline.fit) runs unless turned off
DEFAULT_CURL = "auto"  # strand curl estimated from the photo (pipeline.curl)
#: the stages :func:`run` reports to ``progress``, in order ("grow" is reported as "grow_<grower>";
#: "fit" and "fit_cover" run with the photo fit, "fit_cover" with scalp rooting only)
STAGES = ("preprocess", "irhairnet", "fit", "grow", "fit_cover", "curl", "groom", "metrics", "write")


def stages_for(grower: str, fit: bool = DEFAULT_FIT, rooting: str = DEFAULT_ROOTING) -> list:
    """The stage names :func:`run` reports for these options, in order."""
    skip = set() if fit else {"fit", "fit_cover"}
    if rooting != "scalp":
        skip.add("fit_cover")
    return [f"grow_{grower}" if s == "grow" else s for s in STAGES if s not in skip]


class RunError(ValueError):
    """A run cannot proceed (bad parameter, missing weights, empty prediction)."""


@dataclass
class RunResult:
    """Everything a run produced.

    Attributes:
        strands: world-frame strands (metres, root first), pruned by occupancy.
        occupancy: (D, H, W) uint8 predicted occupancy at the run's resolution.
        orientation: (D, H, W, 3) float32 world-frame unit orientation field.
        inputs: the preprocessing result (:class:`pipeline.photo.preprocess.HairInputs`).
        grid: the :class:`HairGrid` of the fields.
        timings: seconds per stage.
        report: the JSON report (also written as ``report.json``).
        files: output name -> path of every file written.
        groom: per-point widths, guide flags, clump ids and colours passed to every writer.
        growth: rooting facts (:class:`pipeline.groom.grow.GrowthInfo`) or None.
    """

    strands: Strands
    occupancy: torch.Tensor
    orientation: torch.Tensor
    inputs: object
    grid: HairGrid
    timings: Dict[str, float] = field(default_factory=dict)
    report: Dict = field(default_factory=dict)
    files: Dict[str, Path] = field(default_factory=dict)
    groom: Optional[GroomAttributes] = None
    growth: Optional[object] = None


class _Timer:
    def __init__(self, progress):
        self.timings: Dict[str, float] = {}
        self.progress = progress

    @contextmanager
    def stage(self, name: str):
        if self.progress:
            self.progress(name)
        t0 = time.perf_counter()
        yield
        self.timings[name] = time.perf_counter() - t0


def _resolve_device(device) -> torch.device:
    if device is None:
        from kernels.interop import default_device

        return default_device()
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError, ValueError):
        raise RunError(f"unsupported device {device!r}: use 'cpu' or 'cuda' (or 'cuda:N')") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise RunError("device 'cuda' requested but torch sees no CUDA GPU")
    if dev.type not in ("cpu", "cuda"):
        raise RunError(f"unsupported device {device!r}: use 'cpu' or 'cuda'")
    return dev


def _check_params(grower, n_strands, resolution, formats):
    if grower not in GROWERS:
        raise RunError(f"grower must be one of {GROWERS}, got {grower!r}")
    if not (isinstance(n_strands, (int, np.integer)) and 1 <= n_strands <= MAX_STRANDS):
        raise RunError(f"n_strands must be an integer in [1, {MAX_STRANDS}], got {n_strands!r}")
    if resolution not in RESOLUTIONS:
        raise RunError(f"resolution must be one of {RESOLUTIONS}, got {resolution!r}")
    fmts = []
    for f in formats:
        f = str(f).lower().lstrip(".")
        if f not in KNOWN_FORMATS:
            raise RunError(f"unknown output format {f!r}; known: {', '.join(KNOWN_FORMATS)}")
        fmts.append(f)
    return fmts


def _weights_path(weights, name: str) -> Path:
    base = Path(weights) if weights is not None else WEIGHTS_DIR
    p = base / name if base.is_dir() else base
    if not p.is_file():
        raise RunError(f"weights file not found: {p} (ship weights under {WEIGHTS_DIR} or pass weights=DIR)")
    return p


def orient_roots(strands: Strands) -> Strands:
    """Reverse strands whose tip lies closer to the bust surface than their root, so every
    strand starts at the end nearest the scalp."""
    from pipeline.data.bust import bust_sdf

    if strands.num_strands == 0:
        return strands
    nz = strands.counts > 0
    first = strands.points[strands.offsets[:-1][nz]]
    last = strands.points[strands.offsets[1:][nz] - 1]
    flip = np.zeros(strands.num_strands, bool)
    flip[nz] = np.asarray(bust_sdf(last)) < np.asarray(bust_sdf(first))
    if not flip.any():
        return strands
    sid = strands.strand_ids()
    idx = np.arange(strands.num_points)
    start, end = strands.offsets[:-1][sid], strands.offsets[1:][sid]
    idx = np.where(flip[sid], start + end - 1 - idx, idx)
    return strands.with_points(strands.points[idx])


#: Hair of every training style lies within this distance of the bust surface (measured:
#: 99th percentile 1-8 cm, maximum 10.7 cm over the seven families); the bust prior keeps
#: predicted occupancy inside [0, BUST_PRIOR_MAX_M] of signed distance from the bust.
BUST_PRIOR_MAX_M = 0.12

_prior_cache: Dict = {}


def bust_prior(grid: HairGrid, max_distance: float = BUST_PRIOR_MAX_M) -> torch.Tensor:
    """(D,H,W) bool: voxel centres outside the bust and within ``max_distance`` metres of it."""
    key = (grid.scale, float(max_distance))
    if key not in _prior_cache:
        from pipeline.data.bust import voxel_sdf

        d = voxel_sdf(grid)
        _prior_cache[key] = torch.from_numpy((d >= 0) & (d <= max_distance))
    return _prior_cache[key]


def predict(inputs, grid: HairGrid, device, weights=None, prior: bool = True, flip_average: bool = False,
            dense: bool = False):
    """IRHairNet fields for preprocessed inputs -> (occupancy uint8 (D,H,W), orientation (D,H,W,3)).

    The prediction is restricted to the voxel columns of the hair mask and of the bust (hair
    hidden behind the head is in no mask) and, with ``prior``,
    to the shell around the bust where training hair lives (:func:`bust_prior`).
    ``flip_average``: average with the prediction from the mirrored photo
    (:func:`nets.irhairnet.predict_fields`; twice the network time).
    The decoder is queried coarse to fine inside the mask's visual hull
    (``method="pruned"`` of :func:`nets.irhairnet.predict_fields`); ``dense`` queries every
    voxel of the hull instead (the earlier path, kept for comparison)."""
    from nets.irhairnet import column_mask_for, direction_from_theta, encode_inputs, load_irhairnet, predict_fields

    model = cached_model(load_irhairnet, _weights_path(weights, "irhairnet.pt"), device)
    enc = encode_inputs(direction_from_theta(inputs.theta_256), inputs.bust_depth_256,
                        mask=inputs.mask_256, luminance=inputs.luminance_fine)
    enc = {k: v.to(device) for k, v in enc.items()}
    cols = column_mask_for(inputs.mask_256, grid, occluder_depth=inputs.bust_depth_256)
    shell = bust_prior(grid) if prior else None  # voxels outside it are never queried
    cols, shell = cols.to(device), None if shell is None else shell.to(device)
    with torch.inference_mode():
        occ_prob, ori = predict_fields(model, enc, grid, device=device, column_mask=cols, voxel_mask=shell,
                                       flip_average=flip_average, method="dense" if dense else "pruned")
    keep = occ_prob > model.occupancy_threshold
    occ = keep.to(torch.uint8).contiguous()
    ori = torch.where(keep[..., None], ori, torch.zeros_like(ori)).contiguous()
    return occ, ori


def dilate_occupancy(occupancy: torch.Tensor, voxels: int = 1) -> torch.Tensor:
    """(D,H,W) uint8 occupancy grown by ``voxels`` in every direction (3-D max filter)."""
    if voxels <= 0:
        return occupancy
    k = 2 * int(voxels) + 1
    o = torch.nn.functional.max_pool3d(occupancy[None, None].float(), k, stride=1, padding=int(voxels))
    return (o[0, 0] > 0).to(torch.uint8).contiguous()


def grow_occupancy(occupancy: torch.Tensor, dilate: int = 1, block=None) -> torch.Tensor:
    """The occupancy growth runs in: dilated by ``dilate`` voxels, without ``block``."""
    occ = dilate_occupancy(occupancy, dilate)
    if block is not None:
        occ = occ.masked_fill(block.to(occ.device), 0).contiguous()
    return occ


#: How far growth may go from a seed in each direction, in metres, for both growers and
#: at every resolution: 100 voxels of the base grid (GrowingNet: 100 steps of its trained
#: 1-voxel step; the tracer: 200 of its 0.5-voxel step; twice as many at resolution 2). A
#: strand grows both ways from its seed, so it can reach 1.13 m. With the tracer's own
#: default (100 half-voxel steps) long hair was cut: on the voxelized long wavy style
#: (ground truth mean 0.69 m, max 1.0 m) 18 % of traced strands ended at that 0.57 m cap
#: and the mean length was 0.42 m; with this reach none does and the mean is 0.57 m.
GROWTH_REACH_M = 100 * BASE_VOXEL_SIZE


def growth_steps(grid: HairGrid, step_voxels: float) -> int:
    """Steps of ``step_voxels`` voxels of ``grid`` that cover :data:`GROWTH_REACH_M`."""
    return int(math.ceil(GROWTH_REACH_M / (float(step_voxels) * grid.voxel_size) - 1e-9))


def grow(orientation, occupancy, grid: HairGrid, *, grower: str, n_strands: int, seed: int,
         device, weights=None, dilate: int = 1, rooting: str = "scalp", info: Optional[list] = None,
         block=None, exclude_roots=None) -> Strands:
    """Strands by GrowingNet or the Warp tracer.

    ``rooting="scalp"``: ``n_strands`` blue-noise roots on the scalp the volume covers,
    grown root -> tip with bust collisions (:mod:`pipeline.groom.grow`); the rooting facts
    (:class:`pipeline.groom.grow.GrowthInfo`) are appended to ``info`` when given.
    ``rooting="volume"``: ``n_strands`` seeds in the occupied volume grown both ways,
    pruned by occupancy and oriented so the end nearer the bust is the root (no rooting,
    no collisions).

    Growth (and pruning) use the occupancy dilated by ``dilate`` voxels: a hair layer is only
    a few voxels thick, and without the margin strands that curve with the layer leave it
    after a few steps (measured on voxelized synthetic styles: mean traced length doubles
    from one voxel of margin, more margin changes nothing). ``block`` (D,H,W) bool: voxels
    the dilated occupancy leaves out (the photo fit's ``growth_block``). ``exclude_roots``:
    optional callable, world points -> bool, scalp points that may not be roots (the photo
    fit's :class:`pipeline.fit.roots.SkinRoots`; scalp rooting only). :func:`fit_limits`
    gives both from a fit."""
    from kernels.prune import prune_strands
    from kernels.sampling import random_occupied_seeds

    if rooting not in ROOTINGS:
        raise RunError(f"rooting must be one of {ROOTINGS}, got {rooting!r}")
    if int(occupancy.sum()) == 0:
        raise RunError("the predicted occupancy is empty: no hair volume to grow strands in")
    if rooting == "scalp":
        return _grow_rooted(orientation, grow_occupancy(occupancy, dilate, block), grid, grower=grower,
                            n_strands=n_strands, seed=seed, device=device, weights=weights, info=info,
                            exclude=exclude_roots)
    seeds = random_occupied_seeds(occupancy, grid, n_strands, seed)
    occupancy = grow_occupancy(occupancy, dilate, block)
    if grower == "net":
        from nets.growingnet import load_growingnet

        net = cached_model(load_growingnet, _weights_path(weights, "growingnet.pt"), device)
        strands = net.grow(orientation, occupancy, seeds, grid, steps=growth_steps(grid, net.step_size))
    else:
        from kernels.trace import RULES, trace_strands

        strands = trace_strands(orientation, occupancy, seeds, grid,
                                max_steps=growth_steps(grid, RULES["default"]["step"]))
    strands = prune_strands(strands, occupancy, grid, min_points=3)
    return orient_roots(strands)


def fit_limits(fitted, roots: bool = True) -> Dict:
    """The growth limits of a photo fit (:class:`pipeline.fit.FitResult` or None) as
    :func:`grow`'s keywords: ``block`` and ``exclude_roots`` (None unless ``roots``)."""
    if fitted is None:
        return {"block": None, "exclude_roots": None}
    return {"block": fitted.growth_block, "exclude_roots": fitted.skin_roots if roots else None}


def _grow_rooted(orientation, occupancy, grid: HairGrid, *, grower, n_strands, seed, device, weights, info,
                 exclude=None):
    from pipeline.groom.grow import GrowthInfo, grow_from_roots
    from pipeline.groom.scalp import RootingError, covered_scalp_roots

    try:
        roots, normals, frac, gap = covered_scalp_roots(occupancy, grid, n_strands, seed, exclude=exclude)
    except RootingError as exc:
        raise RunError(str(exc)) from exc
    net = None
    if grower == "net":
        from nets.growingnet import load_growingnet

        net = cached_model(load_growingnet, _weights_path(weights, "growingnet.pt"), device)
    # one-way growth from the root: twice the both-ways reach of a volume seed
    strands, reached = grow_from_roots(orientation, occupancy, grid, roots, normals, grower=grower,
                                       reach_m=2 * GROWTH_REACH_M, net=net, device=device, max_gap=gap)
    if info is not None:
        info.append(GrowthInfo(roots=len(roots), unreached=int((~reached).sum()), covered_scalp_fraction=frac,
                               gap_m=gap))
    return strands


def make_groom(strands: Strands, inputs, seed: int, clumps: Optional[dict] = None) -> GroomAttributes:
    """Guides, clumps, tapered widths and per-strand colours of the photo's hair; ``clumps``
    (``{"guide", "group_id"}``, e.g. those the curl stage shared its curl by) replaces the
    guide and clump computation."""
    from pipeline.groom.color import estimate_hair_color, strand_colors
    from pipeline.groom.structure import guides_and_clumps, tapered_widths

    if clumps:
        guide, group = clumps["guide"], clumps["group_id"]
    else:
        guide, group = guides_and_clumps(strands, seed=seed)
    base = estimate_hair_color(inputs.image_fine, inputs.mask_fine)
    return GroomAttributes(widths=tapered_widths(strands), guide=guide, group_id=group,
                           color=strand_colors(base, group, seed)).check(strands.num_strands, strands.num_points)


def _checked_before_work(fn):
    """``run`` with every argument, the weights, the mask and the output folder checked
    before any work, and the output folder locked (:mod:`pipeline.job.outputs`) for the
    whole run; stale staging folders of killed runs are removed once the lock is held."""
    import functools
    import inspect

    sig = inspect.signature(fn)

    @functools.wraps(fn)
    def checked(*args, **kwargs):
        from pipeline.job.outputs import OutputDirError, clean_stale_staging, out_dir_lock

        a = sig.bind(*args, **kwargs)
        a.apply_defaults()
        p = a.arguments
        fmts = _check_params(p["grower"], p["n_strands"], p["resolution"], p["formats"])
        _resolve_device(p["device"])
        _weights_path(p["weights"], "irhairnet.pt")
        if p["grower"] == "net":
            _weights_path(p["weights"], "growingnet.pt")
        _check_mask(p["image"], p["mask"])
        _check_curl(p["curl"])
        opts = p.get("preprocess_opts", {})
        fi = opts.get("face_index", 0)
        if not isinstance(fi, (int, np.integer)) or isinstance(fi, bool) or fi < 0:
            raise RunError(f"face_index must be a whole number >= 0 (0 = the largest face), got {fi!r}")
        if p["mask"] is None and opts.get("hairseg_weights") is not None:  # the automatic mask needs them
            hw = Path(opts["hairseg_weights"])
            if not (hw / "hairseg.pt" if hw.is_dir() else hw).is_file():
                raise RunError(f"hair-segmenter weights not found: {hw}")
        if p["out_dir"] is None:
            return fn(*args, **kwargs)
        if not fmts:
            raise RunError("no strand format to write (formats is empty; e.g. --format data,hair)")
        try:
            with out_dir_lock(p["out_dir"]) as out:
                clean_stale_staging(out)
                return fn(*args, **kwargs)
        except OutputDirError as exc:
            raise RunError(str(exc)) from None

    return checked


def _check_curl(curl) -> None:
    from pipeline.curl import CurlSpecError, parse_curl

    try:
        parse_curl(curl)
    except CurlSpecError as exc:
        raise RunError(str(exc)) from None


def _check_mask(image, mask) -> None:
    """A user mask that cannot be used (unreadable, wrong size, empty, every pixel hair)
    is refused before any work."""
    if mask is None:
        return
    from pipeline.photo.preprocess import MaskError, load_mask, load_photo

    m = load_mask(mask, load_photo(EXAMPLE_IMAGE if image is None else image).shape[:2])
    if m.all():
        raise MaskError("the hair mask is all white (every pixel marked as hair): a hair mask is "
                        "white on the hair and black everywhere else")


@_checked_before_work
def run(image=None, *, mask=None, grower: str = "net", out_dir=None,
        formats: Sequence[str] = DEFAULT_FORMATS, device=None, seed: int = 0,
        n_strands: int = 10000, resolution: int = 1, weights=None, previews: bool = True,
        progress=None, flip_average: bool = False, rooting: str = "scalp", fit: bool = DEFAULT_FIT,
        inputs_ready=None, dense: bool = False, curl=DEFAULT_CURL,
        **preprocess_opts) -> RunResult:
    """Portrait photo -> strands, fields, report and previews.

    Args:
        image: path, numpy array (RGB/RGBA/gray, uint8 or float) or PIL image; None uses
            the shipped example portrait.
        mask: optional user hair mask (path or array in the photo's pixels).
        grower: "net" (GrowingNet) or "trace" (the Warp tracer baseline).
        out_dir: folder for the outputs; None writes nothing.
        formats: strand formats to write (any of :data:`KNOWN_FORMATS`: data, bin, hair, ply, obj, npz,
            usda/usdc/usd, abc, glb).
        device: "cpu", "cuda" or None (CUDA when available).
        seed: seeds root/strand sampling, guides and clump colours.
        n_strands: number of roots on the scalp (``rooting="volume"``: seeds in the volume).
        resolution: field resolution multiplier 1, 2 or 4.
        weights: folder (or file) of weights; None uses the shipped ``weights/``.
        previews: write preview PNGs.
        progress: optional callable(stage_name) told when each stage starts.
        flip_average: average IRHairNet's fields with those predicted from the mirrored
            photo (twice the network time; see ``weights/README.md`` for what it gives).
        rooting: "scalp" (strands rooted on the scalp, collisions during growth) or
            "volume" (seeds in the volume, no rooting: the earlier behaviour).
        fit: fit IRHairNet's fields to the photo before growth (:mod:`pipeline.fit`:
            volume added and carved to the mask, visible directions turned to the photo's,
            directions kept inside the volume) and, with scalp rooting, branch strands into
            visible hair no scalp strand reached; False grows in the network's fields as
            they are.
        inputs_ready: optional callable(HairInputs) called once preprocessing is done (the
            mask and the debug sheet can be shown before the networks run; ``hdhair serve``).
        dense: query IRHairNet's decoder at every voxel of the mask's hull instead of coarse
            to fine (the earlier, slower path; same fields, see :func:`predict`).
        curl: strand curl after growth (:mod:`pipeline.curl`): "auto" (estimated from the
            photo; none where the photo shows straight hair), "none" (the grown strands as
            they are) or ``(radius_m, period_m)`` / "RADIUS_MM,PERIOD_MM".
        **preprocess_opts: passed to :func:`pipeline.photo.preprocess.preprocess`.
    """
    from pipeline.photo.preprocess import preprocess

    fmts = _check_params(grower, n_strands, resolution, formats)
    dev = _resolve_device(device)
    grid = HairGrid(resolution)
    timer = _Timer(progress)
    if image is None:
        image = EXAMPLE_IMAGE
    warm = _prefetch(dev, grid, grower, weights, previews and out_dir is not None)
    with timer.stage("preprocess"):
        inputs = preprocess(image, mask=mask, **preprocess_opts)
    if inputs_ready is not None:
        inputs_ready(inputs)
    with timer.stage("irhairnet"):
        warm.join()
        occ, ori = predict(inputs, grid, dev, weights, flip_average=flip_average, dense=dense)
    fitted = None
    if fit:
        with timer.stage("fit"):
            fitted = fit_to_photo(occ, ori, inputs, grid)
            occ, ori = fitted.occupancy, fitted.orientation
    info = []
    with timer.stage(f"grow_{grower}"):
        strands = grow(ori, occ, grid, grower=grower, n_strands=int(n_strands), seed=seed,
                       device=dev, weights=weights, rooting=rooting, info=info, **fit_limits(fitted))
    if fitted is not None and rooting == "scalp":
        with timer.stage("fit_cover"):
            strands = cover_photo(strands, fitted, inputs, grid, dev, seed, grower=grower, weights=weights)
    if strands.num_strands == 0:
        raise RunError("no strand survived pruning: the predicted hair volume is too thin")
    with timer.stage("curl"):
        from pipeline.curl import apply_curl

        clumps: dict = {}  # the clumps the curl was shared by: the groom's clumps too
        strands, curl_report = apply_curl(strands, inputs, curl, seed=seed, grid=grid, clumps=clumps)
    with timer.stage("groom"):
        groom = make_groom(strands, inputs, seed, clumps=clumps)
    with timer.stage("metrics"):
        report = make_report(strands, inputs, occ, grid, grower, dev, seed)
        report["flip_average"] = bool(flip_average)
        report["curl"] = curl_report
        report["asset"] = asset_report(strands, groom, info[0] if info else None, rooting)
        report["fit"] = fit_report(fitted, strands, inputs, grid,
                                   timer.timings.get("fit", 0.0) + timer.timings.get("fit_cover", 0.0))
    result = RunResult(strands, occ, ori, inputs, grid, timer.timings, report, groom=groom,
                       growth=info[0] if info else None)
    t_write = time.perf_counter()

    def final_report():  # report.json belongs to the staged set (its write time: up to here)
        return strict_report(dict(report, timings_s=dict(timer.timings, write=time.perf_counter() - t_write)))

    if out_dir is not None:
        with timer.stage("write"):
            result.files = write_outputs(result, Path(out_dir), fmts, previews, report=final_report)
    report["timings_s"] = dict(timer.timings)
    result.report = strict_report(report)
    return result


def _prefetch(device, grid: HairGrid, grower: str, weights, previews: bool):
    """The one-time loads of a cold process, on a thread beside preprocessing
    (:func:`pipeline.job.models.prefetch`): networks, bust prior, collider, scalp, preview
    bust renders, the later stages' modules."""
    import importlib

    from pipeline.job.models import prefetch

    def nets():
        from nets.growingnet import load_growingnet
        from nets.irhairnet import load_irhairnet

        cached_model(load_irhairnet, _weights_path(weights, "irhairnet.pt"), device)
        if grower == "net":
            cached_model(load_growingnet, _weights_path(weights, "growingnet.pt"), device)

    def bust():
        from pipeline.groom.grow import bust_collider
        from pipeline.groom.scalp import scalp_mesh

        bust_prior(grid)
        bust_collider(device)
        scalp_mesh()
        if previews:
            from pipeline.job.preview import VIEWS, _bust_render

            for _name, yaw in VIEWS:
                _bust_render(yaw, HairGrid.default(), 512)

    mods = ("scipy.spatial", "pipeline.curl", "pipeline.fit.cover", "pipeline.viewer.page", "pipeline.io.formats")
    return prefetch([nets, bust] + [lambda m=m: importlib.import_module(m) for m in mods])


def fit_to_photo(occupancy, orientation, inputs, grid: HairGrid, **stages):
    """:func:`pipeline.fit.fit_fields` with the fit's measures of the field before and after
    (``.before`` / ``.after``) attached; ``stages``: its ``outline`` / ``direction`` /
    ``length`` switches (all on by default)."""
    from pipeline.fit import fit_fields
    from pipeline.fit.report import field_measures

    res = fit_fields(occupancy, orientation, inputs, grid, **stages)
    res.before = field_measures(occupancy, orientation, res.columns)
    res.after = field_measures(res.occupancy, res.orientation, res.columns)
    return res


#: seed offset of the strands grown again for those the tip trim dropped
REGROW_SEED = 7919


def cover_photo(strands: Strands, fitted, inputs, grid: HairGrid, device, seed: int, *,
                cover: bool = True, trim: bool = True, grower: Optional[str] = None, weights=None) -> Strands:
    """Branch strands into the visible hair no scalp strand reached
    (:func:`pipeline.fit.cover.cover_visible`, ``cover``), then cut the tips the camera sees
    off the hair (:func:`pipeline.fit.trim.trim_to_mask`, ``trim``); their counts join
    ``fitted.counts``. With ``grower`` (and ``weights``: the growth's), as many strands as the
    trim dropped (those that ran off the hair at once) are grown again from new roots
    (seed + :data:`REGROW_SEED`), trimmed and appended, once: the run keeps about the strand
    count it asked for (``regrown_strands``)."""
    from pipeline.fit.cover import cover_visible
    from pipeline.fit.trim import trim_to_mask

    out = strands
    if cover:
        out, info = cover_visible(out, fitted.occupancy, fitted.orientation, inputs, fitted.columns, grid,
                                  grow_occupancy=grow_occupancy(fitted.occupancy, 1, fitted.growth_block),
                                  reach_m=2 * GROWTH_REACH_M,
                                  device=device, seed=seed)
        fitted.counts.update(info)
    if trim:
        out, info = trim_to_mask(out, inputs)
        fitted.counts.update(info, regrown_strands=0)
        if grower is not None and info["dropped_strands"] > 0:
            extra = grow(fitted.orientation, fitted.occupancy, grid, grower=grower, n_strands=info["dropped_strands"],
                         seed=seed + REGROW_SEED, device=device, weights=weights, **fit_limits(fitted))
            extra, _ = trim_to_mask(extra, inputs)
            out = Strands(np.concatenate([out.points, extra.points]),
                          np.concatenate([out.offsets[:-1], out.offsets[-1] + extra.offsets]).astype(np.int64))
            fitted.counts["regrown_strands"] = extra.num_strands
    return out


def fit_report(fitted, strands: Strands, inputs, grid: HairGrid, seconds) -> Dict:
    """The report's "fit" section: on/off, the field's silhouette and angle error against the
    run's mask before and after the fit, the strands' after it, voxel counts and seconds."""
    from pipeline.fit.report import strand_measures

    if fitted is None:
        return {"enabled": False}
    return {"enabled": True, "field": {"before": fitted.before, "after": fitted.after},
            "strands": strand_measures(strands, inputs, grid), **fitted.counts,
            "seconds": float(seconds) if seconds is not None else None}


def make_report(strands: Strands, inputs, occupancy, grid: HairGrid, grower: str, device, seed: int) -> Dict:
    """Counts, lengths and the paper's real-image metrics for a run."""
    from pipeline.metrics.image import image_angle_error, image_orientation_l1

    L = strands.lengths()
    rep = {
        "grower": grower,
        "device": str(device),
        "seed": int(seed),
        "grid": {"scale": grid.scale, "shape_dhw": list(grid.shape), "voxel_size_m": grid.voxel_size},
        "num_strands": strands.num_strands,
        "num_points": strands.num_points,
        "points_per_strand_mean": float(strands.counts.mean()),
        "strand_length_m": {"mean": float(L.mean()), "median": float(np.median(L)), "max": float(L.max())},
        "occupied_voxels": int(occupancy.sum()),
        "all_points_in_grid": bool(grid.contains_world(strands.points).all()),
        "metrics": {
            "orientation_l1": image_orientation_l1(strands, inputs.theta_256, inputs.mask_256),
            "angle_error_deg": image_angle_error(strands, inputs.theta_256, inputs.mask_256),
        },
        "face_found": inputs.face is not None,
        "face": inputs.face.to_dict() if inputs.face is not None else None,
        "aligned_by": getattr(inputs, "aligned_by", None),
        "mask_source": getattr(inputs, "mask_source", None),
        "warnings": list(getattr(inputs, "warnings", [])),
    }
    return rep


def asset_report(strands: Strands, groom: Optional[GroomAttributes], growth, rooting: str) -> Dict:
    """The report's "asset" section: :func:`pipeline.metrics.asset.asset_metrics` against
    the reference bust, guide and clump counts, the hair colour and the rooting facts."""
    from pipeline.metrics.asset import asset_metrics

    rep = {"rooting": rooting, **asset_metrics(strands)}
    if groom is not None:
        rep["guides"] = int(np.count_nonzero(groom.guide)) if groom.guide is not None else 0
        rep["clumps"] = int(len(np.unique(groom.group_id))) if groom.group_id is not None else 0
        if groom.color is not None:
            rep["hair_color_srgb"] = [round(float(c), 4) for c in np.median(groom.color, axis=0)]
    if growth is not None:
        rep["roots_placed"] = int(growth.roots)
        rep["roots_not_reaching_hair"] = int(growth.unreached)
        rep["covered_scalp_fraction"] = round(float(growth.covered_scalp_fraction), 4)
        rep["scalp_gap_m"] = float(growth.gap_m)
    return rep


def strict_report(report: Dict) -> Dict:
    """``report`` as strict JSON: every NaN / inf becomes null, and ``null_reasons`` says
    which keys and why (e.g. an orientation metric with no strand pixel inside the mask)."""
    from pipeline.photo.checks import strict_json

    reasons: Dict[str, str] = {}
    out = strict_json(report, reasons)
    for k in list(reasons):
        if k.startswith("metrics."):
            reasons[k] = "no projected strand point inside the hair mask: nothing to score"
    if reasons:
        out["null_reasons"] = reasons
    return out


def _write_json(path: Path, obj) -> None:
    from pipeline.io.atomic import atomic_write

    with atomic_write(path, "w") as f:
        json.dump(obj, f, indent=2, allow_nan=False)


def write_mask_png(mask, path) -> None:
    """(H,W) bool mask -> uint8 0/255 single-channel PNG (readable back by ``--mask``)."""
    import cv2

    ok, buf = cv2.imencode(".png", np.where(np.asarray(mask, bool), 255, 0).astype(np.uint8))
    if not ok:
        raise RunError(f"PNG encoding of the hair mask failed ({path})")
    Path(path).write_bytes(buf.tobytes())


def write_outputs(result: RunResult, out_dir: Path, formats: Sequence[str], previews: bool,
                  report=None) -> Dict[str, Path]:
    """Write strands in every format, the fields, the previews and (when ``report``, a
    callable returning the report dict, is given) ``report.json``; all-or-nothing: staged,
    fsynced, moved into place and sealed by ``manifest.json``, written last
    (:func:`pipeline.job.outputs.commit`), under the output folder's lock."""
    from pipeline.io.formats import save_strands
    from pipeline.job.outputs import commit, new_staging, out_dir_lock

    with out_dir_lock(out_dir) as out_dir:
        stage = new_staging(out_dir)
        written = {}
        try:
            def exports():
                out = {}
                for f in formats:
                    p = stage / f"strands.{f}"
                    save_strands(result.strands, p, **(result.groom.options() if result.groom is not None else {}))
                    out[f"strands.{f}"] = p
                p = stage / "fields.npz"
                np.savez_compressed(p, occupancy=result.occupancy.cpu().numpy(),
                                    orientation=result.orientation.cpu().numpy().astype(np.float16))
                out["fields.npz"] = p
                if getattr(result.inputs, "mask_photo", None) is not None:
                    p = stage / "mask.png"
                    write_mask_png(result.inputs.mask_photo, p)
                    out["mask.png"] = p
                from pipeline.photo.debug_sheet import debug_sheet

                out["preprocess.png"] = Path(debug_sheet(result.inputs, stage / "preprocess.png"))
                return out

            def pictures():
                from pipeline.job.preview import write_previews

                return write_previews(result, stage)

            def viewer():
                from pipeline.viewer.page import write_run_viewer

                return {"viewer.html": write_run_viewer(result, stage / "viewer.html")}

            # independent files, written on threads (the renders, zlib, PNG encoding and
            # most numpy work release the GIL); the names keep the one-thread order
            from kernels.interop import run_threads

            for part in run_threads([exports] + ([pictures, viewer] if previews else [])):
                written.update(part)
            if report is not None:
                _write_json(stage / "report.json", report())
                written["report"] = stage / "report.json"
            return commit(written, out_dir)
        finally:
            shutil.rmtree(stage, ignore_errors=True)
