"""Grain libraries built from fits: ``morpho-fit-results`` files, their shape covariances, and new grains drawn from
the fitted parameters' joint distribution (a Gaussian copula).

:meth:`morpho.library.GrainLibrary.from_fit_results` and :meth:`morpho.library.GrainLibrary.resample_fitted` are
:func:`from_fit_results` and :func:`resample_fitted` (bound as methods).
"""
import logging
import numbers
import os

import numpy as np

from .. import mass as _mass
from ..descriptors import pse_descriptor_std
from ..shape import PolySuperellipsoid
from ..transforms import quaternion_to_matrix
from .fields import (PARAM_NAMES, as_number, check_density, check_grain_rows, grain_name, numeric_rows,
                     read_json)

logger = logging.getLogger("morpho.library")

__all__ = ["fit_shape_covariance", "reasons_text", "canonical_params", "from_fit_results", "resample_fitted"]


def fit_shape_covariance(g):
    """8 x 8 shape covariance of one fit-result dict (from ``covariance`` and/or ``shape_std``), or None.

    ``None`` entries (parameters the data did not determine) become ``inf`` on the diagonal, NaN elsewhere. When a
    fit has both and its ``shape_std`` differs from the square root of the covariance's diagonal (e.g. error bars
    calibrated after the fit), the standard errors of ``shape_std`` are kept and the covariance is rescaled to them
    (its correlations kept), so the library carries exactly the error bars the fit file gives.
    """
    def vec(v, what):
        if not isinstance(v, (list, tuple)) or len(v) < 8:
            raise ValueError(f"{what} must list at least 8 values (rx+, rx-, ry+, ry-, rz+, rz-, eps1, eps2), "
                             f"got {v!r:.80}")
        out = [np.inf if e is None else as_number(e) for e in v[:8]]
        if any(e is None for e in out):
            raise TypeError(f"{what} must hold numbers or null, got {v!r:.80}")
        return out

    cov = g.get("covariance")
    std = g.get("shape_std")
    s = None if std is None else np.abs(np.array(vec(std, "shape_std"), dtype=np.float64))
    if cov is not None:
        if not isinstance(cov, (list, tuple)) or len(cov) < 8:
            raise ValueError(f"covariance must be an 8 x 8 (or larger) matrix, got {cov!r:.80}")
        c = np.array([[np.nan if e == np.inf else e for e in vec(row, "covariance row")] for row in cov[:8]],
                     dtype=np.float64)
        d = np.diagonal(c).copy()
        if np.any(d < 0):
            raise ValueError(f"covariance has a negative variance on its diagonal: {d.tolist()}")
        d[np.isnan(d)] = np.inf
        np.fill_diagonal(c, d)
        if s is not None:
            sc = np.sqrt(np.abs(d))
            if not np.allclose(sc, s, rtol=1e-9, atol=0.0, equal_nan=True):
                with np.errstate(invalid="ignore", divide="ignore"):
                    corr = c / np.outer(sc, sc)
                    c = corr * np.outer(s, s)
                np.fill_diagonal(c, s * s)
        return c
    if s is not None:
        return np.diag(s * s)
    return None


def reasons_text(counts):
    """``"reason a" x 3, "reason b" x 1`` (most frequent first) for messages."""
    return ", ".join(f"{k!r} x {v}" for k, v in sorted(counts.items(), key=lambda kv: (-kv[1], kv[0])))


def canonical_params(P):
    """Swap x/y so that lx >= ly and mirror each axis so that r+ >= r- (same solid up to a rotation/mirror)."""
    P = np.array(P, dtype=np.float64)
    swap = (P[:, 0] + P[:, 1]) < (P[:, 2] + P[:, 3])
    P[swap, 0:4] = P[swap][:, [2, 3, 0, 1]]
    for a in range(3):
        flip = P[:, 2 * a] < P[:, 2 * a + 1]
        P[flip, 2 * a], P[flip, 2 * a + 1] = P[flip, 2 * a + 1].copy(), P[flip, 2 * a].copy()
    return P


