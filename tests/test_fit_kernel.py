"""The compiled fit kernel (morpho._fit_cy) against the NumPy oracle (morpho._fit_model.evaluate), and the
compiled Levenberg-Marquardt backend."""
import threading

import numpy as np
import pytest

from morpho import PolySuperellipsoid
from morpho import _fit_cy
from morpho import _fit_model as fm
from morpho import _fit_solvers as fs
from morpho.fit import fit_points, solid_iou
from morpho.transforms import quaternion_to_matrix, random_quaternions


def _compare(x, p, r0, cost, sw=None, rtol=1e-9):
    r, j = fm.evaluate(x, p, r0, cost, True)
    if sw is not None:
        r, j = r * sw, j * sw[:, None]
    rc, jc = fm.evaluate_compiled(x, p, r0, cost, True, sw=sw)
    assert rc.shape == r.shape and jc.shape == j.shape
    assert np.all(np.isfinite(rc)) and np.all(np.isfinite(jc))
    # absolute tolerance relative to the largest entry of each column (entries that cancel to ~0 compare in
    # absolute terms; the two implementations round differently)
    np.testing.assert_allclose(rc, r, rtol=rtol, atol=rtol * max(np.abs(r).max(), 1e-300))
    col = np.maximum(np.abs(j).max(axis=0), 1e-300)
    np.testing.assert_allclose(jc / col, j / col, rtol=rtol, atol=10 * rtol)
    r_only = fm.evaluate_compiled(x, p, r0, cost, False, sw=sw)
    np.testing.assert_array_equal(r_only, rc)  # the same C loop with and without the Jacobian


def _x(rng, eps=None, scale=1.0):
    e = rng.uniform(0.3, 1.7, 2) if eps is None else np.asarray(eps, dtype=np.float64)
    return np.r_[scale * rng.uniform(0.3, 2.0, 6), e, scale * rng.normal(0, 0.1, 3), rng.normal(0, 0.7, 3)]


@pytest.mark.parametrize("cost", fm.COSTS)
def test_compiled_matches_oracle_random(cost):
    rng = np.random.default_rng(11)
    for _ in range(6):
        x = _x(rng)
        r0 = fm.so3_exp(rng.normal(0, 1, 3))
        p = rng.normal(0, 1, (300, 3))
        _compare(x, p, r0, cost)
        _compare(x, p, r0, cost, sw=rng.uniform(0.1, 1.0, len(p)))


@pytest.mark.parametrize("cost", fm.COSTS)
@pytest.mark.parametrize("eps", [(0.1, 0.1), (1.9, 1.9), (0.1, 1.9), (1.9, 0.1), (0.1, 1.0)])
def test_compiled_matches_oracle_extreme_eps(cost, eps):
    rng = np.random.default_rng(12)
    x = _x(rng, eps)
    r0 = fm.so3_exp(rng.normal(0, 1, 3))
    shape = PolySuperellipsoid(x[:6], *eps)
    # points near the surface (where a fit lives) and some far inside / outside
    local = shape.sample_surface(200, seed=1) * rng.uniform(0.8, 1.2, (200, 1))
    p = np.vstack([local, rng.normal(0, 3, (50, 3))]) @ r0.T
    # eps = 0.1 makes the log-space terms large (2 / eps1 log|q / r|), and d G / d eps1 is a difference of such
    # terms: both implementations lose the same ~7 digits there, rounding differently
    _compare(np.r_[x[:8], 0, 0, 0, 0, 0, 0], p, r0, cost, rtol=1e-6)
    _compare(x, p, r0, cost, rtol=1e-6)


@pytest.mark.parametrize("cost", fm.COSTS)
def test_compiled_matches_oracle_on_axes_and_octant_boundaries(cost):
    # identity pose: local = world exactly, so exact zero coordinates reach both implementations
    x = np.r_[1.0, 0.4, 0.7, 1.3, 0.5, 0.9, 0.6, 1.4, np.zeros(6)]
    pts = []
    for v in (0.3, 0.9, -0.5, -1.4):
        pts += [[v, 0, 0], [0, v, 0], [0, 0, v], [v, v, 0], [0, v, -v], [v, 0, v]]
    pts += [[0.2, -0.3, 0.0], [-0.7, 0.0, 0.4], [1e-200, 0.5, 0.0], [-1e-200, 0.0, 0.6]]
    _compare(x, np.array(pts, dtype=np.float64), np.eye(3), cost)


@pytest.mark.parametrize("cost", fm.COSTS)
@pytest.mark.parametrize("scale", [1e-6, 1e6])
def test_compiled_matches_oracle_tiny_and_huge_scales(cost, scale):
    rng = np.random.default_rng(13)
    x = _x(rng, scale=scale)
    r0 = fm.so3_exp(rng.normal(0, 1, 3))
    p = scale * rng.normal(0, 1, (200, 3))
    _compare(x, p, r0, cost)


@pytest.mark.parametrize("cost", fm.COSTS)
def test_compiled_jacobian_matches_finite_differences(cost):
    rng = np.random.default_rng(14)
    x = _x(rng)
    r0 = fm.so3_exp(rng.normal(0, 1, 3))
    p = rng.normal(0, 1, (100, 3))
    _, jc = fm.evaluate_compiled(x, p, r0, cost)
    cols = []
    for k in range(fm.N_PARAMS):
        dx = np.zeros(fm.N_PARAMS)
        dx[k] = 1e-7 * max(1.0, abs(x[k]))
        cols.append((fm.evaluate_compiled(x + dx, p, r0, cost, False)
                     - fm.evaluate_compiled(x - dx, p, r0, cost, False)) / (2 * dx[k]))
    jn = np.stack(cols, axis=1)
    np.testing.assert_allclose(jc, jn, rtol=1e-5, atol=1e-6 * np.abs(jn).max())


