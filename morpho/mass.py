"""Exact mass properties of poly-superellipsoids, and their quasi-Monte-Carlo validation.

Closed forms
------------
For one octant with half-axes ``(a, b, c)`` in the positive orthant the moments of the solid are::

    int x^p y^q z^r dV = a^(p+1) b^(q+1) c^(r+1) M(p, q, r)
    M(p, q, r) = eps1 eps2 / (4 (p + q + r + 3)) B((p+1) eps1/2, (q+1) eps1/2) B((p+q+2) eps2/2, (r+1) eps2/2)

(two nested Dirichlet integrals: the xy cross-section is an l_(2/eps1) ball, the meridian an l_(2/eps2) ball).
``M(0, 0, 0)`` is paper Eq. 14, first moments give Eq. 12, the second moments Eqs. 16-19, and the mixed second
moments the products of inertia that the paper leaves out. The eight octants are summed with the signs of their
coordinates, then the tensor is moved to the centroid by the parallel-axis theorem. Beta functions are evaluated
with ``scipy.special.betaln`` so eps near 0 or 2 and tiny or huge radii neither overflow nor underflow.

All functions accept a batch of shapes as ``params`` rows ``(rx+, rx-, ry+, ry-, rz+, rz-, eps1, eps2)``.
"""
import logging
from dataclasses import dataclass

import numpy as np
from scipy import special

from ._validate import check_positive
from .transforms import matrix_to_quaternion

logger = logging.getLogger(__name__)

__all__ = [
    "MassProperties", "moment", "volume", "centroid", "inertia_tensor", "principal_frame", "mass_properties",
    "mass_properties_batch", "QMCResult", "quasi_monte_carlo",
]

_SIGNS = np.array([[sx, sy, sz] for sx in (1, -1) for sy in (1, -1) for sz in (1, -1)], dtype=np.float64)


def params_array(shape_or_params):
    """Shape parameters as an ``(n, 8)`` float array (rx+, rx-, ry+, ry-, rz+, rz-, eps1, eps2), checked.

    Parameters
    ----------
    shape_or_params : PolySuperellipsoid, (8,) or (n, 8) float

    Returns
    -------
    (n, 8) float

    Raises
    ------
    ValueError
        Wrong shape, non-finite values, radii not > 0 or exponents outside (0, 2).
    """
    if hasattr(shape_or_params, "params"):
        return np.asarray(shape_or_params.params, dtype=np.float64)[None, :]
    p = np.asarray(shape_or_params, dtype=np.float64)
    if p.ndim == 1:
        p = p[None, :]
    if p.ndim != 2 or p.shape[1] != 8:
        raise ValueError(f"params must have shape (n, 8) (rx+, rx-, ry+, ry-, rz+, rz-, eps1, eps2), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("params contain NaN or infinite values")
    if np.any(p[:, :6] <= 0):
        raise ValueError("radii must be > 0")
    if np.any((p[:, 6:] <= 0) | (p[:, 6:] >= 2)):
        raise ValueError("eps1 and eps2 must lie in the open interval (0, 2)")
    return p


def _log_m(p, q, r, e1, e2):
    return (np.log(e1 * e2 / (4.0 * (p + q + r + 3)))
            + special.betaln((p + 1) * e1 / 2.0, (q + 1) * e1 / 2.0)
            + special.betaln((p + q + 2) * e2 / 2.0, (r + 1) * e2 / 2.0))


def moment(params, p, q, r):
    """Moment ``int x^p y^q z^r dV`` of the solid PSE about its geometric centre, in the shape frame.

    Parameters
    ----------
    params : (n, 8) or (8,) float, or a PolySuperellipsoid
    p, q, r : int
        Non-negative exponents.

    Returns
    -------
    (n,) float
    """
    P = params_array(params)
    e1, e2 = P[:, 6], P[:, 7]
    lm = _log_m(p, q, r, e1, e2)
    total = np.zeros(len(P))
    for sx, sy, sz in _SIGNS:
        a = P[:, 0] if sx > 0 else P[:, 1]
        b = P[:, 2] if sy > 0 else P[:, 3]
        c = P[:, 4] if sz > 0 else P[:, 5]
        sign = (sx ** p) * (sy ** q) * (sz ** r)
        total += sign * np.exp((p + 1) * np.log(a) + (q + 1) * np.log(b) + (r + 1) * np.log(c) + lm)
    return total


# the ten exponent triples (p, q, r) needed: volume, first moments, second moments (diagonal and mixed)
_PQR = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [2, 0, 0], [0, 2, 0], [0, 0, 2],
                 [1, 1, 0], [1, 0, 1], [0, 1, 1]], dtype=np.float64)
