"""Per-voxel work of the photo fit (Warp): column scans, outline edits, direction lifting and
correction diffusion on a (D, H, W) hair field.

A *column* is the line of voxels ``field[:, y, x]`` one front-view pixel of the grid sees
(the camera looks along +vz, :mod:`kernels.grid`). Column maps are (H, W); a column's
*limit* ``zlim`` is the depth (vz, voxel units of this grid) of the first occluder along it
(the bust's front surface; ``D`` where the ray hits no bust): a voxel whose centre lies at
``z + 0.5 < zlim`` is *visible* hair, one behind the limit is hidden from the camera.

1. :func:`visible_span`: one thread per column, the first and last visible occupied voxel
   (``-1`` where there is none).
2. :func:`edit_outline`: one thread per voxel. ``carve[y, x]`` removes the visible voxels of
   a column (the hidden ones stay); ``[lo, hi]`` adds the voxels of that depth range that lie
   outside the body (``body`` 0) and were empty; added voxels are flagged.
3. :func:`extend_orientation`: Jacobi sweeps over a voxel list; an unknown voxel takes the
   hat-weighted mean direction of its known 26-neighbours and becomes known (the field grows
   into added volume from the predicted one: the rule of :mod:`kernels.fill`, its ``wp.func``
   shared, with one known neighbour enough).
4. :func:`lift_directions`: one thread per column. The first ``layers`` visible occupied
   voxels of a column whose photo confidence reaches ``min_conf`` turn so that their
   projection ``(x, y)`` follows the photo's unit 2-D direction ``m`` while their depth
   component ``z`` is kept (clamped to ``[-max_dz, max_dz]``):
   ``d' = (s * sqrt(1 - z^2) * m, z)``, the sign ``s`` taken from
   the predicted direction (``s = sign(d_xy . m)``, + when it is zero), which resolves the
   photo's 180-degree ambiguity. Those voxels are flagged fixed and their correction
   ``d' - d`` is written.
5. :func:`diffuse_correction`: Jacobi sweeps over the occupied voxel list; a free voxel's
   correction becomes ``decay`` times the mean correction of its occupied 6-neighbours, a
   fixed one keeps its own (a screened diffusion: the correction fades with distance into
   the hidden parts). The wrapper then adds it and renormalises.

Every wrapper takes torch tensors on the CPU or a CUDA device and launches there, writing
into tensors it allocates (no host copies); ``tests/test_photo_fit.py`` checks each against a
numpy reference.
"""
from __future__ import annotations

from typing import Tuple

import torch
import warp as wp

from .fill import _fill_value as fill_value
from .interop import to_warp, torch_stream_scope, warp_device

wp.set_module_options({"enable_backward": False})


# ----------------------------------------------------------------------------- kernels
@wp.kernel
def _span_kernel(occ: wp.array3d(dtype=wp.uint8), zlim: wp.array2d(dtype=float),
                 front: wp.array2d(dtype=wp.int32), back: wp.array2d(dtype=wp.int32)):
    y, x = wp.tid()
    D = occ.shape[0]
    f = int(-1)
    b = int(-1)
    lim = zlim[y, x]
    for z in range(D):
        if occ[z, y, x] != wp.uint8(0) and float(z) + 0.5 < lim:
            if f < 0:
                f = z
            b = z
    front[y, x] = wp.int32(f)
    back[y, x] = wp.int32(b)


@wp.kernel
def _outline_kernel(occ: wp.array3d(dtype=wp.uint8), carve: wp.array2d(dtype=wp.uint8),
                    zlim: wp.array2d(dtype=float), lo: wp.array2d(dtype=wp.int32),
                    hi: wp.array2d(dtype=wp.int32), body: wp.array3d(dtype=wp.uint8),
                    out: wp.array3d(dtype=wp.uint8), added: wp.array3d(dtype=wp.uint8)):
    z, y, x = wp.tid()
    o = occ[z, y, x]
    a = wp.uint8(0)
    if o != wp.uint8(0):
        if carve[y, x] != wp.uint8(0) and float(z) + 0.5 < zlim[y, x]:
            o = wp.uint8(0)
    elif z >= int(lo[y, x]) and z <= int(hi[y, x]) and body[z, y, x] == wp.uint8(0):
        o = wp.uint8(1)
        a = wp.uint8(1)
    out[z, y, x] = o
    added[z, y, x] = a


