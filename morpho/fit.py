"""Fit a poly-superellipsoid (PSE) and its pose to a point cloud of a grain surface.

:func:`fit_points` takes world points ``(n, 3)`` and returns a :class:`FitResult`: the shape, the pose
(``world = rotation @ local + center``, ``center`` the geometric centre), the principal-frame pose, the residual
statistics and the solver diagnostics. The pipeline:

1. validation (NaN/inf, too few distinct points, planar or collinear clouds are rejected with a ``ValueError``),
   optional statistical outlier removal (open3d) and voxel-grid downsampling to the preset's point budget;
2. PCA alignment and an initial guess of the six half-axes from the extents along the +/- principal axes;
3. 14-variable bounded nonlinear least squares (the compiled Levenberg-Marquardt ``"lm"`` of
   :mod:`morpho._fit_cy`, the default; pyceres ``"ceres"``; ``scipy.optimize.least_squares`` ``"scipy"``) of one
   of three costs
   (``"radial"`` Euclidean distance along the ray, ``"solina"`` Solina-Bajcsy, ``"inside_outside"`` paper Eq. 8)
   with an analytic Jacobian (:mod:`morpho._fit_model`);
4. multi-start over the axis assignment (which principal axis is the shape's z axis) and the EMS-style duality
   switch (a superellipse of exponent eps rotated by 45 degrees resembles one of exponent 2 - eps); candidates
   are compared by the radial distance. Coarse-to-fine (presets "balanced" and "accurate", plain mode): the starts
   and the duality candidates are solved on a random subset of ``coarse_points`` points, and only the competitive
   ones (distinct surfaces within 5% of the best subset score) are refined on all points;
5. ``robust=True``: EM weights of every point against a uniform outlier component, re-solved until stable;
6. preset "accurate" (``refine="orthogonal"``): the winner is refined with the first-order orthogonal distance
   (:mod:`morpho._fit_model`, cost ``"orthogonal"``) and then with its second-order noise correction (per-point
   offsets ``0.5 s^2 (lap d + 2 d_nn)``, ``s^2`` the residual variance of the first refinement): the radial
   distance is not orthogonal to the surface, so under noise its least squares pull the centre and the half-axes
   towards rays that meet the surface at right angles (a bias of order ``s^2`` against a standard error of order
   ``s / sqrt(n)``: up to 3-4 standard errors at 3% noise and 2000 points, ``benchmarks/fit_bias.md``); with the
   refinement on, the voxel downsampling keeps one original point per cell instead of its centroid;
7. the covariance of the 14 parameters at the solution (:attr:`FitResult.covariance`, see there).

The residuals and the Jacobian come from the compiled kernel ``morpho._fit_cy`` (serial, without the GIL, no
thread pool; the NumPy reference :func:`morpho._fit_model.evaluate` stays as the oracle and as the ``kernel="numpy"``
option, for benchmarks); the preprocessing avoids BLAS/LAPACK calls on the point arrays (``einsum``), so a
one-grain fit does not spin up a thread pool.

Presets (:data:`PRESETS`) trade speed for accuracy; every preset entry can be overridden by keyword.
"""
import logging
import time
from dataclasses import dataclass, field

import numpy as np

from . import _fit_cy
from . import _fit_model as _m
from . import _fit_solvers as _s
from ._validate import as_points
from .shape import PolySuperellipsoid
from .transforms import matrix_to_quaternion, quaternion_to_matrix

logger = logging.getLogger(__name__)

__all__ = ["fit_points", "FitResult", "PRESETS", "COSTS", "COVARIANCE_PARAMETERS", "solid_iou", "mask_iou",
           "world_aabb", "prepare_points", "align_shape_parameters"]

COSTS = _m.COSTS

#: the 14 parameters of :attr:`FitResult.covariance`, in order: the 8 shape parameters (radii in the length unit of
#: the points), the world position of the geometric centre, and a rotation vector (radians) about the fitted
#: shape's own axes (``rotation -> rotation @ Exp(phi)``, zero at the fit)
COVARIANCE_PARAMETERS = ("rx+", "rx-", "ry+", "ry-", "rz+", "rz-", "eps1", "eps2", "cx", "cy", "cz",
                         "phix", "phiy", "phiz")

#: presets: point budget, cost, number of axis-assignment starts, duality switch, solver iterations, tolerance,
#: size of the coarse subset of the multi-start (0: every start on all points), final refinement (None or
#: "orthogonal": the bias-corrected orthogonal-distance refinement, step 6 of the module docstring).
#: The backend is the compiled LM: with the same compiled model and the same coarse-to-fine search, pyceres' fixed
#: cost per solve (problem set-up, about 0.3 ms) and per iteration (Python callback, about 0.15 ms) make
#: ``backend="ceres"`` about 1.5-1.8x slower at the same IoU (benchmarks/fit.md measures both side by side, and
#: benchmarks/fit_profile.md splits a fit into its stages)
PRESETS = {
    "fast": dict(max_points=250, cost="radial", starts=3, duality=False, max_iterations=25, tolerance=1e-6,
                 backend="lm", em_iterations=3, coarse_points=0, refine=None),
    "balanced": dict(max_points=800, cost="radial", starts=3, duality=True, max_iterations=60, tolerance=1e-8,
                     backend="lm", em_iterations=5, coarse_points=250, refine=None),
    "accurate": dict(max_points=2000, cost="radial", starts=3, duality=True, max_iterations=100, tolerance=1e-10,
                     backend="lm", em_iterations=8, coarse_points=250, refine="orthogonal"),
}

#: final refinements of :func:`fit_points` (option ``refine``)
REFINEMENTS = (None, "orthogonal")
#: tolerance floor and iteration cap of the two refinement solves: they start at the radial solution, a few steps
#: from their minimum; on grains that are not PSEs (CT) the orthogonal cost's minimum is flat and a tolerance of
#: 1e-10 ran into the iteration limit in half of the snow grains (stopping at a relative cost change of 1e-8 moves
#: the parameters by about 1e-8 * n of a variance: nothing against the standard errors)
REFINE_TOLERANCE = 1e-8
REFINE_ITERATIONS = 40

#: tolerance of the coarse stage (the starts and duality candidates on the ``coarse_points`` subset)
COARSE_TOLERANCE = 1e-6
#: a duality candidate is refined on all points when its coarse score is below this factor times the coarse
#: score of the current best (margin for the ranking noise of the subset)
COARSE_MARGIN = 1.05
#: two coarse solutions are the same surface when the radial distances of the subset points differ by less
#: than this (normalised units: the cloud has unit RMS radius)
COARSE_SAME = 1e-3