# sign of each octant's contribution: (sx^p sy^q sz^r), shape (8, 10)
_OCT_SIGN = np.prod(_SIGNS[:, None, :] ** _PQR[None, :, :], axis=2)
# which radius column each octant uses for x, y, z: (8, 3) indices into the six radii
_OCT_COL = np.stack([np.where(_SIGNS[:, 0] > 0, 0, 1), np.where(_SIGNS[:, 1] > 0, 2, 3),
                     np.where(_SIGNS[:, 2] > 0, 4, 5)], axis=1)


def _moments_batch(P):
    """Volume (n,), first moments (n, 3) and second-moment matrix (n, 3, 3) about the geometric centre.

    All ten moments of all eight octants are evaluated in one vectorised expression (n, 8, 10).
    """
    e1, e2 = P[:, 6:7], P[:, 7:8]
    p, q, r = _PQR[:, 0], _PQR[:, 1], _PQR[:, 2]
    lm = _log_m(p, q, r, e1, e2)  # (n, 10)
    lrad = np.log(P[:, :6])[:, _OCT_COL]  # (n, 8, 3)
    expo = lrad @ (_PQR + 1.0).T  # (n, 8, 10)
    mom = np.sum(_OCT_SIGN[None] * np.exp(expo + lm[:, None, :]), axis=1)  # (n, 10)
    vol = mom[:, 0]
    first = mom[:, 1:4]
    second = np.empty((len(P), 3, 3))
    second[:, 0, 0], second[:, 1, 1], second[:, 2, 2] = mom[:, 4], mom[:, 5], mom[:, 6]
    second[:, 0, 1] = second[:, 1, 0] = mom[:, 7]
    second[:, 0, 2] = second[:, 2, 0] = mom[:, 8]
    second[:, 1, 2] = second[:, 2, 1] = mom[:, 9]
    return vol, first, second


def _inertia_from_moments(vol, first, second, density):
    c = first / vol[:, None]
    # second moments about the centroid: S_c = S_o - V c c^T
    sc = second - vol[:, None, None] * np.einsum("ni,nj->nij", c, c)
    tr = np.trace(sc, axis1=1, axis2=2)
    inertia = density * (tr[:, None, None] * np.eye(3)[None] - sc)
    return c, inertia


@dataclass(frozen=True)
class MassProperties:
    """Mass properties of one grain.

    Attributes
    ----------
    volume : float
    mass : float
    centroid : (3,) float
        Mass centre in the shape frame (relative to the geometric centre).
    inertia : (3, 3) float
        Full inertia tensor about the centroid, shape-frame axes (products of inertia included, with the
        convention ``I_xy = -rho int (x - cx)(y - cy) dV``).
    principal_moments : (3,) float
        Ascending eigenvalues of ``inertia``.
    rotation : (3, 3) float
        Proper rotation whose columns are the principal axes in the shape frame:
        ``v_shape = rotation @ v_principal`` and ``inertia = rotation @ diag(principal_moments) @ rotation.T``.
    density : float
    """

    volume: float
    mass: float
    centroid: np.ndarray
    inertia: np.ndarray
    principal_moments: np.ndarray
    rotation: np.ndarray
    density: float

    @property
    def quaternion(self):
        """The principal rotation as a unit quaternion (w, x, y, z) with w >= 0."""
        return matrix_to_quaternion(self.rotation)


