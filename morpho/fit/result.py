"""The record of one fit, :class:`FitResult` (shape, pose, principal frame, residuals, diagnostics, covariance),
and its JSON form.
"""
from dataclasses import dataclass, field

import numpy as np

from .. import _fit_model as _m
from .._validate import as_points
from ..shape import PolySuperellipsoid
from ..transforms import matrix_to_quaternion, quaternion_to_matrix

__all__ = ["COVARIANCE_PARAMETERS", "FitResult", "rowmat", "std_from_json", "covariance_from_json", "json_id",
           "json_safe", "principal_pose"]


#: the 14 parameters of :attr:`FitResult.covariance`, in order: the 8 shape parameters (radii in the length unit of
#: the points), the world position of the geometric centre, and a rotation vector (radians) about the fitted
#: shape's own axes (``rotation -> rotation @ Exp(phi)``, zero at the fit)
COVARIANCE_PARAMETERS = ("rx+", "rx-", "ry+", "ry-", "rz+", "rz-", "eps1", "eps2", "cx", "cy", "cz",
                         "phix", "phiy", "phiz")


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
        return rowmat(as_points(points) - self.center, self.rotation)

    def to_world(self, points):
        """Geometric-frame points (n, 3) -> world coordinates (n, 3)."""
        return rowmat(as_points(points), self.rotation.T) + self.center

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
            "grain_id": json_id(self.grain_id),
            "extra": json_safe(self.extra),
            "covariance": None if self.covariance is None else json_safe(np.asarray(self.covariance)),
            "shape_std": None if self.shape_std is None else json_safe(np.asarray(self.shape_std)),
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
        cen, prot = principal_pose(shape, rot, center)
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
                   covariance=covariance_from_json(data.get("covariance")),
                   shape_std=std_from_json(data.get("shape_std")))


def rowmat(p, m):
    """``p @ m`` for points (n, 3) and a 3 x 3 matrix without BLAS: OpenBLAS runs a product of this size on all
    cores from about 30000 points on, and its worker threads keep spinning after it (CPU time charged to whatever
    runs next); a 3-term ``einsum`` is one serial pass."""
    return np.einsum("ni,ij->nj", p, m)


def std_from_json(v):
    """Standard errors from JSON: ``None`` entries (not determined by the data) become ``inf``."""
    if v is None:
        return None
    return np.array([np.inf if e is None else float(e) for e in v], dtype=np.float64)


def covariance_from_json(v):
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


def json_id(v):
    """A grain id as JSON: None, str, bool, int or float kept, anything else as its text."""
    if v is None or isinstance(v, (str, bool)):
        return v
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v)
    return str(v)


def json_safe(obj):
    """``obj`` with NumPy values as plain Python ones, non-finite floats as None, unknown objects as text."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if np.isfinite(v) else None
    if obj is None or isinstance(obj, (str, int, bool)):
        return obj
    return str(obj)


def principal_pose(shape, rotation, center):
    """World mass centre (3,) and principal axes (3, 3) of a shape posed by ``rotation`` and ``center``."""
    _, rp = shape.principal_frame()
    return center + rotation @ shape.centroid, rotation @ rp
