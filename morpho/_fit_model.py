"""Vectorised residuals and analytic Jacobians of the three PSE fitting costs (private to :mod:`morpho.fit`).

The 14 unknowns are ``x = (rx+, rx-, ry+, ry-, rz+, rz-, eps1, eps2, cx, cy, cz, wx, wy, wz)``: the shape, the
geometric centre ``c`` and a rotation vector ``w`` about a fixed reference frame ``R0`` (the PCA frame of the start).
The pose is ``R = R0 Exp(w)`` and ``world = R @ local + c``, so a world point ``p`` has local coordinates
``q = Exp(w)^T R0^T (p - c)``.

With ``G = log F`` (F the inside-outside function of paper Eq. 4) the costs are

* ``"inside_outside"`` (paper Eq. 8): ``r = F - 1``;
* ``"solina"`` (Solina-Bajcsy): ``r = sqrt(rx ry rz) (F^eps2 - 1)`` with the octant radii of the point;
* ``"radial"`` (radial Euclidean distance): ``r = |q| (1 - F^(-eps2/2))``, the signed distance to the surface
  along the ray from the centre (F is homogeneous of degree ``2/eps2``);
* ``"orthogonal"`` (the refinement cost of the accurate preset, :data:`REFINE_COSTS`): the first-order orthogonal
  distance ``d = r / |grad_q r|`` of the radial distance ``r`` (its gradient has unit length on the surface, so it
  is the Euclidean distance to first order), minus optional per-point offsets ``off`` (the second-order noise
  correction of :func:`curvature`). Its Jacobian differentiates ``|grad_q r|`` numerically (forward differences
  of the analytic gradient).

``G`` and its partial derivatives are evaluated in log space (``logaddexp`` weights), so neither small exponents
nor far points overflow. Derivatives are exact; :func:`numeric_jacobian` is the finite-difference check used in the
tests.

:func:`evaluate` is the vectorised NumPy reference (the oracle); the fitter uses the compiled kernel
``morpho._fit_cy`` (the same model in one serial C loop without the GIL) through :func:`evaluate_compiled`, the
validated entry point, and :class:`Model`, the solvers' preallocated form of either.
"""
import numpy as np

from . import _fit_cy

__all__ = ["COSTS", "REFINE_COSTS", "N_PARAMS", "KERNELS", "evaluate", "evaluate_compiled", "curvature",
           "curvature_compiled", "Model", "so3_exp", "left_jacobian", "numeric_jacobian"]

#: model implementations: the compiled kernel (default of the fitter) and the NumPy reference
KERNELS = ("compiled", "numpy")

COSTS = ("radial", "solina", "inside_outside")
#: costs of the final refinement only (not of the multi-start search)
REFINE_COSTS = ("orthogonal",)
N_PARAMS = 14
_LMIN = -300.0  # clamp of log|q/r| (an exact zero coordinate)
_GMAX = 60.0  # clamp of log F for the F-based costs (beyond this the residual saturates)


def _skew(w):
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def so3_exp(w):
    """Rotation matrix (3, 3) of the rotation vector ``w`` (3,) (Rodrigues)."""
    w = np.asarray(w, dtype=np.float64)
    th2 = float(w @ w)
    k = _skew(w)
    if th2 < 1e-12:
        return np.eye(3) + k + 0.5 * (k @ k)
    th = np.sqrt(th2)
    return np.eye(3) + (np.sin(th) / th) * k + ((1.0 - np.cos(th)) / th2) * (k @ k)


def left_jacobian(w):
    """Left Jacobian (3, 3) of SO(3) at the rotation vector ``w``."""
    w = np.asarray(w, dtype=np.float64)
    th2 = float(w @ w)
    k = _skew(w)
    if th2 < 1e-10:
        return np.eye(3) + 0.5 * k + (k @ k) / 6.0
    th = np.sqrt(th2)
    return np.eye(3) + ((1.0 - np.cos(th)) / th2) * k + ((th - np.sin(th)) / (th2 * th)) * (k @ k)


