"""The fit driver, :func:`fit_points`: preprocessing, normalisation, multi-start, EM weights, duality switches,
refinement, residual statistics and the covariance of one grain.
"""
import logging
import time

import numpy as np

from .. import _fit_model as _m
from .. import _fit_solvers as _s
from .._validate import as_points
from ..shape import PolySuperellipsoid
from ..transforms import matrix_to_quaternion
from .compare import compare_to_reference
from .covariance import parameter_covariance
from .options import COARSE_MARGIN, COARSE_SAME, COARSE_TOLERANCE, MIN_POINTS, REFINE_ITERATIONS, REFINE_TOLERANCE
from .options import resolve_options
from .points import columns_of, density_filter, pca, prepare_points, statistical_outlier_removal, voxel_downsample
from .refine import refine_orthogonal
from .result import FitResult, principal_pose
from .scores import em_weights, percentile, radial, score
from .starts import dual_candidates, initial_x, start_frames

logger = logging.getLogger("morpho.fit")

__all__ = ["fit_points"]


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
    opts = resolve_options(preset, options)
    p_all = prepare_points(points)
    n_input = len(as_points(points))
    rng = np.random.default_rng(opts["seed"])
    remove = robust if opts["outlier_removal"] is None else bool(opts["outlier_removal"])
    p = p_all
    if remove and len(p) > 30:
        keep = density_filter(p) if robust else statistical_outlier_removal(p)
        if len(keep) >= MIN_POINTS:
            p = p[keep]
    p = voxel_downsample(p, int(opts["max_points"]), rng, average=opts["refine"] is None)
    if len(p) < MIN_POINTS:
        raise ValueError(f"only {len(p)} points remain after preprocessing; at least {MIN_POINTS} are needed")

    # normalise: centre at the (robust) mean, unit RMS radius
    pt = columns_of(p)
    mean = np.median(pt, axis=1) if robust else pt.mean(axis=1)
    dp = p - mean
    scale = float(np.sqrt(np.mean(np.einsum("ni,ni->n", dp, dp))))
    y = np.ascontiguousarray((p - mean) / scale)
    _, _, evecs = pca(y)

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
    for r0 in start_frames(evecs, opts["starts"]):
        x0 = initial_x(y, r0, quantile)
        res = _s.solve(backend, x0, yc, r0, cost, lower, upper, loss=loss, loss_scale=loss_scale, **kw_c)
        candidates.append((res, r0))

    def robust_score(d):
        if not robust:
            return float(np.mean(d * d))
        return float(np.mean(np.log1p((d / loss_scale) ** 2)))

    ranked = sorted(((robust_score(d), d, res, r0) for res, r0 in candidates
                     for d in (radial(res.x, yc, r0),)), key=lambda c: c[0])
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
            sc = robust_score(radial(res.x, y, r0))
            if len(refined) == 1 or sc < best_sc:
                best_res, best_r0, best_sc = res, r0, sc
    n_cand = len(candidates)

    sw = None
    inlier_fraction = 1.0
    if robust:
        d = radial(best_res.x, y, best_r0)
        spread = 2.0 * float(np.sqrt(np.max(np.einsum("ni,ni->n", y, y))))
        sigma = max(1.4826 * float(np.median(np.abs(d))), 1e-3)
        w0 = 0.7
        for _ in range(int(opts["em_iterations"])):
            w = em_weights(d, sigma, w0, spread)
            w0 = float(np.clip(w.mean(), 0.05, 0.999))
            sigma = max(float(np.sqrt(np.sum(w * d * d) / max(w.sum(), 1e-12))), 1e-3)
            sw = np.sqrt(w)
            x_prev = best_res.x
            best_res = _s.solve(backend, best_res.x, y, best_r0, cost, lower, upper, sw=sw, **kw)
            d = radial(best_res.x, y, best_r0)
            if np.max(np.abs(best_res.x - x_prev)) < 1e-5:
                break
        inlier_fraction = float(np.mean(em_weights(d, sigma, w0, spread) > 0.5))

    if opts["duality"]:
        base = score(best_res.x, y, best_r0, sw)
        swc = sw if (ci is None or sw is None) else np.ascontiguousarray(sw[ci])
        base_c = base if ci is None else score(best_res.x, yc, best_r0, swc)
        for xn, rn in dual_candidates(best_res.x, best_r0, lower, upper):
            res = _s.solve(backend, xn, yc, rn, cost, lower, upper, sw=swc, **kw_c)
            n_cand += 1
            if ci is not None:
                # refine on all points only a candidate that is competitive on the subset
                if not score(res.x, yc, rn, swc) < base_c * COARSE_MARGIN:
                    continue
                res = _s.solve(backend, res.x, y, rn, cost, lower, upper, sw=sw, **kw)
            sc = score(res.x, y, rn, sw)
            if sc < base * (1 - 1e-6):
                logger.debug("duality switch improved the score %.3g -> %.3g", base, sc)
                best_res, best_r0, base = res, rn, sc
                if ci is not None:
                    base_c = score(res.x, yc, rn, swc)

    cov_cost, off = cost, None
    if opts["refine"] == "orthogonal":
        kw_r = dict(kw, tolerance=max(float(opts["tolerance"]), REFINE_TOLERANCE),
                    max_iterations=min(int(opts["max_iterations"]), REFINE_ITERATIONS))
        best_res, off, noise = refine_orthogonal(best_res, y, best_r0, lower, upper, sw, backend, kw_r)
        cov_cost = "orthogonal"

    x = best_res.x
    shape = PolySuperellipsoid(x[:6] * scale, float(x[6]), float(x[7]))
    rotation = best_r0 @ _m.so3_exp(x[11:14])
    center = mean + scale * x[8:11]
    quat = matrix_to_quaternion(rotation)
    centroid, prot = principal_pose(shape, rotation, center)

    # residual statistics over the validated input points (inliers only in robust mode)
    # (the compiled radial distance in the normalised frame, times the scale: shape.radial_distance of the
    # local coordinates, in one C loop)
    d_all = scale * np.abs(radial(x, (p_all - mean) / scale, best_r0))
    if robust:
        w2 = np.ones(len(y)) if sw is None else sw ** 2  # sw is None with em_iterations=0
        sig = max(np.sqrt(np.mean(radial(x, y, best_r0) ** 2 * w2) / max(np.mean(w2), 1e-12)) * scale, 1e-12)
        inl = d_all <= 3.0 * sig
        d_stat = d_all[inl] if np.count_nonzero(inl) >= MIN_POINTS else d_all
    else:
        d_stat = d_all
    rms = float(np.sqrt(np.mean(d_stat ** 2)))
    p95 = percentile(d_stat, 95.0)

    cov, rank = parameter_covariance(x, y, best_r0, cov_cost, sw, scale, off=off)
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