MIN_POINTS = 20


# ---------------------------------------------------------------------------------------------- result
@dataclass
class FitResult:
    """A fitted grain.

    Attributes
    ----------
    shape : PolySuperellipsoid
        Fitted shape (physical units, geometric frame).
    center : (3,) float
        World position of the geometric centre (octant centre).
    rotation : (3, 3) float
        Proper rotation, ``world = rotation @ local + center``.
    quaternion : (4,) float
        The same rotation, (w, x, y, z), w >= 0.
    centroid : (3,) float
        World position of the mass centre.
    principal_rotation : (3, 3) float
        Principal axes in the world (``world = principal_rotation @ v_principal + centroid``).
    principal_quaternion : (4,) float
    cost : float
        Final solver cost ``0.5 sum r^2`` of the chosen candidate (normalised units of the fit).
    rms, p95 : float
        RMS and 95th percentile of the absolute radial distance of the input points (inliers in robust mode) to
        the fitted surface, physical units.
    converged : bool
    termination : str
        Solver termination reason.
    iterations : int
        Solver iterations of the chosen candidate.
    time : float
        Wall time of the whole fit, seconds.
    n_points : int
        Number of input points; ``n_used`` the number after outlier removal and downsampling.
    volume_error : float or None
        ``(V_fit - V_ref) / V_ref`` when a reference solid was given.
    iou : float or None
        Volumetric intersection over union with the reference solid.
    covariance : (14, 14) float or None
        Asymptotic covariance of the parameters :data:`COVARIANCE_PARAMETERS` (shape, centre, rotation vector about
        the fitted axes): ``s^2 (J^T J)^+`` with ``J`` the Jacobian of the (weighted) residuals of the final cost
        at the solution (preset "accurate": the bias-corrected orthogonal distance of the refinement; the
        others: the fitted cost, e.g. the radial distance) and ``s^2 = sum r^2 / (n_eff - 14)`` the residual
        variance (``n_eff`` = number of points used, or the sum of the EM weights in robust mode), mapped to the
        user's parameters. It carries the correlations of the parameters (e.g. the centre and the two
        half-axes of an axis, which trade when the centre slides). A direction the data
        do not determine (e.g. the rotation about the axis of a body of revolution, a half-axis with no points in
        its octant) is detected from a Jacobian column below 1e-8 of the largest one (normalised units) and from
        the pseudo-inverse of the column-scaled ``J^T J`` (relative eigenvalue cut-off 1e-10): those parameters
        get an infinite variance and NaN covariances (``None`` in JSON). A nearly symmetric shape has a
        determined but large rotation error (the rotation is fixed only by its small asymmetry).
        It assumes independent residuals of equal variance and a model that fits: the misfit of a grain that is
        not a PSE is treated as noise. Measured against the truth on clouds with independent Gaussian noise
        (0.5-3% of the mean half-axis, 500-5000 points, asymmetric shapes with eps 0.4-1.6;
        tests/test_fit_uncertainty.py, ``benchmarks/fit_bias.md``): with preset "accurate" the RMS of
        ``(fit - true) / std`` is 1.0-1.1 per parameter (within 0.8-1.45 in every noise x point-count cell);
        the radial-distance presets "fast" and "balanced" have the right spread around their own mean but are
        biased (RMS around the truth up to about 2-3, worst at low noise with many points, where the voxel
        downsampling's cell centroids shrink the surface, and for exponents far from 1). Points that are not
        independent samples underestimate it: the
        marching-cubes points of a CT surface come a few per surface voxel and share the voxel noise and the
        blur, so the independent information is about one sample per surface voxel. The fit uses at most the
        preset's ``max_points`` (voxel-grid downsampling), which is below the surface-voxel count of most CT
        grains, so point density is not what limits it there; the errors of CT grains are dominated by
        systematic effects the residual variance does not see (partial volume, blur, the faceted
        marching-cubes surface): on synthetic CT (``benchmarks/fit_resolution.md``) the spread is about
        12-22, so for CT grains use ``morpho.ct.fit_ct(..., uncertainty="reimage")``, whose error bars are
        calibrated against the truth on synthetic CT. Eps at an active bound (0.1 or 1.9) is not accounted for.
    shape_std : (8,) float or None
        Standard errors of ``rx+, rx-, ry+, ry-, rz+, rz-, eps1, eps2`` (square roots of the covariance diagonal).
    extra : dict
        Diagnostics: ``covariance_rank``; with the orthogonal refinement also ``refine`` ("orthogonal") and
        ``noise_std`` (the noise standard deviation per coordinate estimated from the orthogonal residuals,
        physical units).
    """

    shape: PolySuperellipsoid
    center: np.ndarray
    rotation: np.ndarray
    quaternion: np.ndarray
    centroid: np.ndarray
    principal_rotation: np.ndarray
    principal_quaternion: np.ndarray
    cost: float
    rms: float
    p95: float
    converged: bool
    termination: str
    iterations: int
    time: float
    n_points: int
    n_used: int = 0
    cost_name: str = "radial"
    preset: str = ""
    backend: str = ""
    robust: bool = False
    inlier_fraction: float = 1.0
    n_candidates: int = 1
    volume_error: float = None
    iou: float = None
    source: str = None
    grain_id: object = None
    extra: dict = field(default_factory=dict)
    covariance: np.ndarray = None
    shape_std: np.ndarray = None

    def to_local(self, points):
        """World points (n, 3) -> geometric-frame coordinates (n, 3)."""
        return _rowmat(as_points(points) - self.center, self.rotation)

    def to_world(self, points):
        """Geometric-frame points (n, 3) -> world coordinates (n, 3)."""
        return _rowmat(as_points(points), self.rotation.T) + self.center

    def residuals(self, points):
        """Signed radial distance (n,) of world points to the fitted surface (< 0 inside)."""
        return self.shape.radial_distance(self.to_local(points))

    def to_dict(self):
        """JSON-safe dict (inverse: :meth:`from_dict`)."""
        def f(v):
            return None if v is None else float(v)

        return {
            "shape": self.shape.to_dict(),
            "center": [float(v) for v in self.center],
            "quaternion": [float(v) for v in self.quaternion],
            "rotation": [[float(v) for v in row] for row in self.rotation],
            "centroid": [float(v) for v in self.centroid],
            "principal_quaternion": [float(v) for v in self.principal_quaternion],
            "principal_rotation": [[float(v) for v in row] for row in self.principal_rotation],
            "cost": float(self.cost), "rms": float(self.rms), "p95": float(self.p95),
            "converged": bool(self.converged), "termination": str(self.termination),
            "iterations": int(self.iterations), "time": float(self.time), "n_points": int(self.n_points),
            "n_used": int(self.n_used), "cost_name": self.cost_name, "preset": self.preset,
            "backend": self.backend, "robust": bool(self.robust), "inlier_fraction": float(self.inlier_fraction),
            "n_candidates": int(self.n_candidates),
            "volume_error": f(self.volume_error), "iou": f(self.iou),
            "source": None if self.source is None else str(self.source),
            "grain_id": _json_id(self.grain_id),
            "extra": _json_safe(self.extra),
            "covariance": None if self.covariance is None else _json_safe(np.asarray(self.covariance)),
            "shape_std": None if self.shape_std is None else _json_safe(np.asarray(self.shape_std)),
        }

    @classmethod
    def from_dict(cls, data):
        """Rebuild a :class:`FitResult` from :meth:`to_dict` output."""
        if not isinstance(data, dict):
            raise TypeError(f"expected a dict, got {type(data).__name__}")
        missing = {"shape", "center", "quaternion", "rms", "p95", "converged"} - set(data)
        if missing:
            raise ValueError(f"fit result dict lacks {sorted(missing)}")
        shape = PolySuperellipsoid.from_dict(data["shape"])
        center = np.asarray(data["center"], dtype=np.float64)
        q = np.asarray(data["quaternion"], dtype=np.float64)
        rot = np.asarray(data["rotation"], dtype=np.float64) if data.get("rotation") is not None \
            else quaternion_to_matrix(q)
        cen, prot = _principal_pose(shape, rot, center)
        return cls(shape=shape, center=center, rotation=rot, quaternion=q,
                   centroid=np.asarray(data.get("centroid", cen), dtype=np.float64),
                   principal_rotation=np.asarray(data.get("principal_rotation", prot), dtype=np.float64),
                   principal_quaternion=np.asarray(data.get("principal_quaternion",
                                                            matrix_to_quaternion(prot)), dtype=np.float64),
                   cost=float(data.get("cost", np.nan)), rms=float(data["rms"]), p95=float(data["p95"]),
                   converged=bool(data["converged"]), termination=str(data.get("termination", "")),
                   iterations=int(data.get("iterations", 0)), time=float(data.get("time", 0.0)),
                   n_points=int(data.get("n_points", 0)), n_used=int(data.get("n_used", 0)),
                   cost_name=data.get("cost_name", "radial"), preset=data.get("preset", ""),
                   backend=data.get("backend", ""), robust=bool(data.get("robust", False)),
                   inlier_fraction=float(data.get("inlier_fraction", 1.0)),
                   n_candidates=int(data.get("n_candidates", 1)),
                   volume_error=data.get("volume_error"), iou=data.get("iou"), source=data.get("source"),
                   grain_id=data.get("grain_id"), extra=dict(data.get("extra") or {}),
                   covariance=_covariance_from_json(data.get("covariance")),
                   shape_std=_std_from_json(data.get("shape_std")))