def test_compiled_reports_non_finite_and_validates():
    x = np.r_[np.ones(6), 1.0, 1.0, np.zeros(6)]
    p = np.array([[0.5, 0.2, 0.1], [np.nan, 0.0, 0.0]])
    r = np.empty(2)
    assert not _fit_cy.evaluate_into(x, p, np.eye(3), 0, None, r, None)
    assert _fit_cy.evaluate_into(x, p[:1].copy(), np.eye(3), 0, None, r[:1], None)
    with pytest.raises(ValueError, match="unknown cost"):
        fm.evaluate_compiled(x, p, np.eye(3), "chamfer")
    with pytest.raises(ValueError, match="shape"):
        fm.evaluate_compiled(x[:10], p, np.eye(3))
    with pytest.raises(ValueError, match="> 0"):
        fm.evaluate_compiled(np.r_[-np.ones(6), 1.0, 1.0, np.zeros(6)], p, np.eye(3))
    with pytest.raises(ValueError, match="kernel"):
        fm.Model(p, np.eye(3), kernel="fortran")


def test_kernel_runs_concurrently_in_threads():
    """The kernel releases the GIL; concurrent calls from threads give the serial results."""
    rng = np.random.default_rng(15)
    x = _x(rng)
    r0 = fm.so3_exp(rng.normal(0, 1, 3))
    clouds = [rng.normal(0, 1, (2000, 3)) for _ in range(4)]
    expected = [fm.evaluate_compiled(x, c, r0, "radial") for c in clouds]
    got = [None] * 4

    def work(i):
        for _ in range(5):
            got[i] = fm.evaluate_compiled(x, clouds[i], r0, "radial")

    th = [threading.Thread(target=work, args=(i,)) for i in range(4)]
    for t in th:
        t.start()
    for t in th:
        t.join()
    for (r, j), (re, je) in zip(got, expected):
        np.testing.assert_array_equal(r, re)
        np.testing.assert_array_equal(j, je)


def test_normal_matrix_matches_numpy():
    rng = np.random.default_rng(16)
    j = rng.normal(size=(500, 14))
    j[:, 3] = 0.0
    out = _fit_cy.normal_matrix(j, np.empty((14, 14)))
    np.testing.assert_allclose(out, j.T @ j, rtol=1e-12, atol=1e-12 * np.abs(j.T @ j).max())


def _cloud(seed, n=2000):
    rng = np.random.default_rng(seed)
    shape = PolySuperellipsoid.from_elongation_eccentricity(rng.uniform(0.5, 2, 3), rng.uniform(0.2, 0.8, 3),
                                                            *rng.uniform(0.4, 1.6, 2))
    rot = quaternion_to_matrix(random_quaternions(1, seed=seed)[0])
    c = rng.normal(0, 1, 3)
    return (shape, rot, c), shape.sample_surface(n, seed=seed) @ rot.T + c


@pytest.mark.parametrize("preset", ["fast", "balanced"])
def test_lm_backend_matches_ceres(preset):
    for seed in (0, 1):
        truth, pts = _cloud(seed)
        a = fit_points(pts, preset, backend="ceres")
        b = fit_points(pts, preset, backend="lm")
        assert b.backend == "lm" and b.converged and b.termination.startswith("CONVERGENCE")
        ia, ib = solid_iou(a, truth), solid_iou(b, truth)
        assert ib > 0.98 and abs(ia - ib) < 5e-3
        assert solid_iou(a, b) > 0.99


@pytest.mark.parametrize("loss", ["huber", "cauchy", "soft_l1"])
def test_lm_losses_reduce_the_cost(loss):
    truth, pts = _cloud(3, 600)
    y = (pts - pts.mean(0)) / np.sqrt(np.mean(np.sum((pts - pts.mean(0)) ** 2, 1)))
    lower = np.full(14, -np.inf)
    upper = np.full(14, np.inf)
    lower[:6], upper[:6] = 1e-3, 1e2
    lower[6:8], upper[6:8] = 0.1, 1.9
    x0 = np.r_[np.ones(6), 1.0, 1.0, np.zeros(6)]
    res = fs.solve_lm(x0, y, np.eye(3), "radial", lower, upper, loss=loss, loss_scale=0.05, max_iterations=60)
    r = fm.evaluate(x0, y, np.eye(3))[0]
    a2 = 0.05 ** 2
    s = r * r
    rho0 = {"huber": np.where(s <= a2, s, 2 * np.sqrt(a2 * s) - a2), "cauchy": a2 * np.log1p(s / a2),
            "soft_l1": 2 * a2 * (np.sqrt(1 + s / a2) - 1)}[loss]
    assert res.cost < 0.5 * rho0.sum()
    assert np.all(res.x[6:8] >= 0.1) and np.all(res.x[6:8] <= 1.9)
    with pytest.raises(ValueError, match="compiled kernel only"):
        fs.solve_lm(x0, y, np.eye(3), "radial", lower, upper, kernel="numpy")


def test_numpy_kernel_option_gives_the_same_fit():
    truth, pts = _cloud(4)
    a = fit_points(pts, "fast", backend="ceres")
    b = fit_points(pts, "fast", backend="ceres", kernel="numpy")
    assert solid_iou(a, b) > 0.999
    with pytest.raises(ValueError, match="kernel"):
        fit_points(pts, "fast", kernel="gpu")
    with pytest.raises(ValueError, match="compiled kernel only"):
        fit_points(pts, "fast", kernel="numpy")  # the default backend "lm" has the model compiled in