@wp.kernel
def _extend_kernel(ori: wp.array3d(dtype=wp.vec3), known: wp.array3d(dtype=wp.uint8),
                   cells: wp.array(dtype=wp.vec3i), ori_out: wp.array3d(dtype=wp.vec3),
                   known_out: wp.array3d(dtype=wp.uint8)):
    i = wp.tid()
    c = cells[i]
    z = c[0]
    y = c[1]
    x = c[2]
    if known[z, y, x] != wp.uint8(0):
        ori_out[z, y, x] = ori[z, y, x]
        known_out[z, y, x] = wp.uint8(1)
        return
    ok, d = fill_value(ori, known, z, y, x, 1)  # the hole filler's rule, one known neighbour enough
    if ok:
        ori_out[z, y, x] = d
        known_out[z, y, x] = wp.uint8(1)
    else:
        ori_out[z, y, x] = ori[z, y, x]
        known_out[z, y, x] = wp.uint8(0)


@wp.kernel
def _lift_kernel(ori: wp.array3d(dtype=wp.vec3), occ: wp.array3d(dtype=wp.uint8),
                 zlim: wp.array2d(dtype=float), photo_dir: wp.array2d(dtype=wp.vec2),
                 conf: wp.array2d(dtype=float), min_conf: float, layers: int, max_dz: float,
                 surface_dz: wp.array2d(dtype=float), surface_ok: wp.array2d(dtype=wp.uint8),
                 fixed: wp.array3d(dtype=wp.uint8), delta: wp.array3d(dtype=wp.vec3)):
    y, x = wp.tid()
    if conf[y, x] < min_conf:
        return
    m = photo_dir[y, x]
    D = occ.shape[0]
    lim = zlim[y, x]
    n = int(0)
    for z in range(D):
        if n < layers and float(z) + 0.5 < lim and occ[z, y, x] != wp.uint8(0):
            n += 1
            d = ori[z, y, x]
            dz = wp.clamp(d[2], -max_dz, max_dz)
            if surface_ok[y, x] != wp.uint8(0):
                dz = wp.clamp(surface_dz[y, x], -max_dz, max_dz)
            planar = wp.sqrt(wp.max(1.0 - dz * dz, 0.0))
            s = 1.0
            if d[0] * m[0] + d[1] * m[1] < 0.0:
                s = -1.0
            t = wp.vec3(s * planar * m[0], s * planar * m[1], dz)
            fixed[z, y, x] = wp.uint8(1)
            delta[z, y, x] = t - d


@wp.kernel
def _diffuse_kernel(delta: wp.array3d(dtype=wp.vec3), occ: wp.array3d(dtype=wp.uint8),
                    fixed: wp.array3d(dtype=wp.uint8), cells: wp.array(dtype=wp.vec3i), decay: float,
                    out: wp.array3d(dtype=wp.vec3)):
    i = wp.tid()
    c = cells[i]
    z = c[0]
    y = c[1]
    x = c[2]
    if fixed[z, y, x] != wp.uint8(0):
        out[z, y, x] = delta[z, y, x]
        return
    D = occ.shape[0]
    H = occ.shape[1]
    W = occ.shape[2]
    acc = wp.vec3(0.0, 0.0, 0.0)
    n = int(0)
    for k in range(6):
        a = k // 2
        sgn = 2 * (k % 2) - 1
        zz = z
        yy = y
        xx = x
        if a == 0:
            zz = z + sgn
        elif a == 1:
            yy = y + sgn
        else:
            xx = x + sgn
        if zz >= 0 and zz < D and yy >= 0 and yy < H and xx >= 0 and xx < W:
            if occ[zz, yy, xx] != wp.uint8(0):
                acc = acc + delta[zz, yy, xx]
                n += 1
    if n > 0:
        out[z, y, x] = acc * (decay / float(n))
    else:
        out[z, y, x] = wp.vec3(0.0, 0.0, 0.0)