def _rowmat(p, m):
    """``p @ m`` for points (n, 3) and a 3 x 3 matrix without BLAS: OpenBLAS runs a product of this size on all
    cores from about 30000 points on, and its worker threads keep spinning after it (CPU time charged to whatever
    runs next); a 3-term ``einsum`` is one serial pass."""
    return np.einsum("ni,ij->nj", p, m)


def _std_from_json(v):
    """Standard errors from JSON: ``None`` entries (not determined by the data) become ``inf``."""
    if v is None:
        return None
    return np.array([np.inf if e is None else float(e) for e in v], dtype=np.float64)


def _covariance_from_json(v):
    """Covariance from JSON: ``None`` becomes ``inf`` on the diagonal and NaN elsewhere (see FitResult)."""
    if v is None:
        return None
    c = np.array([[np.nan if e is None else float(e) for e in row] for row in v], dtype=np.float64)
    if c.shape != (_m.N_PARAMS, _m.N_PARAMS):
        raise ValueError(f"covariance must be {_m.N_PARAMS} x {_m.N_PARAMS}, got {c.shape}")
    d = np.diagonal(c).copy()
    d[np.isnan(d)] = np.inf
    np.fill_diagonal(c, d)
    return c


def _json_id(v):
    if v is None or isinstance(v, (str, bool)):
        return v
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v)
    return str(v)


def _json_safe(obj):
    if isinstance(obj, dict):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _json_safe(obj.tolist())
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if np.isfinite(v) else None
    if obj is None or isinstance(obj, (str, int, bool)):
        return obj
    return str(obj)


def _principal_pose(shape, rotation, center):
    _, rp = shape.principal_frame()
    return center + rotation @ shape.centroid, rotation @ rp


def z_preserving_permutations():
    """The 8 proper signed permutation matrices that map the z axis to +/- z (x, y may swap)."""
    out = []
    for perm in ((0, 1, 2), (1, 0, 2)):
        for sx in (1.0, -1.0):
            for sy in (1.0, -1.0):
                m = np.zeros((3, 3))
                m[perm[0], 0], m[perm[1], 1] = sx, sy
                m[2, 2] = 1.0
                m[2, 2] = np.linalg.det(m)  # proper: the z sign follows
                out.append(m)
    return out


def align_shape_parameters(result, rotation):
    """The fitted shape parameters and their covariance in the labelling of a reference pose.

    A PSE has equivalent descriptions under the signed axis permutations that keep its z axis (x and y may swap,
    an axis may flip, which swaps its + and - half-axes). This picks the one whose rotation is closest to
    ``rotation`` (e.g. the true pose of a synthetic grain) and relabels the 8 shape parameters and their
    covariance accordingly, so fitted and true parameters can be compared entry by entry.

    Parameters
    ----------
    result : FitResult
    rotation : (3, 3) float
        Reference rotation (``world = rotation @ local + center``).

    Returns
    -------
    params : (8,) float
        ``rx+, rx-, ry+, ry-, rz+, rz-, eps1, eps2`` in the reference labelling.
    cov : (8, 8) float or None
        Their covariance (None when the result has none).
    angle : float
        Remaining rotation angle (radians) between the relabelled fitted frame and ``rotation``.
    """
    rot = np.asarray(rotation, dtype=np.float64)
    best = None
    for m in z_preserving_permutations():
        # world = R_fit q_fit = (R_fit m^T) (m q_fit): the relabelled frame is R_fit m^T with coordinates m q_fit
        rr = result.rotation @ m.T
        c = np.clip((np.trace(rot.T @ rr) - 1.0) / 2.0, -1.0, 1.0)
        ang = float(np.arccos(c))
        if best is None or ang < best[0]:
            best = (ang, m)
    ang, m = best
    idx = np.empty(8, dtype=np.int64)
    for i in range(3):
        j = int(np.flatnonzero(m[i])[0])
        plus = m[i, j] > 0
        idx[2 * i] = 2 * j if plus else 2 * j + 1
        idx[2 * i + 1] = 2 * j + 1 if plus else 2 * j
    idx[6], idx[7] = 6, 7
    p = np.r_[result.shape.radii, result.shape.eps1, result.shape.eps2][idx]
    cov = None if result.covariance is None else np.asarray(result.covariance)[np.ix_(idx, idx)]
    return p, cov, ang