def local_coordinates(x, points, r0):
    """Local (shape-frame) coordinates ``q`` (n, 3) of world ``points`` (n, 3) for parameters ``x`` (14,)."""
    e = so3_exp(x[11:14])
    return ((points - x[8:11]) @ r0) @ e


def _gradient_norm(jac):
    """``|grad_q r|`` (n,) from a radial Jacobian (n, 14): its centre columns are ``-(R0 E) grad_q r``."""
    return np.sqrt(np.einsum("ij,ij->i", jac[:, 8:11], jac[:, 8:11]))


def _evaluate_orthogonal(x, points, r0, jacobian, off, h=1e-6):
    """NumPy reference of the ``orthogonal`` cost: ``r / |g| - off``; the derivative of ``|g|`` by central
    differences in the 14 parameters (a different route from the compiled kernel's forward differences in the
    point and the octant's half-axes)."""
    r, jac = evaluate(x, points, r0, "radial", True)
    ng = np.maximum(_gradient_norm(jac), 1e-300)
    d = r / ng
    res = d if off is None else d - off
    if not jacobian:
        return res
    dn = np.empty((len(points), N_PARAMS))
    for k in range(N_PARAMS):
        dx = np.zeros(N_PARAMS)
        dx[k] = h * max(1.0, abs(x[k]))
        gp = _gradient_norm(evaluate(x + dx, points, r0, "radial", True)[1])
        gm = _gradient_norm(evaluate(x - dx, points, r0, "radial", True)[1])
        dn[:, k] = (gp - gm) / (2 * dx[k])
    return res, jac / ng[:, None] - (d / ng)[:, None] * dn


def curvature(x, points, r0, h=None):
    """NumPy reference of :func:`morpho._fit_cy.curvature_into`: ``lap d + 2 d_nn`` (n,) of the ``orthogonal``
    residual ``d`` at the world ``points`` (central second differences along the world axes and along the
    gradient; the Laplacian does not depend on the axes).

    With isotropic Gaussian noise of variance ``s2`` on the points, the normal equations of the ``orthogonal``
    cost at the true parameters are shifted, to second order, as if each residual had the mean
    ``0.5 s2 (lap d + 2 d_nn)``: ``0.5 s2 lap d`` is the mean of ``d`` itself (for the exact distance function
    ``lap d`` is twice the mean curvature, the bias of any orthogonal-distance fit), ``s2 d_nn`` the covariance
    of ``d`` with its own Jacobian (zero for the exact distance, whose gradient has unit length everywhere).
    """
    h = _fit_cy.CURV_STEP if h is None else float(h)
    pts = np.asarray(points, dtype=np.float64)
    r, jac = evaluate(x, pts, r0, "radial", True)
    ng = np.maximum(_gradient_norm(jac), 1e-300)
    d0 = r / ng
    nu = -jac[:, 8:11] / ng[:, None]  # world unit gradient of r (d r / d p = -d r / d c)

    def d(p):
        return _evaluate_orthogonal(x, p, r0, False, None)

    lap = -6.0 * d0
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        lap = lap + d(pts + e) + d(pts - e)
    dnn = d(pts + h * nu) + d(pts - h * nu) - 2.0 * d0
    return (lap + 2.0 * dnn) / (h * h)


def curvature_compiled(x, points, r0):
    """The compiled :func:`curvature` (validated entry point of :func:`morpho._fit_cy.curvature_into`)."""
    x, points, r0 = _validated(x, points, r0)
    out = np.empty(len(points))
    _fit_cy.curvature_into(x, points, r0, out)
    return out