@wp.kernel
def _apply_kernel(ori: wp.array3d(dtype=wp.vec3), delta: wp.array3d(dtype=wp.vec3),
                  cells: wp.array(dtype=wp.vec3i), out: wp.array3d(dtype=wp.vec3)):
    i = wp.tid()
    c = cells[i]
    v = ori[c[0], c[1], c[2]] + delta[c[0], c[1], c[2]]
    L = wp.length(v)
    if L > 1.0e-6:
        out[c[0], c[1], c[2]] = v / L
    else:
        out[c[0], c[1], c[2]] = ori[c[0], c[1], c[2]]


@wp.kernel
def _contain_kernel(ori: wp.array3d(dtype=wp.vec3), occ: wp.array3d(dtype=wp.uint8),
                    cells: wp.array(dtype=wp.vec3i), radius: int, half_space: float, min_length: float,
                    out: wp.array3d(dtype=wp.vec3)):
    i = wp.tid()
    c = cells[i]
    z = c[0]
    y = c[1]
    x = c[2]
    D = occ.shape[0]
    H = occ.shape[1]
    W = occ.shape[2]
    g = wp.vec3(0.0, 0.0, 0.0)
    for dz in range(-radius, radius + 1):
        for dy in range(-radius, radius + 1):
            for dx in range(-radius, radius + 1):
                zz = z + dz
                yy = y + dy
                xx = x + dx
                if zz >= 0 and zz < D and yy >= 0 and yy < H and xx >= 0 and xx < W:
                    if occ[zz, yy, xx] != wp.uint8(0):
                        r2 = float(dx * dx + dy * dy + dz * dz)
                        if r2 > 0.0:
                            # voxel offsets (x, y, z) -> world directions (x, -y, -z)
                            g = g + wp.vec3(float(dx), -float(dy), -float(dz)) / r2
    d = ori[z, y, x]
    L = wp.length(g)
    if L > 1.0e-6:
        n = g / L
        k = wp.min(L / half_space, 1.0)
        a = wp.dot(d, n)
        if a < 0.0:
            d = d - (k * a) * n
    m = wp.length(d)
    if m >= min_length:
        out[z, y, x] = d / m
    else:
        out[z, y, x] = wp.vec3(0.0, 0.0, 0.0)


# ----------------------------------------------------------------------------- checks
def _u8(t: torch.Tensor, name: str, dim: int) -> torch.Tensor:
    if not isinstance(t, torch.Tensor) or t.dim() != dim:
        raise ValueError(f"{name} must be a {dim}-D tensor, got {getattr(t, 'shape', type(t))}")
    return (t != 0).to(torch.uint8).contiguous()


def _vec_field(t: torch.Tensor, shape, name: str) -> torch.Tensor:
    if not isinstance(t, torch.Tensor) or tuple(t.shape) != tuple(shape) + (3,):
        raise ValueError(f"{name} must be {tuple(shape) + (3,)}, got {tuple(getattr(t, 'shape', ()))}")
    return t.to(torch.float32).contiguous()


def _column_map(t, hw, dtype, device, name: str) -> torch.Tensor:
    t = torch.as_tensor(t, device=device)
    if tuple(t.shape[:2]) != tuple(hw):
        raise ValueError(f"{name} must have shape {tuple(hw)} (H, W), got {tuple(t.shape)}")
    return t.to(dtype).contiguous()


def cells_of(mask: torch.Tensor) -> torch.Tensor:
    """(K, 3) int32 ``(z, y, x)`` indices of the nonzero voxels of a (D, H, W) mask."""
    return torch.nonzero(mask).to(torch.int32).contiguous()