# ---------------------------------------------------------------------------------------------- geometry helpers
def world_aabb(shape, rotation, center):
    """Exact world axis-aligned bounding box (2, 3) of a posed shape, from six support calls."""
    rotation = np.asarray(rotation, dtype=np.float64)
    dirs = np.vstack([np.eye(3), -np.eye(3)]) @ rotation  # world axes in the local frame (rows)
    s = shape.support(dirs) @ rotation.T + center
    return np.array([[s[3, 0], s[4, 1], s[5, 2]], [s[0, 0], s[1, 1], s[2, 2]]])


def solid_iou(a, b, n_points=2 ** 16, seed=0):
    """Volumetric IoU of two posed PSE solids by scrambled Sobol sampling of their common bounding box.

    Parameters
    ----------
    a, b : FitResult or tuple (PolySuperellipsoid, rotation (3, 3), center (3,))
    n_points : int
        Power of two.

    Returns
    -------
    float
    """
    from scipy.stats import qmc

    def unpack(s):
        if isinstance(s, FitResult):
            return s.shape, s.rotation, s.center
        shape, rot, cen = s
        return shape, np.asarray(rot, dtype=np.float64), np.asarray(cen, dtype=np.float64)

    sa, ra, ca = unpack(a)
    sb, rb, cb = unpack(b)
    ba, bb = world_aabb(sa, ra, ca), world_aabb(sb, rb, cb)
    lo, hi = np.minimum(ba[0], bb[0]), np.maximum(ba[1], bb[1])
    m = int(np.round(np.log2(n_points)))
    u = qmc.Sobol(3, scramble=True, seed=seed).random_base2(m)
    p = lo + u * (hi - lo)
    ina = sa.contains(_rowmat(p - ca, ra))
    inb = sb.contains(_rowmat(p - cb, rb))
    union = np.count_nonzero(ina | inb)
    return float(np.count_nonzero(ina & inb) / union) if union else 0.0


def mask_iou(shape, rotation, center, mask, origin, voxel_size, supersample=2):
    """Volumetric IoU of a posed PSE with a voxel mask.

    Parameters
    ----------
    shape : PolySuperellipsoid
    rotation : (3, 3) float
    center : (3,) float
    mask : (nx, ny, nz) bool
        Voxel mask; voxel ``(i, j, k)`` is the cube centred at ``origin + voxel_size * (i, j, k)``.
    origin : (3,) float
    voxel_size : float or (3,) float
    supersample : int
        Sub-samples per voxel edge for the PSE indicator.

    Returns
    -------
    float
    """
    mask = np.asarray(mask, dtype=bool)
    vs = np.broadcast_to(np.asarray(voxel_size, dtype=np.float64), (3,))
    origin = np.asarray(origin, dtype=np.float64)
    box = world_aabb(shape, rotation, center)
    lo = np.minimum(box[0], origin - 0.5 * vs)
    hi = np.maximum(box[1], origin + (np.array(mask.shape) - 0.5) * vs)
    h = vs / int(supersample)
    axes = [np.arange(lo[k] + 0.5 * h[k], hi[k], h[k]) for k in range(3)]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    idx = np.floor((g - origin) / vs + 0.5).astype(np.int64)
    valid = np.all((idx >= 0) & (idx < np.array(mask.shape)), axis=1)
    inm = np.zeros(len(g), dtype=bool)
    inm[valid] = mask[idx[valid, 0], idx[valid, 1], idx[valid, 2]]
    ins = shape.contains(_rowmat(g - center, np.asarray(rotation, dtype=np.float64)))
    union = np.count_nonzero(inm | ins)
    return float(np.count_nonzero(inm & ins) / union) if union else 0.0


# ---------------------------------------------------------------------------------------------- preprocessing
def _cols(a):
    """``(n, 3)`` -> C-contiguous ``(3, n)``: NumPy's reductions over axis 0 of an ``(n, 3)`` array are about 10x
    slower than over the rows of its transpose (a copy of a few thousand points costs less than the difference)."""
    return np.ascontiguousarray(a.T)


def _voxel_downsample(p, target, rng, average=True):
    """Voxel-grid downsampling to about ``target`` points (centroid of each occupied cell, or with
    ``average=False`` one of its points at random), then a random cut.

    The centroid of a cell averages the noise but lies inside a convex surface (by about the curvature times the
    cell size squared over 16): at low noise and many points that shrinkage is larger than the standard error of
    a half-axis (``benchmarks/fit_bias.md``), so the bias-corrected refinement (``refine="orthogonal"``) keeps
    original points (unbiased, with the noise the correction assumes)."""
    if len(p) <= target:
        return p
    pt = _cols(p)
    pmin = pt.min(axis=1)
    ext = pt.max(axis=1) - pmin
    # a closed surface of extent L has area ~ 2 (Lx Ly + Ly Lz + Lz Lx); cells of side h hold ~ area / h^2
    area = 2.0 * (ext[0] * ext[1] + ext[1] * ext[2] + ext[2] * ext[0])
    h = np.sqrt(area / target) * 0.9
    rel = p - pmin
    for _ in range(4):
        ijk = np.floor(rel / h).astype(np.int64)
        # floor is monotonic: the largest cell index of each axis is that of the largest coordinate
        dims = np.floor(ext / h).astype(np.int64) + 1
        key = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]  # one int64 per cell
        n_cells = int(dims[0]) * int(dims[1]) * int(dims[2])
        if n_cells <= 8 * len(p) + 100_000:
            # dense occupancy count instead of a sort (np.unique): the same cells in the same (key) order
            occ = np.bincount(key, minlength=n_cells)
            full = occ > 0
            counts = occ[full]
            inv = (np.cumsum(full) - 1)[key]
        else:
            _, inv, counts = np.unique(key, return_inverse=True, return_counts=True)
            inv = inv.ravel()
        if len(counts) >= target or h < 1e-12:
            break
        h *= np.sqrt(len(counts) / target) * 0.9
    if average:
        out = np.stack([np.bincount(inv, p[:, k], len(counts)) for k in range(3)], axis=1)
        out /= counts[:, None]
    else:
        # one random member per cell: the first of each cell in a random order of the points
        order = rng.permutation(len(p))
        first = np.full(len(counts), len(p), dtype=np.int64)
        np.minimum.at(first, inv[order], np.arange(len(p)))
        out = p[np.sort(order[first])]
    if len(out) > target:
        out = out[rng.choice(len(out), target, replace=False)]
    return out


