"""Least-squares backends of :mod:`morpho.fit`: pyceres (one cost function, N residuals) and scipy.

Both solve ``min sum_i rho(s_i^2 r_i(x)^2)`` over the 14 parameters of :mod:`morpho._fit_model` with box bounds on
the shape entries, where ``s_i = sqrt(w_i)`` are optional per-point weights (the EM weights of the robust mode);
``off`` are optional per-point offsets of the ``orthogonal`` cost (``r_i = d_i - off_i``).
"""
import logging
from dataclasses import dataclass

import numpy as np

from . import _fit_cy
from . import _fit_model as _m

logger = logging.getLogger(__name__)

LOSSES = ("trivial", "huber", "cauchy", "soft_l1")


@dataclass
class SolveResult:
    """Outcome of one local solve."""

    x: np.ndarray
    cost: float
    converged: bool
    termination: str
    iterations: int
    backend: str


def _check_loss(loss):
    loss = "trivial" if loss in (None, "linear", "trivial", "none") else loss
    if loss not in LOSSES:
        raise ValueError(f"unknown loss {loss!r}; choose one of {LOSSES}")
    return loss


def solve_scipy(x0, points, r0, cost, lower, upper, sw=None, off=None, loss=None, loss_scale=1.0, max_iterations=50,
                tolerance=1e-8, kernel="compiled"):
    """Solve with :func:`scipy.optimize.least_squares` (trust-region reflective, analytic Jacobian)."""
    from scipy.optimize import least_squares

    loss = _check_loss(loss)
    model = _m.Model(points, r0, cost, sw, kernel, off)
    cache = {}

    def both(x):
        key = x.tobytes()
        if cache.get("key") != key:
            r, j, _ = model.residuals_jacobian(np.ascontiguousarray(x, dtype=np.float64),
                                               np.empty(model.n), np.empty(model.n * _m.N_PARAMS))
            cache.update(key=key, r=r, j=j.reshape(model.n, _m.N_PARAMS))
        return cache["r"], cache["j"]

    fin_lo, fin_hi = np.isfinite(lower), np.isfinite(upper)
    lo = np.where(fin_lo, lower + 1e-10 * (1 + np.abs(np.where(fin_lo, lower, 0.0))), -np.inf)
    hi = np.where(fin_hi, upper - 1e-10 * (1 + np.abs(np.where(fin_hi, upper, 0.0))), np.inf)
    x0 = np.clip(np.asarray(x0, dtype=np.float64), lo, hi)
    res = least_squares(lambda x: both(x)[0], x0, jac=lambda x: both(x)[1], bounds=(lower, upper),
                        method="trf", loss="linear" if loss == "trivial" else loss, f_scale=float(loss_scale),
                        ftol=tolerance, xtol=tolerance, gtol=tolerance, max_nfev=int(max_iterations) + 1,
                        x_scale="jac")
    return SolveResult(x=res.x, cost=float(res.cost), converged=bool(res.status > 0),
                       termination=str(res.message), iterations=int(res.njev or res.nfev), backend="scipy")


#: Ceres linear solver of :func:`solve_ceres`
_CERES_LINEAR_SOLVER = "DENSE_NORMAL_CHOLESKY"


_CERES_COST_CLASS = None


def _ceres_cost_class(pyceres):
    """The pyceres cost function class (defined once: a class statement per solve costs a visible fraction of a
    small solve)."""
    global _CERES_COST_CLASS
    if _CERES_COST_CLASS is not None:
        return _CERES_COST_CLASS

    class _PSECost(pyceres.CostFunction):
        """All N point residuals in one cost function with one 14-parameter block.

        The model writes straight into the buffers Ceres passes (row-major (n, 14) Jacobian). Ceres evaluates a
        trial point without the Jacobian and, when it accepts the step, the same point again with it: the
        residual-only call therefore computes the Jacobian too (into a cache), and the second call copies it."""

        def __init__(self, model):
            super().__init__()
            self.model = model
            self.set_num_residuals(model.n)
            self.set_parameter_block_sizes([_m.N_PARAMS])
            self._key = None
            self._r = np.empty(model.n)
            self._j = np.empty(model.n * _m.N_PARAMS)
            self._ok = False

        def Evaluate(self, parameters, residuals, jacobians):  # noqa: N802 (ceres API name)
            x = parameters[0]
            if jacobians is not None and jacobians[0] is not None:
                if self._key is not None and self._key == x.tobytes():
                    residuals[:] = self._r
                    jacobians[0][:] = self._j
                    return self._ok
                return self.model.residuals_jacobian(x, residuals, jacobians[0])[2]
            _, _, ok = self.model.residuals_jacobian(x, self._r, self._j)
            self._key, self._ok = x.tobytes(), ok
            residuals[:] = self._r
            return ok

    _CERES_COST_CLASS = _PSECost
    return _PSECost


def _make_ceres_cost(pyceres, model):
    return _ceres_cost_class(pyceres)(model)