# ----------------------------------------------------------------------------- wrappers
def visible_span(occupancy: torch.Tensor, zlim) -> Tuple[torch.Tensor, torch.Tensor]:
    """First and last visible occupied voxel of every column.

    Args:
        occupancy: (D, H, W) occupancy (nonzero = hair).
        zlim: (H, W) occluder depth per column in voxel units (``D`` for none).
    Returns:
        ``(front, back)``: (H, W) int32 z indices, ``-1`` where the column shows no hair.
    """
    occ = _u8(occupancy, "occupancy", 3)
    D, H, W = occ.shape
    lim = _column_map(zlim, (H, W), torch.float32, occ.device, "zlim")
    front = torch.empty((H, W), dtype=torch.int32, device=occ.device)
    back = torch.empty_like(front)
    with torch_stream_scope(occ.device):
        wp.launch(_span_kernel, dim=(H, W), inputs=[to_warp(occ), to_warp(lim)],
                  outputs=[to_warp(front), to_warp(back)], device=warp_device(occ.device))
    return front, back


def edit_outline(occupancy: torch.Tensor, carve, zlim, lo, hi, body: torch.Tensor
                 ) -> Tuple[torch.Tensor, torch.Tensor]:
    """Carve visible voxels of some columns and add a depth range to others.

    Args:
        occupancy: (D, H, W) occupancy.
        carve: (H, W) bool, columns whose visible voxels are removed.
        zlim: (H, W) occluder depth per column (voxel units).
        lo, hi: (H, W) int z range added per column (inclusive; ``lo > hi`` adds nothing).
        body: (D, H, W) bool, voxels that never receive hair (inside the bust).
    Returns:
        ``(occupancy, added)``: (D, H, W) uint8 each; ``added`` flags the new voxels.
    """
    occ = _u8(occupancy, "occupancy", 3)
    D, H, W = occ.shape
    dev = occ.device
    bod = _u8(body.to(dev), "body", 3)
    if bod.shape != occ.shape:
        raise ValueError(f"body must be {tuple(occ.shape)}, got {tuple(bod.shape)}")
    cv = _column_map(carve, (H, W), torch.uint8, dev, "carve")
    lim = _column_map(zlim, (H, W), torch.float32, dev, "zlim")
    lo_t = _column_map(lo, (H, W), torch.int32, dev, "lo")
    hi_t = _column_map(hi, (H, W), torch.int32, dev, "hi")
    out = torch.empty_like(occ)
    added = torch.empty_like(occ)
    with torch_stream_scope(dev):
        wp.launch(_outline_kernel, dim=(D, H, W),
                  inputs=[to_warp(occ), to_warp(cv), to_warp(lim), to_warp(lo_t), to_warp(hi_t), to_warp(bod)],
                  outputs=[to_warp(out), to_warp(added)], device=warp_device(dev))
    return out, added


def extend_orientation(orientation: torch.Tensor, known: torch.Tensor, unknown: torch.Tensor,
                       max_iters: int = 64) -> Tuple[torch.Tensor, torch.Tensor]:
    """Grow directions from ``known`` voxels into ``unknown`` ones (Jacobi, 26-neighbours).

    Args:
        orientation: (D, H, W, 3) unit directions (read where ``known``).
        known: (D, H, W) bool, voxels whose direction is given.
        unknown: (D, H, W) bool, voxels to fill.
        max_iters: sweeps at most (each reaches one voxel further).
    Returns:
        ``(orientation, filled)``: the field with the reached unknown voxels set, and the
        (D, H, W) bool of unknown voxels that were reached.
    """
    kn = _u8(known, "known", 3)
    ori = _vec_field(orientation, kn.shape, "orientation").clone()
    todo = _u8(unknown.to(kn.device), "unknown", 3) & (1 - kn)
    cells = cells_of(todo)
    if cells.shape[0] == 0:
        return ori, torch.zeros_like(kn, dtype=torch.bool)
    dev = warp_device(kn.device)
    ori_b, kn_b = ori.clone(), kn.clone()
    w_cells = to_warp(cells, wp.vec3i)
    with torch_stream_scope(kn.device):
        for _ in range(int(max_iters)):
            wp.launch(_extend_kernel, dim=cells.shape[0],
                      inputs=[to_warp(ori, wp.vec3), to_warp(kn), w_cells],
                      outputs=[to_warp(ori_b, wp.vec3), to_warp(kn_b)], device=dev)
            ori, ori_b = ori_b, ori  # voxels off the list are equal in both buffers
            kn, kn_b = kn_b, kn
            if bool((kn[cells[:, 0].long(), cells[:, 1].long(), cells[:, 2].long()] != 0).all()):
                break
    return ori, (kn != 0) & todo.bool()