def _statistical_outlier_removal(p, nb_neighbors=20, std_ratio=2.0):
    """Indices of the points kept by open3d's statistical outlier removal (scipy KD-tree if open3d is absent)."""
    try:
        import open3d as o3d
    except ImportError:  # pragma: no cover - open3d is a dependency, the fallback keeps the library usable
        from scipy.spatial import cKDTree
        k = min(nb_neighbors + 1, len(p))
        d, _ = cKDTree(p).query(p, k=k)
        md = d[:, 1:].mean(axis=1)
        return np.flatnonzero(md <= md.mean() + std_ratio * md.std())
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(p, dtype=np.float64)))
    _, idx = pc.remove_statistical_outlier(nb_neighbors=int(nb_neighbors), std_ratio=float(std_ratio))
    return np.asarray(idx, dtype=np.int64)


def _density_filter(p, k=8, n_mad=2.5, passes=2):
    """Indices of points whose mean distance to their ``k`` nearest neighbours is not an outlier.

    A robust variant of statistical outlier removal: the threshold is ``median + n_mad * 1.4826 MAD`` of the
    mean neighbour distance, so a large fraction of scattered outliers does not inflate it (open3d's
    mean + std rule keeps most of a 30% uniform background).
    """
    from scipy.spatial import cKDTree

    idx = np.arange(len(p))
    for _ in range(int(passes)):
        q = p[idx]
        kk = min(k + 1, len(q))
        d, _ = cKDTree(q).query(q, k=kk)
        md = d[:, 1:].mean(axis=1)
        med = np.median(md)
        mad = 1.4826 * np.median(np.abs(md - med))
        keep = md <= med + n_mad * max(mad, 1e-12 * med)
        if keep.all() or np.count_nonzero(keep) < MIN_POINTS:
            break
        idx = idx[keep]
    return idx


def prepare_points(points, min_points=MIN_POINTS):
    """Validate a cloud: finite, (n, 3), enough distinct points, not planar or collinear.

    Returns
    -------
    (m, 3) float
        The distinct points (exact duplicates removed).
    """
    p = as_points(points, name="points")
    if len(p) == 0:
        raise ValueError("points is empty: a PSE fit needs a surface point cloud")
    # exact duplicates are adjacent after sorting by a 64-bit hash of the coordinates' bits (one integer sort
    # instead of a 3-key lexsort, 7x faster); "+ 0.0" maps -0.0 to 0.0 so equal values have equal bits
    q = p + 0.0
    b = q.view(np.uint64)
    h = (b[:, 0] * np.uint64(0x9E3779B97F4A7C15)) ^ (b[:, 1] * np.uint64(0xC2B2AE3D27D4EB4F)) \
        ^ (b[:, 2] * np.uint64(0x165667B19E3779F9))
    hs = np.sort(h)
    if np.any(hs[1:] == hs[:-1]):
        # equal hashes: possible duplicates (the input order is kept only for a cloud without them)
        order = np.argsort(h)
        sp = q[order]
        keep = np.ones(len(sp), dtype=bool)
        keep[1:] = np.any(sp[1:] != sp[:-1], axis=1)
        uniq = sp[keep]
    else:
        uniq = q
    if len(uniq) < len(p):
        logger.debug("dropped %d duplicate points", len(p) - len(uniq))
    if len(uniq) < min_points:
        raise ValueError(f"points has {len(uniq)} distinct points (of {len(p)}); a 14-parameter PSE fit needs "
                         f"at least {min_points}")
    c = uniq - _cols(uniq).mean(axis=1)
    # singular values of the centred cloud from its 3 x 3 scatter (einsum: no BLAS/LAPACK thread pool on a
    # tiny problem); sqrt(eigenvalue) resolves ratios down to ~1e-8, far below the 1e-6 thresholds
    sv = np.sqrt(np.clip(np.linalg.eigvalsh(np.einsum("ni,nj->ij", c, c)), 0.0, None))[::-1]
    if sv[0] == 0.0:
        raise ValueError("points are all identical")
    if sv[1] < 1e-6 * sv[0]:
        raise ValueError("points are collinear: a PSE cannot be fitted to a line")
    if sv[2] < 1e-6 * sv[0]:
        raise ValueError("points are planar: a PSE cannot be fitted to a flat cloud")
    return uniq


def _pca(p, weights=None):
    if weights is None:
        mean = _cols(p).mean(axis=1)
        c = p - mean
        cov = np.einsum("ni,nj->ij", c, c) / len(p)
    else:
        w = weights
        mean = (w[:, None] * p).sum(0) / w.sum()
        c = p - mean
        cov = np.einsum("n,ni,nj->ij", w, c, c) / w.sum()
    evals, evecs = np.linalg.eigh(cov)
    if np.linalg.det(evecs) < 0:
        evecs[:, 2] *= -1
    return mean, evals, evecs


# ---------------------------------------------------------------------------------------------- the fit
def _initial_x(y, r0, quantile, eps0=(1.0, 1.0)):
    """Start vector: centre at the origin of the normalised cloud, radii from the +/- extents along ``r0``."""
    loc = y @ r0
    x = np.zeros(_m.N_PARAMS)
    for k in range(3):
        col = loc[:, k]
        hi = np.quantile(col, quantile) if quantile < 1 else col.max()
        lo = np.quantile(col, 1 - quantile) if quantile < 1 else col.min()
        x[2 * k] = max(hi, 1e-2)
        x[2 * k + 1] = max(-lo, 1e-2)
    x[6], x[7] = eps0
    return x