def from_fit_results(cls, path_or_list, density=2650.0, include_unconverged=False):
    """Library from the fitting engineer's ``morpho-fit-results`` JSON (a path, the parsed dict, or a list).

    Each grain's world *geometric* centre ``center`` and shape-frame quaternion become a pose: the mass centre
    is ``center + R(q) centroid``. Unconverged fits are skipped unless ``include_unconverged``. The fit ``rms``
    and ``converged`` flags are kept as attributes; so are, when the fits have them, the standard errors of the
    shape parameters (``shape_std_<param>`` attributes, :attr:`shape_std`) and of ``flatness``,
    ``elongation`` and ``sphericity`` propagated from each fit's full 8 x 8 shape covariance
    (``flatness_std``, ``elongation_std``, ``sphericity_std``; also columns of :meth:`descriptors`).
    """
    data = path_or_list
    src_name = ""
    if isinstance(data, (str, os.PathLike)):
        src_name = os.fspath(data)
        if not os.path.isfile(src_name):
            raise FileNotFoundError(f"fit results not found: {src_name}")
        data = read_json(src_name)
    w = f"{src_name}: " if src_name else ""
    top = {}
    if isinstance(data, dict):
        if data.get("format") not in (None, "morpho-fit-results"):
            raise ValueError(f"{w}not a morpho-fit-results document: format={data.get('format')!r}")
        grains = data.get("grains")
        if grains is None:
            raise ValueError(f"{w}fit results have no 'grains' list")
        if not isinstance(grains, list):
            raise TypeError(f"{w}fit results 'grains' must be a list, got {type(grains).__name__}")
        top = data
    elif isinstance(data, (list, tuple)):
        grains = data
    else:
        raise TypeError(f"expected a path, a fit-results dict or a list of grain dicts, got {type(data).__name__}")
    density = check_density(density, src_name or None)
    params, centers, quats, ids, sources, rms, conv, covs = [], [], [], [], [], [], [], []
    skipped = {}
    for k, g in enumerate(grains):
        if not isinstance(g, dict) or "shape" not in g:
            raise ValueError(f"{w}grain entry {k} has no 'shape'")
        c = g.get("converged", True)
        if isinstance(c, numbers.Integral) and not isinstance(c, bool) and c in (0, 1):
            c = bool(c)
        if not isinstance(c, (bool, np.bool_)):
            raise TypeError(f"{w}grain entry {k}: 'converged' must be true or false, got {c!r:.60}")
        if not c and not include_unconverged:
            why = g.get("termination") or "no termination reason recorded"
            skipped[str(why)] = skipped.get(str(why), 0) + 1
            continue
        try:
            s = PolySuperellipsoid.from_dict(g["shape"])
            rms_k = g.get("rms")
            rms_k = np.nan if rms_k is None else as_number(rms_k)
            if rms_k is None:
                raise TypeError(f"'rms' must be a number or null, got {g.get('rms')!r:.60}")
            covs.append(fit_shape_covariance(g))
        except (ValueError, TypeError) as exc:
            raise type(exc)(f"{w}grain entry {k}: {exc}") from None
        params.append(s.params)
        centers.append(g.get("center"))
        quats.append(g.get("quaternion"))
        ids.append(str(g.get("grain_id", k)))
        sources.append(str(g.get("source", src_name)))
        rms.append(rms_k)
        conv.append(1.0 if c else 0.0)
    n_skipped = sum(skipped.values())
    if not params:
        raise ValueError(f"{w}no usable grains in the fit results ({len(grains)} entries, {n_skipped} not "
                         f"converged and skipped" + (f": {reasons_text(skipped)})" if skipped else ")")
                         + ("; include them with include_unconverged=True (morpho library "
                            "--keep-unconverged)" if skipped else ""))
    P = np.array(params)
    pos = q = None
    if all(c is not None for c in centers) and all(x is not None for x in quats):
        ctr = numeric_rows(centers, "center", 3, ("x", "y", "z"), src_name or None)
        q = numeric_rows(quats, "quaternion", 4, ("w", "x", "y", "z"), src_name or None)
        nq = np.linalg.norm(q, axis=1, keepdims=True)
        bad = np.flatnonzero(~(np.isfinite(nq[:, 0]) & (nq[:, 0] > 0)))
        if bad.size:
            raise ValueError(f"{w}{grain_name(bad[0], ids)}: quaternion {q[bad[0]].tolist()} cannot be "
                             f"normalised")
        q = q / nq
        check_grain_rows(P, ids)
        cen = _mass.mass_properties_batch(P, density)["centroid"]
        pos = ctr + np.einsum("nij,nj->ni", quaternion_to_matrix(q), cen)
    meta = {"generator": "from_fit_results", "source": src_name, "n_fits": len(grains),
            "skipped_unconverged": n_skipped, "skipped_unconverged_reasons": skipped,
            "include_unconverged": bool(include_unconverged),
            "n_unconverged_kept": int(len(conv) - sum(conv))}
    for key in ("uncertainty", "uncertainty_method", "units", "voxel_size"):
        if key in top and top[key] is not None:
            meta[f"fits_{key}"] = top[key]
    if n_skipped:
        logger.warning("from_fit_results: %d of %d fits not converged and skipped (%s); include them with "
                       "include_unconverged=True (morpho library --keep-unconverged)", n_skipped, len(grains),
                       reasons_text(skipped))
    attrs = {"rms": rms, "converged": conv}
    if any(c is not None for c in covs):
        cov = np.array([np.full((8, 8), np.nan) if c is None else c for c in covs])
        std = np.sqrt(np.diagonal(cov, axis1=1, axis2=2))
        for j, name in enumerate(PARAM_NAMES):
            attrs[f"shape_std_{name}"] = std[:, j]
        attrs.update(pse_descriptor_std(P, cov, density))
        meta["n_with_shape_std"] = int(sum(c is not None for c in covs))
    try:
        return cls(P, density, pos, q, ids, sources, attrs, meta)
    except (ValueError, TypeError) as exc:
        raise type(exc)(f"{w}{exc}") from None


