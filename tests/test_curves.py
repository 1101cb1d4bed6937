"""kernels.curves against plain numpy references."""
import numpy as np
import pytest
import torch

from kernels.curves import blend_guides, resample_curves, transport_frames


def _walks(seed, S=30, M=17, step=0.01):
    rng = np.random.default_rng(seed)
    return np.cumsum(rng.normal(size=(S, M, 3)) * step, axis=1).astype(np.float32)


def reference_blend(roots, guides, idx, w, scale, M):
    S, k = idx.shape
    L = guides.shape[1]
    out = np.zeros((S, M, 3))
    for s in range(S):
        for m in range(M):
            t = m / max(M - 1, 1)
            acc = np.zeros(3)
            for j in range(k):
                pos = np.clip(t * scale[s, j], 0, L - 1)
                i0 = min(int(pos), L - 2)
                f = pos - i0
                g = guides[idx[s, j]]
                acc += w[s, j] * (g[i0] * (1 - f) + g[i0 + 1] * f)
            out[s, m] = roots[s] + acc
    return out


def reference_frames(c, ref):
    S, M, _ = c.shape
    T = np.zeros((S, M, 3))
    N = np.zeros((S, M, 3))
    for s in range(S):
        for j in range(M):
            d = c[s, min(j + 1, M - 1)] - c[s, max(j - 1, 0)]
            T[s, j] = d / np.linalg.norm(d)
        n = ref[s] - np.dot(ref[s], T[s, 0]) * T[s, 0]
        if np.linalg.norm(n) < 1e-4:
            n = np.cross(T[s, 0], [1.0, 0.0, 0.0])
        n /= np.linalg.norm(n)
        for j in range(M):
            n = n - np.dot(n, T[s, j]) * T[s, j]
            n /= np.linalg.norm(n)
            N[s, j] = n
    return T, N, np.cross(T, N)


def test_blend_matches_reference(device):
    rng = np.random.default_rng(0)
    guides = _walks(1, S=12, M=9)
    guides -= guides[:, :1]
    S, k, M = 40, 4, 13
    roots = rng.normal(size=(S, 3)).astype(np.float32)
    idx = rng.integers(0, 12, (S, k))
    w = rng.random((S, k)).astype(np.float32)
    w /= w.sum(1, keepdims=True)
    scale = rng.uniform(0.0, 12.0, (S, k)).astype(np.float32)  # some run past the guide's end
    out = blend_guides(torch.from_numpy(roots).to(device), torch.from_numpy(guides).to(device),
                       torch.from_numpy(idx).to(device), torch.from_numpy(w).to(device),
                       torch.from_numpy(scale).to(device), M)
    assert out.device.type == device and out.shape == (S, M, 3)
    np.testing.assert_allclose(out.cpu().numpy(), reference_blend(roots, guides, idx, w, scale, M), atol=1e-5)
    np.testing.assert_allclose(out.cpu().numpy()[:, 0], roots, atol=1e-6)  # guides are root-relative


def test_resample_matches_interp(device):
    c = _walks(2)
    c[3, 5] = c[3, 4]  # a zero-length segment
    arc = np.concatenate([np.zeros((len(c), 1)), np.cumsum(np.linalg.norm(np.diff(c.astype(np.float64), axis=1),
                                                                          axis=2), 1)], 1)
    keep = arc[:, -1] * np.random.default_rng(3).uniform(0.2, 1.3, len(c))  # > length is clamped
    keep[0] = 0.0
    out = resample_curves(torch.from_numpy(c).to(device), torch.from_numpy(keep).to(device), 11)
    assert out.device.type == device and out.shape == (len(c), 11, 3)
    for i in range(len(c)):
        s = np.linspace(0, min(keep[i], arc[i, -1]), 11)
        ref = np.stack([np.interp(s, arc[i], c[i, :, k]) for k in range(3)], axis=1)
        np.testing.assert_allclose(out[i].cpu().numpy(), ref, atol=2e-6)


def test_frames_match_reference(device):
    c = _walks(4)
    rng = np.random.default_rng(5)
    ref = rng.normal(size=(len(c), 3)).astype(np.float32)
    t0 = c[2, 1] - c[2, 0]
    ref[2] = 2.0 * t0  # parallel to the first tangent: falls back to T x (+x)
    T, N, B = transport_frames(torch.from_numpy(c).to(device), torch.from_numpy(ref).to(device))
    rT, rN, rB = reference_frames(c.astype(np.float64), ref.astype(np.float64))
    for a, b in ((T, rT), (N, rN), (B, rB)):
        assert a.device.type == device
        np.testing.assert_allclose(a.cpu().numpy(), b, atol=1e-4)
    n = N.cpu().numpy()
    np.testing.assert_allclose(np.sum(n * T.cpu().numpy(), -1), 0, atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1, atol=1e-5)


def test_bad_input():
    c = _walks(6)
    with pytest.raises(ValueError, match="keep"):
        resample_curves(c, np.ones(3), 5)
    with pytest.raises(ValueError, match="curves"):
        resample_curves(c[:, :1], np.ones(len(c)), 5)
    with pytest.raises(ValueError, match="ref"):
        transport_frames(c, np.ones((2, 3), np.float32))
    with pytest.raises(ValueError, match="guide indices"):
        blend_guides(np.zeros((2, 3)), c, np.full((2, 1), 99), np.ones((2, 1)), np.ones((2, 1)), 4)
    with pytest.raises(ValueError, match="idx, weights"):
        blend_guides(np.zeros((2, 3)), c, np.zeros((2, 1)), np.ones((2, 2)), np.ones((2, 1)), 4)