def _frames(evecs, starts):
    """Reference frames for the axis assignments: z = smallest, largest, middle principal axis (right-handed)."""
    # cyclic permutations of the columns keep det = +1
    orders = [(1, 2, 0), (0, 1, 2), (2, 0, 1)]  # columns (x, y, z) taken from the ascending-eigenvalue axes
    frames = []
    for perm in orders[:max(1, min(3, int(starts)))]:
        frames.append(evecs[:, list(perm)])
    return frames


def _dual_candidates(x, r0, lower, upper, threshold=0.3):
    """EMS-style duality switches of a solution: eps -> 2 - eps about each axis, with a 45-degree turn."""
    out = []
    e1, e2 = x[6], x[7]
    rot = _m.so3_exp(x[11:14])
    if abs(e1 - 1.0) > threshold:
        # xy cross-section: turn 45 degrees about z, exponent 2 - eps1
        f = 2.0 ** ((1.0 - e1) / 2.0)
        rxy = 0.5 * (0.5 * (x[0] + x[1]) + 0.5 * (x[2] + x[3])) * f
        xn = x.copy()
        xn[0:4] = rxy
        xn[6] = 2.0 - e1
        turn = _m.so3_exp(np.array([0.0, 0.0, np.pi / 4]))
        out.append((xn, r0 @ rot @ turn))
    if abs(e2 - 1.0) > threshold:
        f = 2.0 ** ((1.0 - e2) / 2.0)
        for axis in (0, 1):
            xn = x.copy()
            k = 2 * axis
            rm = 0.5 * (0.5 * (x[k] + x[k + 1]) + 0.5 * (x[4] + x[5])) * f
            xn[k:k + 2] = rm
            xn[4:6] = rm
            xn[7] = 2.0 - e2
            wv = np.zeros(3)
            wv[1 - axis] = np.pi / 4  # turning about the other in-plane axis mixes this axis with z
            out.append((xn, r0 @ rot @ _m.so3_exp(wv)))
    res = []
    for xn, rn in out:
        xn = xn.copy()
        xn[11:14] = 0.0
        xn[:8] = np.clip(xn[:8], lower[:8] + 1e-9, upper[:8] - 1e-9)
        res.append((xn, rn))
    return res


def _percentile(a, q):
    """``np.percentile(a, q)`` (linear interpolation) from a partial sort (a fraction of the cost)."""
    n = len(a)
    k = (n - 1) * q / 100.0
    lo = int(np.floor(k))
    hi = min(lo + 1, n - 1)
    part = np.partition(a, [lo, hi])
    return float(part[lo] + (part[hi] - part[lo]) * (k - lo))


def _radial(x, y, r0):
    """Radial distances (n,) of the normalised points (compiled kernel)."""
    d = np.empty(len(y))
    _fit_cy.evaluate_into(np.ascontiguousarray(x, dtype=np.float64), y, np.ascontiguousarray(r0), 0, None, d, None)
    return d


def _score(x, y, r0, sw=None):
    """Mean squared radial distance (weighted) of the normalised points."""
    d = _radial(x, y, r0)
    if sw is None:
        return float(np.mean(d * d))
    w = sw * sw
    return float(np.sum(w * d * d) / max(np.sum(w), 1e-300))


def _residual_variance(r, sw, npar=_m.N_PARAMS):
    """``sum r^2 / (n_eff - npar)`` of (weighted) residuals ``r``; ``n_eff`` = n or the sum of the weights."""
    n_eff = float(np.sum(sw * sw)) if sw is not None else float(len(r))
    dof = n_eff - npar
    return float(r @ r) / dof if dof > 0 else np.inf


def _refine_orthogonal(res, y, r0, lower, upper, sw, backend, kw):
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
    s2 = _residual_variance(d, sw)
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


def _covariance(x, y, r0, cost, sw, scale, cutoff=1e-10, off=None):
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


def _em_weights(d, sigma, w0, spread):
    """Posterior inlier probability of radial distances ``d`` against a uniform outlier component."""
    g = np.exp(-0.5 * (d / sigma) ** 2) / (np.sqrt(2 * np.pi) * sigma)
    u = 1.0 / spread
    return w0 * g / (w0 * g + (1.0 - w0) * u + 1e-300)


def _resolve_options(preset, options):
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose one of {sorted(PRESETS)}")
    opts = dict(PRESETS[preset])
    opts.update(kernel="compiled", eps_bounds=(0.1, 1.9), loss=None, loss_scale=None, outlier_removal=None, seed=0,
                reference=None, source=None, grain_id=None, quantile=None)
    unknown = set(options) - set(opts)
    if unknown:
        raise TypeError(f"fit_points got unknown option(s) {sorted(unknown)}; valid: {sorted(opts)}")
    opts.update({k: v for k, v in options.items()})
    if opts["kernel"] not in _m.KERNELS:
        raise ValueError(f"unknown kernel {opts['kernel']!r}; choose one of {_m.KERNELS}")
    if opts["cost"] not in COSTS:
        raise ValueError(f"unknown cost {opts['cost']!r}; choose one of {COSTS}")
    if opts["refine"] not in REFINEMENTS:
        raise ValueError(f"unknown refine {opts['refine']!r}; choose one of {REFINEMENTS}")
    lo, hi = opts["eps_bounds"]
    if not (0.0 < lo < hi < 2.0):
        raise ValueError(f"eps_bounds must satisfy 0 < low < high < 2, got {opts['eps_bounds']!r}")
    if int(opts["max_points"]) < MIN_POINTS:
        raise ValueError(f"max_points must be >= {MIN_POINTS}, got {opts['max_points']}")
    return opts