def lift_directions(orientation: torch.Tensor, occupancy: torch.Tensor, zlim, photo_dir, confidence,
                    min_conf: float, layers: int = 2, max_dz: float = 1.0, surface_dz=None
                    ) -> Tuple[torch.Tensor, torch.Tensor]:
    """Photo direction targets for the front layers of the visible hair (rule 4 of the module).

    Args:
        orientation: (D, H, W, 3) world-frame unit directions.
        occupancy: (D, H, W) occupancy.
        zlim: (H, W) occluder depth per column (voxel units).
        photo_dir: (H, W, 2) unit 2-D photo direction per column, (world x, world y).
        confidence: (H, W) photo orientation confidence per column.
        min_conf: columns below it are left alone.
        layers: visible occupied voxels per column that are fixed (front first).
        max_dz: the kept depth component is clamped to ``[-max_dz, max_dz]`` (1: kept as is).
        surface_dz: optional (H, W) float depth component per column (NaN: none) used
            instead of the predicted one (the slope of the visible surface), also clamped.
    Returns:
        ``(fixed, delta)``: (D, H, W) bool fixed voxels, (D, H, W, 3) their corrections.
    """
    occ = _u8(occupancy, "occupancy", 3)
    D, H, W = occ.shape
    dev = occ.device
    ori = _vec_field(orientation.to(dev), occ.shape, "orientation")
    lim = _column_map(zlim, (H, W), torch.float32, dev, "zlim")
    pd = _column_map(photo_dir, (H, W), torch.float32, dev, "photo_dir")
    if pd.shape != (H, W, 2):
        raise ValueError(f"photo_dir must be ({H}, {W}, 2), got {tuple(pd.shape)}")
    cf = _column_map(confidence, (H, W), torch.float32, dev, "confidence")
    if surface_dz is None:
        sdz = torch.zeros((H, W), dtype=torch.float32, device=dev)
        sok = torch.zeros((H, W), dtype=torch.uint8, device=dev)
    else:
        sdz = _column_map(surface_dz, (H, W), torch.float32, dev, "surface_dz")
        sok = torch.isfinite(sdz).to(torch.uint8).contiguous()
        sdz = torch.nan_to_num(sdz, nan=0.0).contiguous()
    fixed = torch.zeros_like(occ)
    delta = torch.zeros_like(ori)
    with torch_stream_scope(dev):
        wp.launch(_lift_kernel, dim=(H, W),
                  inputs=[to_warp(ori, wp.vec3), to_warp(occ), to_warp(lim), to_warp(pd, wp.vec2), to_warp(cf),
                          float(min_conf), int(layers), float(max_dz), to_warp(sdz), to_warp(sok)],
                  outputs=[to_warp(fixed), to_warp(delta, wp.vec3)], device=warp_device(dev))
    return fixed.bool(), delta


