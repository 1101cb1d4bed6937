"""kernels.curl against numpy references (CPU)."""
import numpy as np
import pytest

from kernels.curl import braid_paths, curl_paths, helix_length_factor, smooth_paths


def _smooth(x):
    x = np.clip(x, 0, 1)
    return x * x * (3 - 2 * x)


def _seed(t, r):
    n = r - (r @ t) * t
    if np.linalg.norm(n) < 1e-4:
        n = np.cross(t, [1.0, 0, 0])
    return n / np.linalg.norm(n)


def _walk(path, L, n):
    """Positions and segment indices at n equal arc steps over [0, L] of a polyline."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    arc = np.concatenate([[0], np.cumsum(seg)])
    t = L * np.arange(n) / max(n - 1, 1)
    k = np.clip(np.searchsorted(arc, t, side="right") - 1, 0, len(path) - 2)
    f = np.clip((t - arc[k]) / np.maximum(seg[k], 1e-30), 0, 1)
    return t, k, path[k] + f[:, None] * (path[k + 1] - path[k]), arc[-1]


def curl_ref(path, n, use, r0, P, ph, s0, ref, ramp, growth, e=1.0):
    L = min(use, np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
    t, k, p, _ = _walk(path, L, n)
    T = np.diff(path, axis=0)
    T /= np.linalg.norm(T, axis=1, keepdims=True)
    V = np.concatenate([T[:1], T[:-1] + T[1:], T[-1:]])  # vertex tangents
    V /= np.linalg.norm(V, axis=1, keepdims=True)
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    arc = np.concatenate([[0], np.cumsum(seg)])
    nrm = _seed(T[0], ref)
    out = []
    for j in range(n):
        f = np.clip((t[j] - arc[k[j]]) / seg[k[j]], 0, 1)
        tn = (1 - f) * V[k[j]] + f * V[k[j] + 1]
        tn /= np.linalg.norm(tn)
        nrm = nrm - (nrm @ tn) * tn
        nrm /= np.linalg.norm(nrm)
        b = np.cross(tn, nrm)
        u = t[j] - s0
        r = r0 * _smooth(u / ramp) * (1 + growth * t[j] / L)
        phi = 2 * np.pi * u / P + ph
        out.append(p[j] + r * (np.cos(phi) * nrm + e * np.sin(phi) * b))
    return np.array(out)


def _paths(rng, S=6):
    pts, offs = [], [0]
    for s in range(S):
        m = int(rng.integers(5, 40))
        d = np.cumsum(rng.normal(0, 0.2, (m, 3)) + [0, -1, 0.1], axis=0) * 0.004
        pts.append(d + rng.normal(0, 0.05, 3))
        offs.append(offs[-1] + m)
    return np.concatenate(pts).astype(np.float32), np.array(offs, np.int64)


def test_curl_matches_numpy_reference():
    rng = np.random.default_rng(0)
    P, O = _paths(rng)
    S = len(O) - 1
    n_out = rng.integers(2, 120, S)
    use = rng.uniform(0.01, 0.2, S).astype(np.float32)
    r = rng.uniform(0.002, 0.01, S).astype(np.float32)
    per = rng.uniform(0.01, 0.04, S).astype(np.float32)
    ph = rng.uniform(0, 6, S).astype(np.float32)
    s0 = rng.uniform(0, 0.02, S).astype(np.float32)
    ref = rng.normal(size=(S, 3)).astype(np.float32)
    e = rng.uniform(0, 1, S).astype(np.float32)
    e[0] = 1.0
    out, oo = curl_paths(P, O, n_out, use, r, per, ph, s0, ref, ramp=0.01, growth=0.3, ellipticity=e)
    out = out.numpy()
    assert oo.numpy().tolist() == np.concatenate([[0], np.cumsum(n_out)]).tolist()
    for s in range(S):
        want = curl_ref(P[O[s]:O[s + 1]].astype(np.float64), n_out[s], use[s], r[s], per[s], ph[s], s0[s],
                        ref[s].astype(np.float64), 0.01, 0.3, float(e[s]))
        np.testing.assert_allclose(out[oo[s]:oo[s + 1]], want, atol=2e-5)


def test_curl_on_a_line_is_a_helix_of_the_given_radius_and_period():
    path = np.stack([np.zeros(50), -np.linspace(0, 0.3, 50), np.zeros(50)], 1).astype(np.float32)
    out, _ = curl_paths(path, [0, 50], [3001], [0.3], [0.005], [0.02], [0.0], [0.0], [[1, 0, 0]], ramp=1e-6)
    out = out.numpy()
    rad = np.hypot(out[:, 0], out[:, 2])
    np.testing.assert_allclose(rad[10:], 0.005, atol=1e-5)
    ang = np.unwrap(np.arctan2(out[:, 2], out[:, 0]))
    turns = (ang[-1] - ang[0]) / (2 * np.pi)
    assert abs(abs(turns) - 0.3 / 0.02) < 0.05
    L = np.linalg.norm(np.diff(out[1:], axis=0), axis=1).sum()  # point 0: r = 0 (the ramp)
    assert abs(L / (0.3 * 2999 / 3000) - helix_length_factor(0.005, 0.02)) < 2e-3


def test_curl_on_a_line_with_ellipticity_zero_is_a_planar_wave():
    path = np.stack([np.zeros(50), -np.linspace(0, 0.3, 50), np.zeros(50)], 1).astype(np.float32)
    out, _ = curl_paths(path, [0, 50], [3001], [0.3], [0.01], [0.05], [0.0], [0.0], [[1, 0, 0]], ramp=1e-6,
                        ellipticity=0.0)
    out = out.numpy()
    assert np.abs(out[:, 2]).max() < 1e-6  # in the plane of the first normal (x)
    np.testing.assert_allclose(np.abs(out[:, 0]).max(), 0.01, atol=1e-5)
    L = np.linalg.norm(np.diff(out[1:], axis=0), axis=1).sum()
    # the planar wave's length factor: the exact elliptic integral by fine quadrature
    phi = np.linspace(0, 2 * np.pi, 20001)[:-1]
    exact = np.sqrt(1 + (2 * np.pi * 0.01 / 0.05) ** 2 * np.sin(phi) ** 2).mean()
    assert abs(L / (0.3 * 2999 / 3000) - exact) < 3e-3
    assert abs(helix_length_factor(0.01, 0.05, 0.0) - exact) < 1e-3
    assert helix_length_factor(0.01, 0.05, 0.0) < helix_length_factor(0.01, 0.05, 0.5) < helix_length_factor(0.01, 0.05)


def test_curl_rejects_bad_input():
    with pytest.raises(ValueError):
        curl_paths(np.zeros((3, 3)), [0, 2], [4], 1.0, 0.01, 0.0, 0.0, 0.0, np.zeros((1, 3)))
    with pytest.raises(ValueError):
        curl_paths(np.zeros((3, 3)), [0, 3], [4], 1.0, 0.01, -1.0, 0.0, 0.0, np.zeros((1, 3)))


def braid_ref(path, n, use, centre, cref, k, inner, g0, glen, w, per):
    L = min(use, np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
    total = np.linalg.norm(np.diff(path, axis=0), axis=1).sum()
    t, _, p, _ = _walk(path, L, n)
    cseg = np.linalg.norm(np.diff(centre, axis=0), axis=1)
    carc = np.concatenate([[0], np.cumsum(cseg)])
    T = np.diff(centre, axis=0) / cseg[:, None]
    Ns = [_seed(T[0], cref)]
    for q in range(1, len(T)):
        v = Ns[-1] - (Ns[-1] @ T[q]) * T[q]
        Ns.append(v / np.linalg.norm(v))
    out = []
    for j in range(n):
        g = _smooth((t[j] - g0) / glen)
        if g <= 0:
            out.append(p[j])
            continue
        tc = carc[-1] * t[j] / total
        q = int(np.clip(np.searchsorted(carc, tc, side="right") - 1, 0, len(centre) - 2))
        f = np.clip((tc - carc[q]) / cseg[q], 0, 1)
        c = centre[q] + f * (centre[q + 1] - centre[q])
        nc = Ns[q]
        bc = np.cross(T[q], nc)
        phi = 2 * np.pi * tc / per + 2 * np.pi * k / 3
        o = w * (np.sin(phi) * nc + 0.5 * np.sin(2 * phi) * bc) + inner[0] * nc + inner[1] * bc
        out.append((1 - g) * p[j] + g * (c + o))
    return np.array(out)


def test_braid_matches_numpy_reference():
    rng = np.random.default_rng(1)
    P, O = _paths(rng, 5)
    S = len(O) - 1
    M = 30
    centre = np.stack([np.cumsum(rng.normal(0, 0.1, (M, 3)) + [0, -1, 0], axis=0) * 0.005 for _ in range(2)]).astype(np.float32)
    cc = np.array([30, 17], np.int32)
    cref = rng.normal(size=(2, 3)).astype(np.float32)
    braid = rng.integers(0, 2, S).astype(np.int32)
    bundle = rng.integers(0, 3, S).astype(np.int32)
    inner = rng.normal(0, 0.002, (S, 2)).astype(np.float32)
    g0 = rng.uniform(0, 0.02, S).astype(np.float32)
    n_out = rng.integers(2, 80, S)
    use = np.full(S, 10.0, np.float32)
    out, oo = braid_paths(P, O, n_out, use, centre, cc, cref, braid, bundle, inner, g0, 0.01, 0.008, 0.05)
    out = out.numpy()
    for s in range(S):
        b = braid[s]
        want = braid_ref(P[O[s]:O[s + 1]].astype(np.float64), n_out[s], use[s], centre[b, :cc[b]].astype(np.float64),
                         cref[b].astype(np.float64), bundle[s], inner[s], g0[s], 0.01, 0.008, 0.05)
        np.testing.assert_allclose(out[oo[s]:oo[s + 1]], want, atol=2e-5)


def test_smooth_paths_matches_numpy_reference():
    rng = np.random.default_rng(2)
    P, O = _paths(rng, 7)
    half = rng.integers(0, 9, len(O) - 1)
    out = smooth_paths(P, O, half).numpy()
    for s in range(len(O) - 1):
        p = P[O[s]:O[s + 1]].astype(np.float64)
        n = len(p)
        for j in range(n):
            k = min(half[s], j, n - 1 - j)
            np.testing.assert_allclose(out[O[s] + j], p[j - k:j + k + 1].mean(0), atol=1e-6)
    assert np.array_equal(out[O[:-1]], P[O[:-1]])  # roots stay