def resample_fitted(self, n, seed=None, canonicalize=True):
    """New grains drawn from the joint distribution of this library's parameters (correlations kept).

    A Gaussian copula in transformed space (log radii, logit(eps / 2)): each marginal is the empirical quantile
    function (linear between order statistics), and the dependence is the correlation matrix of the normal
    scores. With ``canonicalize`` the fitted grains are first brought to a canonical orientation (x and y
    swapped so that lx >= ly, each axis mirrored so that r+ >= r-), so that symmetric duplicates of the same
    solid do not blur the correlations.

    Parameters
    ----------
    n : int
    seed : int or None

    Returns
    -------
    GrainLibrary
        Without poses.
    """
    from scipy.special import logit, expit
    from scipy.stats import norm

    if len(self) < 3:
        raise ValueError(f"need at least 3 grains to resample a joint distribution, have {len(self)}")
    if isinstance(n, bool) or not isinstance(n, (numbers.Integral, np.integer)) or n < 1:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    P = np.array(self._params)
    if canonicalize:
        P = canonical_params(P)
    X = np.column_stack([np.log(P[:, :6]), logit(P[:, 6:] / 2.0)])
    m = len(X)
    ranks = np.argsort(np.argsort(X, axis=0), axis=0)
    scores = norm.ppf((ranks + 0.5) / m)
    C = np.corrcoef(scores, rowvar=False)
    C = np.nan_to_num(C, nan=0.0)
    np.fill_diagonal(C, 1.0)
    w, V = np.linalg.eigh(C)
    Cp = (V * np.clip(w, 1e-9, None)) @ V.T
    rng = np.random.default_rng(seed)
    Z = rng.multivariate_normal(np.zeros(8), Cp, size=int(n), method="cholesky")
    U = norm.cdf(Z)
    srt = np.sort(X, axis=0)
    grid = (np.arange(m) + 0.5) / m
    Y = np.column_stack([np.interp(U[:, j], grid, srt[:, j]) for j in range(8)])
    out = np.column_stack([np.exp(Y[:, :6]), 2.0 * expit(Y[:, 6:])])
    out[:, 6:] = np.clip(out[:, 6:], 1e-6, 2.0 - 1e-6)
    meta = {"generator": "resample_fitted", "seed": seed, "n_fitted": m, "method": "gaussian-copula",
            "canonicalize": bool(canonicalize), "parent": self._meta}
    return type(self)(out, self._density, sources=["resample_fitted"] * int(n), metadata=meta)
