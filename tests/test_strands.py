"""Strands container: invariants, views, resampling and transforms."""
import numpy as np
import pytest
import torch

from kernels.strands import Strands, StrandsError


def random_strands(rng, n=50, max_len=30, allow_single=True):
    lens = rng.integers(1 if allow_single else 2, max_len, size=n)
    pts = []
    for L in lens:
        steps = rng.normal(size=(L, 3)) * 0.01
        pts.append(np.cumsum(steps, axis=0) + rng.normal(size=3))
    return Strands.from_list(pts), pts


def test_csr_basics():
    rng = np.random.default_rng(0)
    s, pts = random_strands(rng)
    assert s.num_strands == len(pts)
    assert s.num_points == sum(len(p) for p in pts)
    for i, p in enumerate(pts):
        np.testing.assert_allclose(s[i], p.astype(np.float32))
    np.testing.assert_array_equal(s.counts, [len(p) for p in pts])
    np.testing.assert_array_equal(s.strand_ids()[s.offsets[:-1]], np.arange(len(pts)))
    ref_len = [np.linalg.norm(np.diff(p.astype(np.float32), axis=0), axis=1).sum() for p in pts]
    np.testing.assert_allclose(s.lengths(), ref_len, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(s.bbox(), [np.concatenate(pts).min(0), np.concatenate(pts).max(0)], rtol=1e-6)


@pytest.mark.parametrize("offsets,points,msg", [
    ([1, 3], np.zeros((3, 3)), "offsets\\[0\\]"),
    ([0, 2], np.zeros((3, 3)), "point count"),
    ([0, 3, 2, 3], np.zeros((3, 3)), "non-decreasing"),
])
def test_invalid_csr(offsets, points, msg):
    with pytest.raises(StrandsError, match=msg):
        Strands(points, offsets)


def test_check_finite():
    s = Strands.from_list([np.zeros((3, 3)), np.array([[0, 0, 0], [np.nan, 0, 0]])])
    with pytest.raises(StrandsError, match="strand 1"):
        s.check_finite()


def test_padded_round_trip():
    rng = np.random.default_rng(1)
    s, pts = random_strands(rng)
    padded, lengths = s.to_padded()
    assert padded.shape == (s.num_strands, max(len(p) for p in pts), 3)
    for i, p in enumerate(pts):
        np.testing.assert_allclose(padded[i, : len(p)], p.astype(np.float32))
        assert np.all(padded[i, len(p):] == 0)
    assert Strands.from_padded(padded, lengths).equals(s)


def test_subset_concat_filter():
    rng = np.random.default_rng(2)
    s, pts = random_strands(rng, n=20)
    idx = np.array([5, 0, 19, 5])
    sub = s.subset(idx)
    for k, i in enumerate(idx):
        np.testing.assert_array_equal(sub[k], s[i])
    both = Strands.concatenate([s, sub])
    assert both.num_strands == 24 and np.array_equal(both[20], s[5])
    L = s.lengths()
    f = s.filter_by_length(min_length=np.median(L))
    assert f.num_strands == int((L >= np.median(L)).sum())
    mask = np.zeros(20, bool)
    mask[[1, 3]] = True
    assert s.subset(mask).equals(Strands.from_list([s[1], s[3]]))
    empty = Strands.from_lengths(np.zeros((2, 3)), [0, 2, 0])
    assert empty.compact().num_strands == 1


def test_resample_n_straight_line_is_exact():
    line = np.c_[np.linspace(0, 1, 7) ** 2, np.zeros(7), np.zeros(7)]  # uneven spacing on a line
    s = Strands.from_list([line, np.ones((1, 3))])
    for smooth in (False, True):
        r = s.resample(n=11, smooth=smooth)
        np.testing.assert_array_equal(r.counts, [11, 1])
        np.testing.assert_allclose(r[0][:, 0], np.linspace(0, 1, 11), atol=2e-3 if smooth else 1e-6)
        np.testing.assert_allclose(r[1], [[1, 1, 1]])


def test_resample_circle_smooth_beats_linear():
    """On a coarsely sampled circle the Catmull-Rom resampling stays much closer to the
    true curve than the polyline, and spacing is nearly uniform."""
    t = np.linspace(0, np.pi, 9)
    arc = np.c_[np.cos(t), np.sin(t), np.zeros_like(t)]
    s = Strands.from_list([arc])
    err = {}
    for smooth in (False, True):
        r = s.resample(n=200, smooth=smooth)[0]
        err[smooth] = np.abs(np.linalg.norm(r[:, :2], axis=1) - 1).max()
        gaps = np.linalg.norm(np.diff(r, axis=0), axis=1)
        assert gaps.std() / gaps.mean() < 0.05
    assert err[True] < err[False] / 5
    assert err[True] < 2e-3


def test_resample_step():
    line = np.c_[np.zeros(5), np.linspace(0, 0.1, 5), np.zeros(5)]
    r = Strands.from_list([line]).resample(step=0.03)
    np.testing.assert_allclose(r[0][:, 1], [0, 0.03, 0.06, 0.09], atol=1e-6)
    with pytest.raises(ValueError):
        Strands.from_list([line]).resample(step=-1)
    with pytest.raises(ValueError):
        Strands.from_list([line]).resample(n=5, step=0.1)


def test_transforms_and_flip():
    rng = np.random.default_rng(3)
    s, _ = random_strands(rng, n=10)
    a = np.deg2rad(30)
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    c = np.array([0.0, 1.7, 0.0])
    out = s.similarity(scale=1.1, rotation=R, translation=[0.01, 0, 0], center=c)
    ref = (1.1 * (s.points.astype(np.float64) - c) @ R.T) + c + [0.01, 0, 0]
    np.testing.assert_allclose(out.points, ref, atol=1e-5)
    np.testing.assert_allclose(out.lengths(), 1.1 * s.lengths(), rtol=1e-4)
    f = s.flipped_x(center_x=0.05)
    np.testing.assert_allclose(f.points[:, 0], 0.1 - s.points[:, 0], atol=1e-6)
    np.testing.assert_allclose(f.flipped_x(0.05).points, s.points, atol=1e-6)


def test_tangents():
    line = np.c_[np.linspace(0, 1, 4), np.zeros(4), np.zeros(4)]
    s = Strands.from_list([line, line[::-1], np.zeros((1, 3))])
    t = s.tangents()
    np.testing.assert_allclose(t[:4], [[1, 0, 0]] * 4)
    np.testing.assert_allclose(t[4:8], [[-1, 0, 0]] * 4)
    np.testing.assert_allclose(t[8], [0, 0, 0])


def test_torch_round_trip():
    rng = np.random.default_rng(4)
    s, _ = random_strands(rng)
    p, o = s.to_torch("cpu")
    assert p.dtype == torch.float32 and o.dtype == torch.int64
    assert Strands.from_torch(p, o).equals(s)


def test_to_torch_shares_writable_arrays_and_copies_read_only_ones():
    import warnings

    rng = np.random.default_rng(5)
    s, _ = random_strands(rng)
    p, _ = s.to_torch("cpu")
    p[0, 0] = 123.0  # zero-copy: the tensor is a view of s.points
    assert s.points[0, 0] == 123.0
    ro = Strands(s.points.copy(), s.offsets.copy())
    ro.points.flags.writeable = False
    ro.offsets.flags.writeable = False
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # torch warns on non-writable numpy arrays
        q, o = ro.to_torch("cpu")
    np.testing.assert_array_equal(q.numpy(), s.points)
    np.testing.assert_array_equal(o.numpy(), s.offsets)
    q[0, 0] = -1.0
    assert ro.points[0, 0] == 123.0
