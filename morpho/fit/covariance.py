"""The asymptotic covariance of the 14 fitted parameters (:data:`morpho.fit.COVARIANCE_PARAMETERS`)."""
import numpy as np

from .. import _fit_cy
from .. import _fit_model as _m

__all__ = ["parameter_covariance"]


def parameter_covariance(x, y, r0, cost, sw, scale, cutoff=1e-10, off=None):
    """Covariance (14, 14) of :data:`COVARIANCE_PARAMETERS` at the solution ``x`` of the normalised problem.

    ``J`` is the Jacobian of the weighted residuals in the internal parameters (shape and centre in units of the
    normalisation ``scale``, rotation vector ``w`` with pose ``r0 Exp(w)``); the user's rotation vector about the
    fitted axes is ``phi = Jr(w) dw`` with the right Jacobian ``Jr(w) = Jl(w)^T``, so ``C = T C_int T^T`` with
    ``T = diag(scale I6, I2, scale I3, Jl(w)^T)``. Returns ``(covariance, rank)``.
    """
    model = _m.Model(y, r0, cost, sw, off=off)
    r, jf, ok = model.residuals_jacobian(np.ascontiguousarray(x, dtype=np.float64))
    npar = _m.N_PARAMS
    cov = np.full((npar, npar), np.nan)
    if not ok:
        np.fill_diagonal(cov, np.inf)
        return cov, 0
    n_eff = float(np.sum(sw * sw)) if sw is not None else float(model.n)
    dof = n_eff - npar
    if dof <= 0:
        np.fill_diagonal(cov, np.inf)
        return cov, 0
    s2 = float(r @ r) / dof
    a = _fit_cy.normal_matrix(jf.reshape(model.n, npar), np.empty((npar, npar)))
    dg = np.sqrt(np.diagonal(a))
    live = dg > 1e-8 * max(float(dg.max()), 1e-300)
    dsafe = np.where(live, dg, 1.0)
    a_s = a / np.outer(dsafe, dsafe)
    ev, vec = np.linalg.eigh(a_s)
    keep = ev > cutoff * max(float(ev[-1]), 1e-300)
    inv = (vec[:, keep] / ev[keep]) @ vec[:, keep].T
    c_int = s2 * inv / np.outer(dsafe, dsafe)
    # parameters with a component in the null space (or with a zero column) are not determined by the data
    null = vec[:, ~keep]
    undetermined = ~live | (np.sum(null * null, axis=1) > 1e-6)
    t = np.zeros((npar, npar))
    t[:6, :6] = scale * np.eye(6)
    t[6:8, 6:8] = np.eye(2)
    t[8:11, 8:11] = scale * np.eye(3)
    t[11:14, 11:14] = _m.left_jacobian(x[11:14]).T
    c = t @ c_int @ t.T
    c = 0.5 * (c + c.T)
    # the rotation block mixes its three components: one undetermined component makes all three undetermined
    if np.any(undetermined[11:14]):
        undetermined[11:14] = True
    c[undetermined, :] = np.nan
    c[:, undetermined] = np.nan
    c[undetermined, undetermined] = np.inf
    return c, int(np.count_nonzero(keep))