def evaluate(x, points, r0, cost="radial", jacobian=True, off=None):
    """Residuals (n,) and, if asked, the Jacobian (n, 14) of one cost.

    Parameters
    ----------
    x : (14,) float
        Parameters (see the module docstring).
    points : (n, 3) float
        World points (C-contiguous float64).
    r0 : (3, 3) float
        Reference rotation (the pose is ``r0 @ Exp(w)``).
    cost : {"radial", "solina", "inside_outside", "orthogonal"}
    jacobian : bool
        Also return the Jacobian.
    off : (n,) float, optional
        Offsets subtracted from the residuals of the ``orthogonal`` cost (ignored by the others).

    Returns
    -------
    r : (n,) float
    J : (n, 14) float, only when ``jacobian`` is true
    """
    if cost == "orthogonal":
        return _evaluate_orthogonal(np.asarray(x, dtype=np.float64), points, r0, jacobian, off)
    rad = x[:6]
    e1, e2 = float(x[6]), float(x[7])
    e = so3_exp(x[11:14])
    d = (points - x[8:11]) @ r0
    q = d @ e
    pos = q >= 0.0
    rx = np.where(pos[:, 0], rad[0], rad[1])
    ry = np.where(pos[:, 1], rad[2], rad[3])
    rz = np.where(pos[:, 2], rad[4], rad[5])
    aq = np.abs(q)
    nz = aq > 0.0
    with np.errstate(divide="ignore"):
        lq = np.where(nz, np.log(np.where(nz, aq, 1.0)), _LMIN)
    lx = np.maximum(lq[:, 0] - np.log(rx), _LMIN)
    ly = np.maximum(lq[:, 1] - np.log(ry), _LMIN)
    lz = np.maximum(lq[:, 2] - np.log(rz), _LMIN)
    ax = (2.0 / e1) * lx
    ay = (2.0 / e1) * ly
    log_a = np.logaddexp(ax, ay)
    t1 = (e1 / e2) * log_a
    t2 = (2.0 / e2) * lz
    g = np.logaddexp(t1, t2)

    if cost == "radial":
        nq = np.sqrt(np.einsum("ij,ij->i", q, q))
        hg = 0.5 * e2 * g
        with np.errstate(divide="ignore"):
            rho = np.exp(np.log(np.maximum(nq, 1e-300)) - hg)  # distance centre -> surface along the ray
        r = nq - rho
    elif cost == "inside_outside":
        gc = np.minimum(g, _GMAX)
        f = np.exp(gc)
        r = f - 1.0
    elif cost == "solina":
        gc = np.minimum(g, _GMAX / max(e2, 1e-3))
        sq = np.sqrt(rx * ry * rz)
        fe = np.exp(e2 * gc)
        r = sq * (fe - 1.0)
    else:
        raise ValueError(f"unknown cost {cost!r}; choose one of {COSTS}")
    if not jacobian:
        return r

    n = len(q)
    vx = np.exp(ax - log_a)
    vy = np.exp(ay - log_a)
    w1 = np.exp(t1 - g)
    w2 = np.exp(t2 - g)
    # partial derivatives of G = log F
    dg_lrx = -(2.0 / e2) * w1 * vx  # d G / d log rx
    dg_lry = -(2.0 / e2) * w1 * vy
    dg_lrz = -(2.0 / e2) * w2
    dg_e1 = (w1 / e2) * (log_a - (2.0 / e1) * (vx * lx + vy * ly))
    dg_e2 = -(w1 * t1 + w2 * t2) / e2
    qs = np.where(nz, q, 1.0)
    dg_q = np.stack([np.where(nz[:, 0], -dg_lrx / qs[:, 0], 0.0),
                     np.where(nz[:, 1], -dg_lry / qs[:, 1], 0.0),
                     np.where(nz[:, 2], -dg_lrz / qs[:, 2], 0.0)], axis=1)

    # chain to the residual: dr = a * dG (+ extra terms), shape derivative by octant
    if cost == "radial":
        a = rho * 0.5 * e2
        dr_e2_extra = rho * 0.5 * g
        with np.errstate(invalid="ignore", divide="ignore"):
            unit = np.where(nq[:, None] > 0.0, q / np.where(nq > 0.0, nq, 1.0)[:, None], 0.0)
        dr_q = unit * (1.0 - rho / np.maximum(nq, 1e-300))[:, None] + a[:, None] * dg_q
        extra_lr = 0.0
    elif cost == "inside_outside":
        sat = g < _GMAX
        a = np.where(sat, f, 0.0)
        dr_e2_extra = 0.0
        dr_q = a[:, None] * dg_q
        extra_lr = 0.0
    else:  # solina
        sat = g < _GMAX / max(e2, 1e-3)
        a = np.where(sat, sq * fe * e2, 0.0)
        dr_e2_extra = np.where(sat, sq * fe * gc, 0.0)
        dr_q = a[:, None] * dg_q
        extra_lr = 0.5 * r  # d/d log r_k of sqrt(rx ry rz) (F^e2 - 1)

    jac = np.zeros((n, N_PARAMS))
    drx = (a * dg_lrx + extra_lr) / rx
    dry = (a * dg_lry + extra_lr) / ry
    drz = (a * dg_lrz + extra_lr) / rz
    jac[:, 0] = np.where(pos[:, 0], drx, 0.0)
    jac[:, 1] = np.where(pos[:, 0], 0.0, drx)
    jac[:, 2] = np.where(pos[:, 1], dry, 0.0)
    jac[:, 3] = np.where(pos[:, 1], 0.0, dry)
    jac[:, 4] = np.where(pos[:, 2], drz, 0.0)
    jac[:, 5] = np.where(pos[:, 2], 0.0, drz)
    jac[:, 6] = a * dg_e1
    jac[:, 7] = a * dg_e2 + dr_e2_extra
    # q = E^T R0^T (p - c): dq/dc = -E^T R0^T ; dq/dw = [q]x E^T Jl(w)
    m = e.T
    jac[:, 8:11] = -(dr_q @ m) @ r0.T
    b = m @ left_jacobian(x[11:14])
    jac[:, 11:14] = np.cross(dr_q, q) @ b
    return r, jac


