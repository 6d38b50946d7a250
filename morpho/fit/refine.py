"""The bias-corrected orthogonal-distance refinement of a solution (preset ``accurate``, ``refine="orthogonal"``)."""
import numpy as np

from .. import _fit_cy
from .. import _fit_model as _m
from .. import _fit_solvers as _s
from .scores import residual_variance

__all__ = ["refine_orthogonal"]


def refine_orthogonal(res, y, r0, lower, upper, sw, backend, kw):
    """Refine a solution with the ``orthogonal`` cost, then with its second-order noise correction.

    The first solve minimises the first-order orthogonal distances ``d`` (their gradient has unit length on the
    surface, so the noise enters every residual with the same variance and the Jacobian's own noise does not
    bias the normal equations to first order); the second subtracts the per-point offsets
    ``0.5 s^2 (lap d + 2 d_nn)`` (:func:`morpho._fit_model.curvature`, second differences of step ``s``), the mean
    shift of the normal equations that noise of variance ``s^2`` leaves at second order (the curvature bias of
    orthogonal fits, and the part of ``d`` that is not the exact distance). Offsets are limited to one noise
    standard deviation (the expansion does not hold at sharp edges).

    Returns
    -------
    res : SolveResult
    off : (n,) float
        The offsets of the final cost (normalised units).
    noise : float
        The noise standard deviation ``s`` estimated from the first refinement (normalised units).
    """
    res = _s.solve(backend, res.x, y, r0, "orthogonal", lower, upper, sw=sw, **kw)
    x = np.ascontiguousarray(res.x, dtype=np.float64)
    d = _m.evaluate_compiled(x, y, r0, "orthogonal", False, sw=sw)
    s2 = residual_variance(d, sw)
    s = float(np.sqrt(s2)) if np.isfinite(s2) else 0.0
    curv = np.empty(len(y))
    # second differences of step s (not infinitesimal): the stencil then averages d over displacements of the
    # noise's size, which stays finite at the tips and edges of small or large exponents, where the curvature of
    # the surface is unbounded and the second-order expansion does not hold (measured: benchmarks/fit_bias.md)
    _fit_cy.curvature_into(x, y, np.ascontiguousarray(r0, dtype=np.float64), curv, max(s, _fit_cy.CURV_STEP))
    off = np.clip(np.nan_to_num(0.5 * s2 * curv, nan=0.0, posinf=0.0, neginf=0.0) if s > 0 else np.zeros(len(y)),
                  -s, s)
    res = _s.solve(backend, res.x, y, r0, "orthogonal", lower, upper, sw=sw, off=off, **kw)
    return res, off, s