def _principal(inertia):
    """Ascending eigenvalues and proper rotations (columns = axes) of a batch of symmetric tensors."""
    w, v = np.linalg.eigh(inertia)
    det = np.linalg.det(v)
    v[:, :, 2] *= np.sign(det)[:, None]
    # deterministic axis signs: make the largest component of each of the first two axes positive
    for k in range(2):
        col = v[:, :, k]
        idx = np.argmax(np.abs(col), axis=1)
        s = np.sign(col[np.arange(len(col)), idx])
        v[:, :, k] *= s[:, None]
    v[:, :, 2] = np.cross(v[:, :, 0], v[:, :, 1])
    return w, v


def mass_properties_batch(params, density=1.0):
    """Mass properties of many shapes at once.

    Parameters
    ----------
    params : (n, 8) float
        Rows ``(rx+, rx-, ry+, ry-, rz+, rz-, eps1, eps2)``.
    density : float or (n,) float

    Returns
    -------
    dict
        ``volume`` (n,), ``mass`` (n,), ``centroid`` (n, 3), ``inertia`` (n, 3, 3), ``principal_moments`` (n, 3),
        ``rotation`` (n, 3, 3).
    """
    P = params_array(params)
    rho = np.asarray(density, dtype=np.float64) * np.ones(len(P))
    if not np.all(np.isfinite(rho)) or np.any(rho <= 0):
        raise ValueError(f"density must be finite and > 0, got {density!r}")
    vol, first, second = _moments_batch(P)
    c, inertia = _inertia_from_moments(vol, first, second, 1.0)
    inertia = inertia * rho[:, None, None]
    pm, rot = _principal(inertia)
    return {"volume": vol, "mass": rho * vol, "centroid": c, "inertia": inertia,
            "principal_moments": pm, "rotation": rot}


def mass_properties(shape, density=1.0):
    """Exact :class:`MassProperties` of one shape (a PolySuperellipsoid or an (8,) parameter row)."""
    b = mass_properties_batch(params_array(shape), density)
    rho = float(density)
    return MassProperties(volume=float(b["volume"][0]), mass=float(b["mass"][0]), centroid=b["centroid"][0],
                          inertia=b["inertia"][0], principal_moments=b["principal_moments"][0],
                          rotation=b["rotation"][0], density=rho)


def volume(shape):
    """Exact volume (paper Eq. 14 summed over the octants)."""
    return float(_moments_batch(params_array(shape))[0][0])


def centroid(shape):
    """Exact centroid (3,) in the shape frame (paper Eqs. 10-13)."""
    vol, first, _ = _moments_batch(params_array(shape))
    return first[0] / vol[0]


def inertia_tensor(shape, density=1.0):
    """Full (3, 3) inertia tensor about the centroid, shape-frame axes, products of inertia included."""
    return mass_properties(shape, density).inertia


def principal_frame(shape, density=1.0):
    """Principal moments (ascending) and the proper rotation from the principal to the shape frame.

    Returns
    -------
    moments : (3,) float
    rotation : (3, 3) float
        Columns are the principal axes in shape-frame coordinates (``v_shape = rotation @ v_principal``).
    """
    m = mass_properties(shape, density)
    return m.principal_moments, m.rotation


@dataclass(frozen=True)
class QMCResult:
    """Monte Carlo estimate of the mass properties with standard errors from independent repetitions.

    Attributes
    ----------
    volume, volume_se : float
    centroid, centroid_se : (3,) float
    inertia, inertia_se : (3, 3) float
        About the estimated centroid, per unit density times ``density``.
    n_points : int
        Total number of points used.
    n_scrambles : int
    method : str
    """

    volume: float
    volume_se: float
    centroid: np.ndarray
    centroid_se: np.ndarray
    inertia: np.ndarray
    inertia_se: np.ndarray
    n_points: int
    n_scrambles: int
    method: str