def solve_ceres(x0, points, r0, cost, lower, upper, sw=None, off=None, loss=None, loss_scale=1.0, max_iterations=50,
                tolerance=1e-8, kernel="compiled"):
    """Solve with pyceres (Levenberg-Marquardt, dense normal-equation Cholesky) and the same bounds.

    Dense normal Cholesky rather than dense QR: the 14 x 14 normal matrix of a few hundred to a few thousand
    residuals is formed in one pass and factorised in microseconds (about 1.5x faster per iteration than QR at
    250 points, the same IoU in ``scripts/bench_fit.py``); Ceres' Jacobi scaling keeps it well conditioned.
    """
    import pyceres

    pyceres.logging.minloglevel = 3
    loss = _check_loss(loss)
    x = np.ascontiguousarray(np.clip(np.asarray(x0, dtype=np.float64), lower, upper))
    cost_fn = _make_ceres_cost(pyceres, _m.Model(points, r0, cost, sw, kernel, off))
    if loss == "trivial":
        loss_fn = None
    elif loss == "huber":
        loss_fn = pyceres.HuberLoss(float(loss_scale))
    elif loss == "cauchy":
        loss_fn = pyceres.CauchyLoss(float(loss_scale))
    else:
        loss_fn = pyceres.SoftLOneLoss(float(loss_scale))
    problem = pyceres.Problem()
    problem.add_residual_block(cost_fn, loss_fn, [x])
    for k in range(_m.N_PARAMS):
        if np.isfinite(lower[k]):
            problem.set_parameter_lower_bound(x, k, float(lower[k]))
        if np.isfinite(upper[k]):
            problem.set_parameter_upper_bound(x, k, float(upper[k]))
    options = pyceres.SolverOptions()
    options.linear_solver_type = getattr(pyceres.LinearSolverType, _CERES_LINEAR_SOLVER)
    options.minimizer_progress_to_stdout = False
    options.logging_type = pyceres.LoggingType.SILENT
    options.max_num_iterations = int(max_iterations)
    options.function_tolerance = float(tolerance)
    options.parameter_tolerance = float(tolerance)
    options.gradient_tolerance = float(tolerance) * 1e-2
    options.num_threads = 1
    summary = pyceres.SolverSummary()
    pyceres.solve(options, problem, summary)
    term = str(summary.termination_type).split(".")[-1]
    converged = term == "CONVERGENCE"
    msg = f"{term}: {summary.message}"
    return SolveResult(x=x.copy(), cost=float(summary.final_cost), converged=converged, termination=msg,
                       iterations=int(summary.num_successful_steps + summary.num_unsuccessful_steps),
                       backend="ceres")


_LM_STATUS = {1: "CONVERGENCE: function tolerance reached", 2: "CONVERGENCE: parameter tolerance reached",
              3: "CONVERGENCE: gradient tolerance reached", 0: "NO_CONVERGENCE: iteration limit reached",
              -1: "FAILURE: residuals or Jacobian not finite at the start",
              -2: "NO_CONVERGENCE: no decrease found (damping at its limit)"}


def solve_lm(x0, points, r0, cost, lower, upper, sw=None, off=None, loss=None, loss_scale=1.0, max_iterations=50,
             tolerance=1e-8, kernel="compiled"):
    """Solve with the compiled bounded Levenberg-Marquardt of :mod:`morpho._fit_cy` (no Python in the loop).

    The same problem, losses and tolerances as :func:`solve_ceres` (function and parameter tolerance
    ``tolerance``, gradient tolerance ``tolerance * 1e-2``); ``kernel="numpy"`` is not available here (the model
    is evaluated inside the compiled loop).
    """
    if kernel != "compiled":
        raise ValueError("backend 'lm' evaluates the compiled kernel only; use backend 'ceres' or 'scipy' for "
                         "kernel='numpy'")
    loss = _check_loss(loss)
    x = np.array(np.clip(np.asarray(x0, dtype=np.float64), lower, upper), dtype=np.float64)
    pts = np.ascontiguousarray(points, dtype=np.float64)
    sw = None if sw is None else np.ascontiguousarray(sw, dtype=np.float64)
    off = None if off is None else np.ascontiguousarray(off, dtype=np.float64)
    cost_val, it, succ, status = _fit_cy.lm_solve(
        x, np.ascontiguousarray(lower, dtype=np.float64), np.ascontiguousarray(upper, dtype=np.float64), pts,
        np.ascontiguousarray(r0, dtype=np.float64), _fit_cy.COST_CODES[cost], sw, _fit_cy.LOSS_CODES[loss],
        float(loss_scale), int(max_iterations), float(tolerance), float(tolerance), float(tolerance) * 1e-2, off)
    return SolveResult(x=x, cost=float(cost_val), converged=status > 0, termination=_LM_STATUS[status],
                       iterations=int(it), backend="lm")


BACKENDS = ("ceres", "lm", "scipy")


def solve(backend, *args, **kwargs):
    """Dispatch to :func:`solve_ceres` (``"ceres"``), :func:`solve_lm` (``"lm"``) or :func:`solve_scipy`."""
    if backend in ("ceres", "pyceres"):
        return solve_ceres(*args, **kwargs)
    if backend == "lm":
        return solve_lm(*args, **kwargs)
    if backend == "scipy":
        return solve_scipy(*args, **kwargs)
    raise ValueError(f"unknown backend {backend!r}; choose one of {BACKENDS}")
