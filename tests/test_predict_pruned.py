"""The pruned decoder (coarse to fine inside the visual hull, lazy latent) against the
dense one on a small grid: the voxels it decodes carry the dense values, the occupancy it
finds is the dense one, and it decodes far fewer voxels."""
import pytest
import torch

from kernels.grid import HairGrid
from nets.irhairnet import IRHairNet, IRHairNetConfig, column_mask_for, encode_inputs, predict_fields

G1 = HairGrid.default()


def _smooth_inputs(seed=0):
    """Low-frequency orientation, a blob-shaped mask, a smooth bust depth and luminance."""
    g = torch.Generator().manual_seed(seed)
    y, x = torch.meshgrid(torch.linspace(-1, 1, 256), torch.linspace(-1, 1, 256), indexing="ij")
    a, b = torch.rand(2, generator=g) * 3
    theta = torch.sin(a * x + 1.0) + torch.cos(b * y)
    mask = ((x / 0.6) ** 2 + ((y + 0.2) / 0.5) ** 2) < 1
    bust = torch.where(((x / 0.35) ** 2 + ((y - 0.3) / 0.6) ** 2) < 1, 60.0 + 20 * y, 96.0)
    yy, xx = torch.meshgrid(torch.linspace(-1, 1, 512), torch.linspace(-1, 1, 512), indexing="ij")
    lum = 0.5 + 0.3 * torch.sin(3 * xx) * torch.cos(2 * yy)
    d = torch.stack([torch.cos(theta), torch.sin(theta)], -1)
    return encode_inputs(d, bust, mask=mask, luminance=lum), mask, bust


@pytest.fixture(scope="module")
def model_and_inputs():
    """A tiny IRHairNet whose latent has the x1 grid's shape (so the lazy latent is used),
    its occupancy logit scaled to a trained net's spread (std 4) and shifted so that about
    6 % of the hull is hair."""
    torch.manual_seed(0)
    m = IRHairNet(IRHairNetConfig.tiny(image_size=256, base_depth=12)).set_stage("fine").eval()
    assert tuple(m.coarse.latent_shape) == G1.shape and m.coarse.supports_lazy
    ins, mask, bust = _smooth_inputs()
    cols = column_mask_for(mask, G1, occluder_depth=bust)
    vm = torch.zeros(G1.shape, dtype=torch.bool)
    vm[36:60, 24:104] = True
    occ, _ = predict_fields(m, ins, G1, column_mask=cols, voxel_mask=vm, mask_orientation=False)
    sel = vm & cols[None]
    logit = torch.logit(occ[sel].clamp(1e-7, 1 - 1e-7)).double()
    k = 4.0 / float(logit.std())
    with torch.no_grad():
        last = m.fine_occ[-1]
        last.weight *= k
        last.bias.copy_(k * (last.bias - torch.quantile(logit, 0.94).float()))
    return m, ins, cols, vm


@pytest.mark.parametrize("levels", [1, 2])
def test_lazy_latent_equals_the_dense_latent(model_and_inputs, levels):
    """The last level, or the last two (the CPU default: the coarser one evaluated only at
    the voxels the last one's upsampling reads), per voxel against the dense latent."""
    m = model_and_inputs[0]
    ins = model_and_inputs[1]
    x = ins["coarse"]
    assert m.coarse.lazy_levels("cpu") == 2 and m.coarse.lazy_levels("cuda") == 1
    with torch.no_grad():
        dense = m.coarse(x)[0]
        lazy = m.coarse.forward_lazy(x, lazy_levels=levels)
        idx = torch.stack([torch.randint(0, n, (500,), generator=torch.Generator().manual_seed(k))
                           for k, n in enumerate(G1.shape)], -1)
        idx[:3] = torch.tensor([[0, 0, 0], [95, 127, 127], [0, 127, 64]])  # faces: the border padding
        got = torch.cat([lazy.at(idx[:250]), lazy.at(idx[250:])])  # the second call reuses filled voxels
    torch.testing.assert_close(got, dense[:, idx[:, 0], idx[:, 1], idx[:, 2]].t(), atol=2e-5, rtol=1e-4)
    if levels == 2:  # the coarser level was filled only where needed
        done = lazy._levels[1].done
        assert 0 < int(done.sum()) < done.numel()


@pytest.mark.parametrize("flip", [False, True])
def test_pruned_matches_dense(model_and_inputs, flip):
    m, ins, cols, vm = model_and_inputs
    kw = dict(column_mask=cols, voxel_mask=vm, flip_average=flip)
    occ_d, ori_d = predict_fields(m, ins, G1, method="dense", **kw)
    occ_p, ori_p = predict_fields(m, ins, G1, method="pruned", **kw)
    hull = vm & cols[None]
    a, b = occ_d >= 0.5, occ_p >= 0.5
    assert 0.01 < a[hull].float().mean() < 0.2  # a boundary to find
    iou = float((a & b).sum() / (a | b).sum())
    assert iou >= 0.99
    decoded = occ_p > 0
    torch.testing.assert_close(occ_p[decoded], occ_d[decoded], atol=1e-5, rtol=1e-4)
    both = a & b
    assert float((ori_p[both] - ori_d[both]).norm(dim=-1).max()) < 1e-4
    assert torch.all(ori_p[~b] == 0) and torch.all(occ_p[~hull] == 0)
    # far fewer voxels decoded than the hull holds
    assert int(decoded.sum()) < 0.5 * int(hull.sum())


def test_pruned_without_masks_and_errors(model_and_inputs):
    m, ins, _, _ = model_and_inputs
    occ_d, _ = predict_fields(m, ins, G1, method="dense", fine=False)
    occ_p, _ = predict_fields(m, ins, G1, method="pruned", fine=False)
    a, b = occ_d >= 0.5, occ_p >= 0.5
    assert float((a & b).sum() / (a | b).sum()) >= 0.99
    with pytest.raises(ValueError, match="method"):
        predict_fields(m, ins, G1, method="sparse")
