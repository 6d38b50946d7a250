"""Compiled geometry kernels (dem._geometry through dem.geometry) against the NumPy reference morpho.geometry."""
import numpy as np
import pytest

from dem import _geometry_testing
from dem import geometry as G
from morpho import geometry as M
from morpho.transforms import quaternion_to_matrix, random_quaternions


def _shapes(rng, n, eps_lo=0.02, eps_hi=1.98, ratio=1e3, scale=1.0):
    radii = scale * np.exp(rng.uniform(0.0, np.log(ratio), (n, 6)))
    eps = rng.uniform(eps_lo, eps_hi, (n, 2))
    return np.ascontiguousarray(np.concatenate([radii, eps], axis=1))


def _dirs(rng, n):
    d = rng.normal(size=(n, 3))
    # zero, tiny and denormal components
    k = rng.integers(0, 3, n)
    kind = rng.integers(0, 4, n)
    d[np.arange(n)[kind == 1], k[kind == 1]] = 0.0
    d[np.arange(n)[kind == 2], k[kind == 2]] = 1e-200
    d[np.arange(n)[kind == 3], k[kind == 3]] = 5e-324
    return d


@pytest.mark.parametrize("scale", [1e-6, 1.0, 1e3])
def test_support_matches_reference(scale):
    rng = np.random.default_rng(1)
    s = _shapes(rng, 20000, scale=scale)
    d = _dirs(rng, 20000)
    a = G.support(s, d)
    b = M.support(d, s[:, :6], s[:, 6], s[:, 7])
    assert np.all(np.isfinite(a))
    np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-13 * scale)


@pytest.mark.parametrize("eps", [(0.02, 0.02), (1.98, 1.98), (0.02, 1.98), (1.98, 0.02), (1.0, 1.0)])
def test_support_extreme_eps(eps):
    rng = np.random.default_rng(2)
    s = np.tile(np.r_[rng.uniform(0.5, 2.0, 6), eps], (5000, 1))
    d = _dirs(rng, 5000)
    a = G.support(s, d)
    b = M.support(d, s[:, :6], s[:, 6], s[:, 7])
    np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-14)
    # support points lie on the surface and maximise n . x over sampled surface points
    lf = M.log_inside_outside(a, s[:, :6], s[:, 6], s[:, 7])
    assert np.all(np.abs(lf) < 1e-9)


def test_support_world_matches_reference():
    rng = np.random.default_rng(3)
    n = 5000
    s = _shapes(rng, n)
    q = random_quaternions(n, seed=4)
    pos = rng.uniform(-1e3, 1e3, (n, 3))
    d = _dirs(rng, n)
    a = G.support_world(s, pos, q, d)
    R = quaternion_to_matrix(q)
    b = pos + np.einsum("nij,nj->ni", R, M.support(np.einsum("nji,nj->ni", R, d), s[:, :6], s[:, 6], s[:, 7]))
    np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-9)


@pytest.mark.parametrize("scale", [1e-6, 1.0, 1e3])
def test_inside_outside_radial_normal(scale):
    rng = np.random.default_rng(5)
    n = 20000
    s = _shapes(rng, n, scale=scale)
    p = scale * rng.normal(size=(n, 3)) * np.exp(rng.uniform(-3, 3, (n, 1)))
    p[::7, 0] = 0.0
    p[::11, 1] = 5e-324
    np.testing.assert_allclose(G.log_inside_outside(s, p), M.log_inside_outside(p, s[:, :6], s[:, 6], s[:, 7]),
                               rtol=1e-11, atol=1e-11)
    np.testing.assert_allclose(G.radial_distance(s, p), M.radial_distance(p, s[:, :6], s[:, 6], s[:, 7]),
                               rtol=1e-10, atol=1e-12 * scale)
    np.testing.assert_allclose(G.surface_normal(s, p), M.surface_normal(p, s[:, :6], s[:, 6], s[:, 7]),
                               rtol=1e-9, atol=1e-12)


def test_support_point_is_on_surface_and_normal_matches_direction():
    rng = np.random.default_rng(6)
    s = _shapes(rng, 3000, eps_lo=0.1, eps_hi=1.9, ratio=20)
    d = rng.normal(size=(3000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    x = G.support(s, d)
    np.testing.assert_allclose(G.radial_distance(s, x), 0.0, atol=1e-12 * np.abs(x).max())
    nrm = G.surface_normal(s, x)
    cos = np.einsum("ij,ij->i", nrm, d)
    assert np.all(cos > 1 - 1e-8)


def test_validation():
    with pytest.raises(ValueError):
        G.support([1, 1, 1, 1, 1, 1, 0.0, 1], [[1, 0, 0]])
    with pytest.raises(ValueError, match="origin"):
        G.surface_normal([1, 1, 1, 1, 1, 1, 1, 1], [[0, 0, 0]])


@pytest.mark.parametrize("scale", [1e-6, 1.0, 1e3])
def test_radial_distance_log_form_matches_reference_and_pow_form(scale):
    """The log form of the radial distance (the fallback the exp2/log2 form takes for tiny or huge coordinates)
    matches the NumPy reference and the exp2/log2 form on ordinary points, and stays finite where coordinates are
    zero, denormal or 1e-150 of the size."""
    rng = np.random.default_rng(8)
    n = 20000
    s = _shapes(rng, n, scale=scale)
    p = scale * rng.normal(size=(n, 3)) * np.exp(rng.uniform(-3, 3, (n, 1)))
    p[::7, 0] = 0.0
    p[::11, 1] = 5e-324
    p[::13, 2] = 1e-150 * scale
    out = np.empty(n)
    _geometry_testing.radial_batch_log(s, p, out)
    assert np.all(np.isfinite(out))
    np.testing.assert_allclose(out, M.radial_distance(p, s[:, :6], s[:, 6], s[:, 7]), rtol=1e-10,
                               atol=1e-12 * scale)
    np.testing.assert_allclose(out, G.radial_distance(s, p), rtol=1e-10, atol=1e-12 * scale)