def numeric_jacobian(x, points, r0, cost="radial", h=1e-7):
    """Central finite-difference Jacobian (n, 14), for tests."""
    x = np.asarray(x, dtype=np.float64)
    cols = []
    for k in range(N_PARAMS):
        dx = np.zeros(N_PARAMS)
        dx[k] = h * max(1.0, abs(x[k]))
        cols.append((evaluate(x + dx, points, r0, cost, False) - evaluate(x - dx, points, r0, cost, False))
                    / (2 * dx[k]))
    return np.stack(cols, axis=1)


def _check_cost(cost):
    if cost not in COSTS + REFINE_COSTS:
        raise ValueError(f"unknown cost {cost!r}; choose one of {COSTS + REFINE_COSTS}")
    return _fit_cy.COST_CODES[cost]


def _validated(x, points, r0):
    x = np.ascontiguousarray(x, dtype=np.float64)
    if x.shape != (N_PARAMS,):
        raise ValueError(f"x must have shape ({N_PARAMS},), got {x.shape}")
    if not (np.all(x[:6] > 0) and np.all(x[6:8] > 0)):
        raise ValueError("radii and exponents in x must be > 0")
    points = np.ascontiguousarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must have shape (n, 3), got {points.shape}")
    r0 = np.ascontiguousarray(r0, dtype=np.float64)
    if r0.shape != (3, 3):
        raise ValueError(f"r0 must have shape (3, 3), got {r0.shape}")
    return x, points, r0


def _per_point(v, n, name):
    if v is None:
        return None
    v = np.ascontiguousarray(v, dtype=np.float64)
    if v.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {v.shape}")
    return v