def diffuse_correction(orientation: torch.Tensor, occupancy: torch.Tensor, fixed: torch.Tensor,
                       delta: torch.Tensor, iters: int = 24, decay: float = 0.9) -> torch.Tensor:
    """Spread the corrections of the fixed voxels over the occupied volume and apply them.

    Args:
        orientation: (D, H, W, 3) unit directions.
        occupancy: (D, H, W) occupancy; only occupied voxels change.
        fixed: (D, H, W) bool, voxels whose correction is given (kept every sweep).
        delta: (D, H, W, 3) corrections (read where ``fixed``).
        iters: Jacobi sweeps; ``decay`` in [0, 1]: the fraction a correction keeps per voxel.
    Returns:
        (D, H, W, 3) float32, ``normalize(orientation + diffused delta)`` on occupied voxels,
        ``orientation`` elsewhere.
    """
    occ = _u8(occupancy, "occupancy", 3)
    dev = occ.device
    ori = _vec_field(orientation.to(dev), occ.shape, "orientation")
    fx = _u8(fixed.to(dev), "fixed", 3) & occ
    d = _vec_field(delta.to(dev), occ.shape, "delta") * fx[..., None]
    if not 0.0 <= float(decay) <= 1.0:
        raise ValueError(f"decay must be in [0, 1], got {decay}")
    cells = cells_of(occ)
    out = ori.clone()
    if cells.shape[0] == 0:
        return out
    wdev = warp_device(dev)
    w_cells = to_warp(cells, wp.vec3i)
    d_b = d.clone()
    with torch_stream_scope(dev):
        for _ in range(int(iters)):
            wp.launch(_diffuse_kernel, dim=cells.shape[0],
                      inputs=[to_warp(d, wp.vec3), to_warp(occ), to_warp(fx), w_cells, float(decay)],
                      outputs=[to_warp(d_b, wp.vec3)], device=wdev)
            d, d_b = d_b, d
        wp.launch(_apply_kernel, dim=cells.shape[0], inputs=[to_warp(ori, wp.vec3), to_warp(d, wp.vec3), w_cells],
                  outputs=[to_warp(out, wp.vec3)], device=wdev)
    return out


def _half_space_pull(radius: int) -> float:
    """|sum of offset / |offset|^2| over the occupied half of a (2r+1)^3 window: the inward
    pull of a voxel on a flat boundary (the pull's full-strength scale)."""
    r = torch.arange(-radius, radius + 1, dtype=torch.float64)
    z, y, x = torch.meshgrid(r, r, r, indexing="ij")
    r2 = x * x + y * y + z * z
    keep = (z > 0) & (r2 > 0)
    return float((z[keep] / r2[keep]).sum())


def contain_directions(orientation: torch.Tensor, occupancy: torch.Tensor, radius: int = 2,
                       min_length: float = 0.25) -> torch.Tensor:
    """Directions turned so that strands following them stay inside the volume.

    For every occupied voxel the *pull* ``g = sum occ(v + o) o / |o|^2`` over the offsets
    ``o`` of its (2r+1)^3 window points into the volume (zero deep inside it, strongest at a
    boundary). A direction ``d`` with an outward part (``d . n < 0``, ``n = g / |g|``) loses
    ``k`` of it, ``d' = d - k (d . n) n`` with ``k = min(|g| / g_flat, 1)`` (``g_flat`` the
    pull at a flat boundary), and is renormalised; what keeps less than ``min_length``
    (a direction straight out of the volume: the hair's end) becomes zero, so growth stops
    there. Offsets are turned into world directions (voxel y and z run against world y, z).

    Args:
        orientation: (D, H, W, 3) world-frame unit directions.
        occupancy: (D, H, W) occupancy.
    Returns:
        (D, H, W, 3) float32, changed on occupied voxels only.
    """
    occ = _u8(occupancy, "occupancy", 3)
    dev = occ.device
    ori = _vec_field(orientation.to(dev), occ.shape, "orientation")
    out = ori.clone()
    cells = cells_of(occ)
    if cells.shape[0] == 0:
        return out
    with torch_stream_scope(dev):
        wp.launch(_contain_kernel, dim=cells.shape[0],
                  inputs=[to_warp(ori, wp.vec3), to_warp(occ), to_warp(cells, wp.vec3i), int(radius),
                          _half_space_pull(int(radius)), float(min_length)],
                  outputs=[to_warp(out, wp.vec3)], device=warp_device(dev))
    return out