def quasi_monte_carlo(shape, n_points=2 ** 20, n_scrambles=8, seed=None, method="sobol", density=1.0,
                      chunk_size=2 ** 18):
    """Estimate volume, centroid and the full inertia tensor by (quasi-)Monte Carlo in the tight bounding box.

    Each of ``n_scrambles`` independent repetitions uses ``n_points // n_scrambles`` points: an Owen-scrambled
    Sobol sequence (``scipy.stats.qmc.Sobol``; the count per scramble must be a power of two) or plain uniform
    random points. The estimate is the mean over repetitions and the standard error is their standard deviation
    divided by ``sqrt(n_scrambles)``. Points are generated and classified in chunks of ``chunk_size`` so that
    ``2**24`` points need only a few tens of megabytes.

    Parameters
    ----------
    shape : PolySuperellipsoid
    n_points : int
        Total number of points over all repetitions.
    n_scrambles : int
        Independent repetitions (>= 2 for a standard error).
    seed : int or numpy.random.Generator or None
    method : {"sobol", "random"}
    density : float
    chunk_size : int
        Points per chunk (a power of two for Sobol).

    Returns
    -------
    QMCResult
    """
    from scipy.stats import qmc


    if method not in ("sobol", "random"):
        raise ValueError(f"method must be 'sobol' or 'random', got {method!r}")
    if not hasattr(shape, "radii"):
        raise TypeError("shape must be a PolySuperellipsoid")
    n_scrambles = int(n_scrambles)
    if n_scrambles < 2:
        raise ValueError("n_scrambles must be >= 2 to estimate a standard error")
    per = int(n_points) // n_scrambles
    if per < 16:
        raise ValueError(f"n_points={n_points} is too small for {n_scrambles} scrambles")
    chunk = int(min(chunk_size, per))
    if method == "sobol":
        if per & (per - 1):
            raise ValueError(f"n_points / n_scrambles = {per} must be a power of two for Sobol points")
        if chunk & (chunk - 1):
            raise ValueError("chunk_size must be a power of two for Sobol points")
    density = check_positive(density, "density")
    rng = np.random.default_rng(seed)
    radii = np.asarray(shape.radii)
    lo = -radii[[1, 3, 5]]
    hi = radii[[0, 2, 4]]
    box = float(np.prod(hi - lo))
    est = np.empty((n_scrambles, 10))
    for k in range(n_scrambles):
        sampler = qmc.Sobol(d=3, scramble=True, seed=rng) if method == "sobol" else None
        acc = np.zeros(10)
        done = 0
        while done < per:
            m = min(chunk, per - done)
            u = sampler.random(m) if sampler is not None else rng.random((m, 3))
            x = lo + u * (hi - lo)
            x = x[shape.inside_outside(x, log=True) <= 0.0]
            acc[0] += len(x)
            acc[1:4] += x.sum(axis=0)
            acc[4:7] += (x * x).sum(axis=0)
            acc[7] += (x[:, 0] * x[:, 1]).sum()
            acc[8] += (x[:, 0] * x[:, 2]).sum()
            acc[9] += (x[:, 1] * x[:, 2]).sum()
            done += m
        est[k] = acc * (box / per)
    vols = est[:, 0]
    cents = est[:, 1:4] / vols[:, None]
    second = np.empty((n_scrambles, 3, 3))
    second[:, 0, 0], second[:, 1, 1], second[:, 2, 2] = est[:, 4], est[:, 5], est[:, 6]
    second[:, 0, 1] = second[:, 1, 0] = est[:, 7]
    second[:, 0, 2] = second[:, 2, 0] = est[:, 8]
    second[:, 1, 2] = second[:, 2, 1] = est[:, 9]
    _, inertias = _inertia_from_moments(vols, est[:, 1:4], second, density)
    root = np.sqrt(n_scrambles)
    return QMCResult(volume=float(vols.mean()), volume_se=float(vols.std(ddof=1) / root),
                     centroid=cents.mean(axis=0), centroid_se=cents.std(axis=0, ddof=1) / root,
                     inertia=inertias.mean(axis=0), inertia_se=inertias.std(axis=0, ddof=1) / root,
                     n_points=per * n_scrambles, n_scrambles=n_scrambles, method=method)