def evaluate_compiled(x, points, r0, cost="radial", jacobian=True, sw=None, off=None):
    """The compiled kernel with the signature of :func:`evaluate` (validated; optional per-point factors).

    Parameters
    ----------
    x : (14,) float
    points : (n, 3) float
    r0 : (3, 3) float
    cost : {"radial", "solina", "inside_outside", "orthogonal"}
    jacobian : bool
    sw : (n,) float, optional
        Per-point factors multiplying the residuals and the Jacobian rows (square roots of weights).
    off : (n,) float, optional
        Offsets subtracted from the residuals of the ``orthogonal`` cost (before ``sw``; ignored by the others).

    Returns
    -------
    r : (n,) float
    J : (n, 14) float, only when ``jacobian`` is true
    """
    code = _check_cost(cost)
    x, points, r0 = _validated(x, points, r0)
    n = len(points)
    sw = _per_point(sw, n, "sw")
    off = _per_point(off, n, "off")
    r = np.empty(n)
    jac = np.empty((n, N_PARAMS)) if jacobian else None
    _fit_cy.evaluate_into(x, points, r0, code, sw, r, None if jac is None else jac.reshape(-1), off)
    return (r, jac) if jacobian else r


class Model:
    """Residuals and Jacobian of one cost on fixed points, with preallocated outputs (used by the solvers).

    Parameters
    ----------
    points : (n, 3) float
    r0 : (3, 3) float
    cost : str
    sw : (n,) float, optional
        Per-point factors (square roots of the weights).
    kernel : {"compiled", "numpy"}
        The compiled kernel or the NumPy reference :func:`evaluate` (the slow oracle, for benchmarks and tests).
    off : (n,) float, optional
        Per-point offsets of the ``orthogonal`` cost.
    """

    def __init__(self, points, r0, cost="radial", sw=None, kernel="compiled", off=None):
        self.code = _check_cost(cost)
        if kernel not in KERNELS:
            raise ValueError(f"unknown kernel {kernel!r}; choose one of {KERNELS}")
        self.kernel = kernel
        self.cost = cost
        self.points = np.ascontiguousarray(points, dtype=np.float64)
        self.r0 = np.ascontiguousarray(r0, dtype=np.float64)
        self.sw = None if sw is None else np.ascontiguousarray(sw, dtype=np.float64)
        self.n = len(self.points)
        self.off = _per_point(off, self.n, "off")
        self.r = np.empty(self.n)
        self.jac = np.empty((self.n, N_PARAMS))
        self._jflat = self.jac.reshape(-1)

    def residuals(self, x, out=None):
        """Residuals (n,) into ``out`` (default: an internal buffer); returns (r, all_finite)."""
        out = self.r if out is None else out
        if self.kernel == "compiled":
            ok = _fit_cy.evaluate_into(x, self.points, self.r0, self.code, self.sw, out, None, self.off)
            return out, ok
        r = evaluate(x, self.points, self.r0, self.cost, False, self.off)
        if self.sw is not None:
            r = r * self.sw
        out[:] = r
        return out, bool(np.all(np.isfinite(out)))

    def residuals_jacobian(self, x, r_out=None, j_out=None):
        """Residuals (n,) and row-major Jacobian (n * 14,) into the given flat buffers; returns (r, J, ok)."""
        r_out = self.r if r_out is None else r_out
        j_out = self._jflat if j_out is None else j_out
        if self.kernel == "compiled":
            ok = _fit_cy.evaluate_into(x, self.points, self.r0, self.code, self.sw, r_out, j_out, self.off)
            return r_out, j_out, ok
        r, j = evaluate(x, self.points, self.r0, self.cost, True, self.off)
        if self.sw is not None:
            r = r * self.sw
            j = j * self.sw[:, None]
        r_out[:] = r
        j_out[:] = j.ravel()
        return r_out, j_out, bool(np.all(np.isfinite(r_out)) and np.all(np.isfinite(j_out)))
