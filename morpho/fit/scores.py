"""Scores of candidate solutions on the normalised cloud: radial distances (compiled kernel), mean squared
distance, residual variance, percentiles, and the EM inlier weights of the robust mode.
"""
import numpy as np

from .. import _fit_cy
from .. import _fit_model as _m

__all__ = ["percentile", "radial", "score", "residual_variance", "em_weights"]


def percentile(a, q):
    """``np.percentile(a, q)`` (linear interpolation) from a partial sort (a fraction of the cost)."""
    n = len(a)
    k = (n - 1) * q / 100.0
    lo = int(np.floor(k))
    hi = min(lo + 1, n - 1)
    part = np.partition(a, [lo, hi])
    return float(part[lo] + (part[hi] - part[lo]) * (k - lo))


def radial(x, y, r0):
    """Radial distances (n,) of the normalised points (compiled kernel)."""
    d = np.empty(len(y))
    _fit_cy.evaluate_into(np.ascontiguousarray(x, dtype=np.float64), y, np.ascontiguousarray(r0), 0, None, d, None)
    return d


def score(x, y, r0, sw=None):
    """Mean squared radial distance (weighted) of the normalised points."""
    d = radial(x, y, r0)
    if sw is None:
        return float(np.mean(d * d))
    w = sw * sw
    return float(np.sum(w * d * d) / max(np.sum(w), 1e-300))


def residual_variance(r, sw, npar=_m.N_PARAMS):
    """``sum r^2 / (n_eff - npar)`` of (weighted) residuals ``r``; ``n_eff`` = n or the sum of the weights."""
    n_eff = float(np.sum(sw * sw)) if sw is not None else float(len(r))
    dof = n_eff - npar
    return float(r @ r) / dof if dof > 0 else np.inf


def em_weights(d, sigma, w0, spread):
    """Posterior inlier probability of radial distances ``d`` against a uniform outlier component."""
    g = np.exp(-0.5 * (d / sigma) ** 2) / (np.sqrt(2 * np.pi) * sigma)
    u = 1.0 / spread
    return w0 * g / (w0 * g + (1.0 - w0) * u + 1e-300)
