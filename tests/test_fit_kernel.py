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


# ------------------------------------------------------------------ the orthogonal refinement cost and its offsets
def _near_surface(rng, x, n=300):
    shape = PolySuperellipsoid(x[:6], x[6], x[7])
    r0 = fm.so3_exp(rng.normal(0, 1, 3))
    loc = shape.sample_surface(n, seed=int(rng.integers(1000))) * rng.uniform(0.9, 1.1, (n, 1))
    return loc @ fm.so3_exp(x[11:14]).T @ r0.T + x[8:11], r0


@pytest.mark.parametrize("eps,tol", [((0.7, 1.3), 2e-5), ((0.3, 1.7), 5e-3), ((1.7, 0.4), 5e-3)])
def test_orthogonal_cost_compiled_matches_numpy_reference(eps, tol):
    """Residuals to rounding; the Jacobian (forward differences of the analytic gradient along g in C, central
    differences in the 14 parameters in NumPy) to the differences' truncation error (larger at extreme exponents:
    for eps > 1 the second derivative of the radial distance is singular on the octant planes, for small eps it is
    large at the edges); sw and off as documented."""
    rng = np.random.default_rng(21)
    x = np.r_[rng.uniform(0.5, 1.5, 6), eps, rng.normal(0, 0.1, 3), rng.normal(0, 0.5, 3)]
    p, r0 = _near_surface(rng, x)
    off = rng.normal(0, 0.01, len(p))
    sw = rng.uniform(0.2, 1.0, len(p))
    r, j = fm.evaluate(x, p, r0, "orthogonal", True, off)
    rc, jc = fm.evaluate_compiled(x, p, r0, "orthogonal", True, off=off)
    np.testing.assert_allclose(rc, r, rtol=0, atol=1e-12)
    col = np.abs(j).max(axis=0)
    np.testing.assert_allclose(jc / col, j / col, rtol=0, atol=tol)
    rw, jw = fm.evaluate_compiled(x, p, r0, "orthogonal", True, sw=sw, off=off)
    np.testing.assert_allclose(rw, sw * rc, rtol=1e-14, atol=0)
    np.testing.assert_allclose(jw, sw[:, None] * jc, rtol=1e-14, atol=0)
    # the residual is r / |grad r| of the radial distance, minus the offsets
    rad, jr = fm.evaluate_compiled(x, p, r0, "radial", True)
    np.testing.assert_allclose(rc + off, rad / np.linalg.norm(jr[:, 8:11], axis=1), rtol=1e-13, atol=1e-15)
    # and the Jacobian is the derivative of the compiled residual
    jn = fm.numeric_jacobian(x, p, r0, "orthogonal", h=1e-6)
    np.testing.assert_allclose(jc / col, jn / col, rtol=0, atol=tol)


def test_orthogonal_distance_of_a_sphere_and_its_curvature():
    """On a sphere the first-order orthogonal distance is exact (|p| - R) and lap d + 2 d_nn = 2 / |p|."""
    rng = np.random.default_rng(22)
    x = np.r_[np.full(6, 0.8), 1.0, 1.0, 0.1, -0.2, 0.3, rng.normal(0, 0.5, 3)]
    u = rng.normal(size=(200, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    rad = rng.uniform(0.6, 1.0, (200, 1))
    p = u * rad + x[8:11]
    d = fm.evaluate_compiled(x, p, np.eye(3), "orthogonal", False)
    np.testing.assert_allclose(d, rad[:, 0] - 0.8, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fm.curvature_compiled(x, p, np.eye(3)), 2.0 / rad[:, 0], rtol=1e-5)
    np.testing.assert_allclose(fm.curvature(x, p, np.eye(3)), 2.0 / rad[:, 0], rtol=1e-5)


def test_curvature_compiled_matches_numpy_reference():
    """Identity pose (the compiled stencil runs along the local axes, the reference along the world axes)."""
    rng = np.random.default_rng(23)
    x = np.r_[rng.uniform(0.5, 1.5, 6), 0.6, 1.4, np.zeros(6)]
    p, _ = _near_surface(np.random.default_rng(5), np.r_[x[:8], np.zeros(6)])
    c = fm.curvature_compiled(x, p, np.eye(3))
    np.testing.assert_allclose(c, fm.curvature(x, p, np.eye(3)), rtol=1e-6, atol=1e-6 * np.abs(c).max())
    big = np.empty(len(p))
    _fit_cy.curvature_into(x, p, np.eye(3), big, 0.05)
    np.testing.assert_allclose(big, fm.curvature(x, p, np.eye(3), h=0.05), rtol=1e-9, atol=1e-9 * np.abs(c).max())
    with pytest.raises(ValueError, match="shape"):
        fm.curvature_compiled(x[:9], p, np.eye(3))


def test_lm_with_offsets_solves_the_offset_problem():
    """solve_lm with per-point offsets reaches the minimum of sum (d - off)^2 (zero gradient), and the offsets
    move the solution: a uniform offset t grows every half-axis by about t."""
    truth, pts = _cloud(6, 800)
    y = (pts - pts.mean(0)) / np.sqrt(np.mean(np.sum((pts - pts.mean(0)) ** 2, 1)))
    lower = np.r_[np.full(6, 1e-3), 0.1, 0.1, np.full(6, -np.inf)]
    upper = np.r_[np.full(6, 1e2), 1.9, 1.9, np.full(6, np.inf)]
    x0 = fit_points(y, "balanced")
    start = fs.solve_lm(np.r_[np.array(x0.shape.radii), x0.shape.eps1, x0.shape.eps2, x0.center, np.zeros(3)], y,
                        x0.rotation, "orthogonal", lower, upper, max_iterations=50, tolerance=1e-12)
    off = np.full(len(y), -0.01)
    res = fs.solve_lm(start.x, y, x0.rotation, "orthogonal", lower, upper, off=off, max_iterations=50,
                      tolerance=1e-12)
    r, j = fm.evaluate_compiled(res.x, y, x0.rotation, "orthogonal", True, off=off)
    assert np.max(np.abs(j.T @ r)) < 1e-8
    grow = res.x[:6] - start.x[:6]
    assert 0.009 < grow.mean() < 0.011 and np.all((grow > 0.006) & (grow < 0.014)), grow