def fit_points(points, preset="balanced", robust=False, **options):
    """Fit a posed poly-superellipsoid to a surface point cloud.

    Parameters
    ----------
    points : (n, 3) float
        Surface points in world coordinates (any length unit; the result uses the same unit).
    preset : {"fast", "balanced", "accurate"}
        Speed/accuracy trade-off (:data:`PRESETS`).
    robust : bool
        Outlier-robust mode: statistical outlier removal, a Cauchy loss for the starts and EM inlier weights
        against a uniform outlier component.
    **options
        Override preset entries: ``max_points``, ``cost`` ("radial", "solina", "inside_outside"), ``starts``
        (1-3 axis assignments), ``duality`` (bool), ``max_iterations``, ``tolerance``, ``backend`` ("lm", "ceres"
        or "scipy"), ``em_iterations``, ``coarse_points`` (subset size of the coarse multi-start stage, 0 = off;
        not used in robust mode), ``refine`` (None or "orthogonal": the bias-corrected orthogonal-distance
        refinement of the winner, default of preset "accurate"); ``kernel`` ("compiled", or "numpy" for the slow NumPy reference model,
        Ceres/scipy backends only); and ``eps_bounds`` (default (0.1, 1.9)), ``loss`` ("huber", "cauchy",
        "soft_l1"; applies to the plain mode), ``loss_scale`` (in units of the cloud's RMS radius),
        ``outlier_removal`` (bool; default = ``robust``), ``quantile`` of the initial extents, ``seed``,
        ``reference`` (a closed solid to score against: a ``ct.Grain``, a ``(shape, rotation, center)`` tuple,
        a watertight ``trimesh.Trimesh`` or a volume as float), ``source`` and ``grain_id`` (copied into the
        result).

    Returns
    -------
    FitResult

    Raises
    ------
    ValueError
        NaN/inf coordinates, fewer than 20 distinct points, planar or collinear clouds, bad options.
    """
    t0 = time.perf_counter()
    opts = _resolve_options(preset, options)
    p_all = prepare_points(points)
    n_input = len(as_points(points))
    rng = np.random.default_rng(opts["seed"])
    remove = robust if opts["outlier_removal"] is None else bool(opts["outlier_removal"])
    p = p_all
    if remove and len(p) > 30:
        keep = _density_filter(p) if robust else _statistical_outlier_removal(p)
        if len(keep) >= MIN_POINTS:
            p = p[keep]
    p = _voxel_downsample(p, int(opts["max_points"]), rng, average=opts["refine"] is None)
    if len(p) < MIN_POINTS:
        raise ValueError(f"only {len(p)} points remain after preprocessing; at least {MIN_POINTS} are needed")

    # normalise: centre at the (robust) mean, unit RMS radius
    pt = _cols(p)
    mean = np.median(pt, axis=1) if robust else pt.mean(axis=1)
    dp = p - mean
    scale = float(np.sqrt(np.mean(np.einsum("ni,ni->n", dp, dp))))
    y = np.ascontiguousarray((p - mean) / scale)
    _, _, evecs = _pca(y)

    e_lo, e_hi = opts["eps_bounds"]
    lower = np.full(_m.N_PARAMS, -np.inf)
    upper = np.full(_m.N_PARAMS, np.inf)
    lower[:6], upper[:6] = 1e-3, 1e2
    lower[6:8], upper[6:8] = e_lo, e_hi
    backend, cost = opts["backend"], opts["cost"]
    quantile = opts["quantile"] if opts["quantile"] is not None else (0.98 if robust else 1.0)
    kw = dict(max_iterations=opts["max_iterations"], tolerance=opts["tolerance"], kernel=opts["kernel"])
    if robust:
        loss, loss_scale = "cauchy", (0.05 if opts["loss_scale"] is None else opts["loss_scale"])
    else:
        loss, loss_scale = opts["loss"], (0.05 if opts["loss_scale"] is None else opts["loss_scale"])

    # coarse-to-fine: the starts (and the duality candidates) are solved on a random subset of the points, only
    # the winner is refined on all of them (the ranking of the starts needs far fewer points than the final
    # accuracy; this saves most of the solver time of the larger presets)
    # (not in robust mode: with outliers and partial views the subset's ranking of the starts is not reliable,
    # measured on the benchmark's partial views: a runaway half-axis of an unobserved side wins on the subset)
    n_coarse = int(opts["coarse_points"] or 0)
    if not robust and n_coarse >= MIN_POINTS and len(y) > 1.5 * n_coarse:
        ci = np.sort(rng.choice(len(y), n_coarse, replace=False))
        yc = np.ascontiguousarray(y[ci])
        kw_c = dict(kw, tolerance=max(float(opts["tolerance"]), COARSE_TOLERANCE))
    else:
        ci, yc, kw_c = None, y, kw

    candidates = []
    for r0 in _frames(evecs, opts["starts"]):
        x0 = _initial_x(y, r0, quantile)
        res = _s.solve(backend, x0, yc, r0, cost, lower, upper, loss=loss, loss_scale=loss_scale, **kw_c)
        candidates.append((res, r0))

    def robust_score(d):
        if not robust:
            return float(np.mean(d * d))
        return float(np.mean(np.log1p((d / loss_scale) ** 2)))

    ranked = sorted(((robust_score(d), d, res, r0) for res, r0 in candidates
                     for d in (_radial(res.x, yc, r0),)), key=lambda c: c[0])
    if ci is None:
        _, _, best_res, best_r0 = ranked[0]
    else:
        # refine on all points every start that is competitive on the subset and is not the same surface as one
        # refined already (equal radial distances of the subset points: the starts of a clean cloud mostly
        # converge to one solid in different axis labellings)
        refined = []
        for sc_c, d_c, res, r0 in ranked:
            if sc_c > ranked[0][0] * COARSE_MARGIN + 1e-300 and refined:
                break
            if any(np.max(np.abs(d_c - d_o)) < COARSE_SAME for d_o in refined):
                continue
            refined.append(d_c)
            res = _s.solve(backend, res.x, y, r0, cost, lower, upper, loss=loss, loss_scale=loss_scale, **kw)
            sc = robust_score(_radial(res.x, y, r0))
            if len(refined) == 1 or sc < best_sc:
                best_res, best_r0, best_sc = res, r0, sc
    n_cand = len(candidates)

    sw = None
    inlier_fraction = 1.0
    if robust:
        d = _radial(best_res.x, y, best_r0)
        spread = 2.0 * float(np.sqrt(np.max(np.einsum("ni,ni->n", y, y))))
        sigma = max(1.4826 * float(np.median(np.abs(d))), 1e-3)
        w0 = 0.7
        for _ in range(int(opts["em_iterations"])):
            w = _em_weights(d, sigma, w0, spread)
            w0 = float(np.clip(w.mean(), 0.05, 0.999))
            sigma = max(float(np.sqrt(np.sum(w * d * d) / max(w.sum(), 1e-12))), 1e-3)
            sw = np.sqrt(w)
            x_prev = best_res.x
            best_res = _s.solve(backend, best_res.x, y, best_r0, cost, lower, upper, sw=sw, **kw)
            d = _radial(best_res.x, y, best_r0)
            if np.max(np.abs(best_res.x - x_prev)) < 1e-5:
                break
        inlier_fraction = float(np.mean(_em_weights(d, sigma, w0, spread) > 0.5))

    if opts["duality"]:
        base = _score(best_res.x, y, best_r0, sw)
        swc = sw if (ci is None or sw is None) else np.ascontiguousarray(sw[ci])
        base_c = base if ci is None else _score(best_res.x, yc, best_r0, swc)
        for xn, rn in _dual_candidates(best_res.x, best_r0, lower, upper):
            res = _s.solve(backend, xn, yc, rn, cost, lower, upper, sw=swc, **kw_c)
            n_cand += 1
            if ci is not None:
                # refine on all points only a candidate that is competitive on the subset
                if not _score(res.x, yc, rn, swc) < base_c * COARSE_MARGIN:
                    continue
                res = _s.solve(backend, res.x, y, rn, cost, lower, upper, sw=sw, **kw)
            sc = _score(res.x, y, rn, sw)
            if sc < base * (1 - 1e-6):
                logger.debug("duality switch improved the score %.3g -> %.3g", base, sc)
                best_res, best_r0, base = res, rn, sc
                if ci is not None:
                    base_c = _score(res.x, yc, rn, swc)

    cov_cost, off = cost, None
    if opts["refine"] == "orthogonal":
        kw_r = dict(kw, tolerance=max(float(opts["tolerance"]), REFINE_TOLERANCE),
                    max_iterations=min(int(opts["max_iterations"]), REFINE_ITERATIONS))
        best_res, off, noise = _refine_orthogonal(best_res, y, best_r0, lower, upper, sw, backend, kw_r)
        cov_cost = "orthogonal"

    x = best_res.x
    shape = PolySuperellipsoid(x[:6] * scale, float(x[6]), float(x[7]))
    rotation = best_r0 @ _m.so3_exp(x[11:14])
    center = mean + scale * x[8:11]
    quat = matrix_to_quaternion(rotation)
    centroid, prot = _principal_pose(shape, rotation, center)

    # residual statistics over the validated input points (inliers only in robust mode)
    # (the compiled radial distance in the normalised frame, times the scale: shape.radial_distance of the
    # local coordinates, in one C loop)
    d_all = scale * np.abs(_radial(x, (p_all - mean) / scale, best_r0))
    if robust:
        w2 = np.ones(len(y)) if sw is None else sw ** 2  # sw is None with em_iterations=0
        sig = max(np.sqrt(np.mean(_radial(x, y, best_r0) ** 2 * w2) / max(np.mean(w2), 1e-12)) * scale, 1e-12)
        inl = d_all <= 3.0 * sig
        d_stat = d_all[inl] if np.count_nonzero(inl) >= MIN_POINTS else d_all
    else:
        d_stat = d_all
    rms = float(np.sqrt(np.mean(d_stat ** 2)))
    p95 = _percentile(d_stat, 95.0)

    cov, rank = _covariance(x, y, best_r0, cov_cost, sw, scale, off=off)
    result = FitResult(shape=shape, center=center, rotation=rotation, quaternion=quat, centroid=centroid,
                       principal_rotation=prot, principal_quaternion=matrix_to_quaternion(prot),
                       cost=float(best_res.cost), rms=rms, p95=p95, converged=bool(best_res.converged),
                       termination=best_res.termination, iterations=int(best_res.iterations), time=0.0,
                       n_points=n_input, n_used=len(p), cost_name=cost, preset=preset, backend=best_res.backend,
                       robust=bool(robust), inlier_fraction=inlier_fraction, n_candidates=n_cand,
                       source=opts["source"], grain_id=opts["grain_id"], covariance=cov,
                       shape_std=np.sqrt(np.diagonal(cov)[:8]))
    result.extra["covariance_rank"] = rank
    if off is not None:
        result.extra["refine"] = "orthogonal"
        result.extra["noise_std"] = float(noise * scale)
    if opts["reference"] is not None:
        result.volume_error, result.iou = compare_to_reference(result, opts["reference"])
    if not result.converged:
        logger.info("fit did not converge: %s", result.termination)
    result.time = time.perf_counter() - t0
    return result


def _mesh_contains(mesh, points):
    """Inside test of points (n, 3) against a closed mesh: open3d ray casting (fast), trimesh as fallback."""
    try:
        import open3d as o3d
    except ImportError:  # pragma: no cover
        return mesh.contains(points)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, dtype=np.float32)),
                        o3d.core.Tensor(np.asarray(mesh.faces, dtype=np.uint32)))
    occ = scene.compute_occupancy(o3d.core.Tensor(np.asarray(points, dtype=np.float32)))
    return occ.numpy().astype(bool)


def compare_to_reference(result, reference, n_points=2 ** 15):
    """Relative volume error and volumetric IoU of a fit against a closed reference solid.

    Parameters
    ----------
    result : FitResult
    reference : ct.Grain, (shape, rotation, center) tuple, watertight trimesh.Trimesh, or float volume

    Returns
    -------
    volume_error : float
    iou : float or None
        None for a bare volume.
    """
    vfit = result.shape.volume
    if isinstance(reference, (int, float, np.floating)) and not isinstance(reference, bool):
        vref = float(reference)
        if not vref > 0:
            raise ValueError(f"reference volume must be > 0, got {reference!r}")
        return (vfit - vref) / vref, None
    if isinstance(reference, tuple) and len(reference) == 3:
        vref = reference[0].volume
        return (vfit - vref) / vref, solid_iou(result, reference, n_points)
    if hasattr(reference, "mask") and hasattr(reference, "voxel_size"):
        vref = float(reference.voxel_volume)
        iou = mask_iou(result.shape, result.rotation, result.center, reference.mask, reference.origin,
                       reference.voxel_size)
        return (vfit - vref) / vref, iou
    if hasattr(reference, "vertices") and hasattr(reference, "faces"):
        if not reference.is_watertight:
            raise ValueError("reference mesh is not watertight; its volume and IoU are undefined")
        vref = float(abs(reference.volume))
        from scipy.stats import qmc
        box = world_aabb(result.shape, result.rotation, result.center)
        lo = np.minimum(box[0], reference.bounds[0])
        hi = np.maximum(box[1], reference.bounds[1])
        u = qmc.Sobol(3, scramble=True, seed=0).random_base2(int(np.log2(n_points)))
        pts = lo + u * (hi - lo)
        ina = result.shape.contains(result.to_local(pts))
        inb = _mesh_contains(reference, pts)
        union = np.count_nonzero(ina | inb)
        return (vfit - vref) / vref, float(np.count_nonzero(ina & inb) / union) if union else 0.0
    raise TypeError(f"unsupported reference of type {type(reference).__name__}")
