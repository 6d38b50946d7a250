"""Calibrated uncertainty of CT grain fits by re-imaging (parametric bootstrap).

The asymptotic covariance of :func:`morpho.fit.fit_points` sees only the scatter of the surface points about the
fitted surface; the errors of a CT grain are dominated by the imaging itself (partial volume, blur, noise, the
threshold, the marching-cubes surface of a few voxels per radius), which it does not see. This module measures them
on the scan's own terms:

1. **Imaging model, estimated around each grain** (:func:`estimate_imaging`): the grey levels of pore and grain
   are the medians of the scan's plateaus around and inside the grain (the scan-wide histogram modes for grains
   too small to have an interior plateau); the fitted grain is rendered with partial volume on the scan's voxel
   grid (:func:`render_occupancy`, supersampled occupancy from the PSE inside-outside function) and the Gaussian
   point-spread width ``sigma`` is the one whose ``pore + (grain - pore) * G_sigma(occupancy)`` fits the scan
   best in a shell around the grain (other grains masked out); the noise is the robust spread (1.4826 MAD) of
   the plateaus.
2. **Re-imaging** (:func:`reimage_draw`): ``K`` synthetic scans of the grain are rendered the same way at
   random sub-voxel offsets and slightly perturbed parameters, blurred and given independent noise of the
   estimated width, then segmented by :func:`morpho.ct.segment` with the scan's options and the scan's own grey
   threshold, and refitted by :func:`morpho.fit.fit_points` with the same preset and options
   (:func:`reimage_bootstrap`: three rounds, each around the current estimate).
3. **Uncertainty and bias** (each refit relabelled into the rendered frame): a linear regression of the refits
   on the rendered parameters gives the pipeline's mean response and its scatter; the estimate is the solid
   whose mean re-imaged refit equals the scan's fit (bias-corrected: indirect inference), the scatter mapped
   through the inverse response is the new ``covariance`` (14 parameters of
   :data:`morpho.fit.COVARIANCE_PARAMETERS`) and ``shape_std``. The result keeps the uncorrected fit, the
   asymptotic standard errors, the bias (fit - corrected) and the imaging model in ``extra["reimage"]`` and says
   ``"bias_corrected": True``.

A refit whose frame is more than 20 degrees from the rendered one (another axis chosen as z) or whose voxel volume
is off by more than 30% (the grain split or merged with noise) is not counted; with fewer than ``max(4, K // 2)``
usable refits (typically a grain whose z axis is ambiguous, eps1 close to eps2, at low resolution) the fit is
kept uncorrected and its error bars are marked not determined (infinite ``shape_std``, ``None`` in JSON;
``extra["reimage"]["status"] = "failed"``, the asymptotic ones kept in ``asymptotic_shape_std``).
The cost is about ``K`` times a segmentation of a grain-sized patch plus a fit (``extra["reimage"]["cpu_s"]``).
"""
import dataclasses
import logging
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from .batch import summarize, write_results
from .fit import (FitResult, align_shape_parameters, compare_to_reference, fit_points, world_aabb,
                  z_preserving_permutations)
from .segmentation import class_mode, grey_level, is_label_image, segment
from .shape import PolySuperellipsoid
from .transforms import matrix_to_quaternion

logger = logging.getLogger(__name__)

__all__ = ["render_occupancy", "estimate_imaging", "reimage_draw", "reimage_bootstrap", "apply_reimage",
           "scan_level", "class_levels", "reimage_summary", "store_reimage", "check_uncertainty", "DEFAULT_K",
           "UNCERTAINTY_METHODS"]

#: default number of re-imaged refits per grain (three rounds: K/4, K/4, K/2)
DEFAULT_K = 32
#: accepted values of ``uncertainty`` (``"asymptotic"``: the fit's own covariance, the default)
UNCERTAINTY_METHODS = ("asymptotic", "reimage")
#: refits whose frame is further than this from the rendered one are not counted (radians)
MAX_FRAME_ANGLE = np.radians(20.0)
#: refits whose voxel volume differs by more than this fraction from the rendered solid are not counted
MAX_VOLUME_DEVIATION = 0.3
#: margin (voxels) of a rendered patch around the grain's bounding box
MARGIN = 6
#: candidate point-spread widths (voxels) of the blur estimate
SIGMA_GRID = np.round(np.arange(0.0, 2.01, 0.1), 2)
#: standard deviation of the perturbations of the rendered half-axes (voxels) and exponents
PERTURB_RADIUS = 0.3
PERTURB_EPS = 0.04
#: exponent bounds of the fit (morpho.fit default eps_bounds)
EPS_BOUNDS = (0.1, 1.9)
#: fractions of K per round of draws (each round renders around the current estimate)
ROUNDS = (0.25, 0.25, 0.5)


def check_uncertainty(uncertainty, k):
    """Validate ``uncertainty`` and ``reimage_k``; returns ``(method, k)``."""
    if uncertainty is None:
        uncertainty = "asymptotic"
    if not isinstance(uncertainty, str) or uncertainty.lower() not in UNCERTAINTY_METHODS:
        raise ValueError(f"uncertainty must be one of {UNCERTAINTY_METHODS}, got {uncertainty!r}")
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)):
        raise TypeError(f"reimage_k must be an integer >= 4, got {k!r}")
    if int(k) < 4:
        raise ValueError(f"reimage_k must be >= 4 (a covariance of 14 parameters needs several refits), got {k}")
    return uncertainty.lower(), int(k)


# ---------------------------------------------------------------------------------------------- rendering
def render_occupancy(shape, rotation, center, grid_shape, origin, voxel_size, supersample=4):
    """Partial-volume occupancy of a posed PSE on a voxel grid.

    Parameters
    ----------
    shape : PolySuperellipsoid
    rotation : (3, 3) float
        ``world = rotation @ local + center``.
    center : (3,) float
    grid_shape : (3,) int
    origin : (3,) float
        World position of the centre of voxel ``(0, 0, 0)``; voxel ``(i, j, k)`` is the cube of edge
        ``voxel_size`` centred at ``origin + voxel_size * (i, j, k)``.
    voxel_size : float
    supersample : int
        Sub-samples per voxel edge in the voxels the surface crosses (the others are 0 or 1 exactly).

    Returns
    -------
    (nx, ny, nz) float
        Fraction of each voxel inside the solid.
    """
    n = np.asarray(grid_shape, dtype=np.int64)
    vs = float(voxel_size)
    rot = np.asarray(rotation, dtype=np.float64)
    c = np.asarray(center, dtype=np.float64)
    o = np.asarray(origin, dtype=np.float64)
    # inside test at the voxel corners: a voxel whose 8 corners agree is taken as wholly in or out
    axes = [o[k] + vs * (np.arange(n[k] + 1) - 0.5) for k in range(3)]
    corners = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    inside = shape.contains(np.einsum("ni,ij->nj", corners - c, rot)).reshape(tuple(n + 1))
    cnt = np.zeros(tuple(n), dtype=np.int8)
    for a in (0, 1):
        for b in (0, 1):
            for d in (0, 1):
                cnt += inside[a:a + n[0], b:b + n[1], d:d + n[2]]
    frac = (cnt == 8).astype(np.float64)
    band = np.argwhere((cnt > 0) & (cnt < 8))
    if len(band):
        s = int(supersample)
        offs = (np.arange(s) + 0.5) / s - 0.5
        sub = np.stack(np.meshgrid(offs, offs, offs, indexing="ij"), axis=-1).reshape(-1, 3)
        pts = (o + vs * (band[:, None, :] + sub[None])).reshape(-1, 3)
        occ = shape.contains(np.einsum("ni,ij->nj", pts - c, rot)).reshape(len(band), -1).mean(axis=1)
        frac[band[:, 0], band[:, 1], band[:, 2]] = occ
    return frac


def _patch_box(shape, rotation, center, origin_scan, voxel_size, margin, limit=None):
    """Index bounds ``lo, hi`` (3,) of a patch of the scan grid holding the posed solid plus ``margin`` voxels."""
    box = world_aabb(shape, rotation, center)
    lo = np.floor((box[0] - origin_scan) / voxel_size).astype(np.int64) - margin
    hi = np.ceil((box[1] - origin_scan) / voxel_size).astype(np.int64) + margin + 1
    if limit is not None:
        lo = np.maximum(lo, 0)
        hi = np.minimum(hi, np.asarray(limit))
    return lo, hi


# ---------------------------------------------------------------------------------------------- scan level
def scan_level(volume, segment_options=None):
    """The grey field and threshold :func:`morpho.ct.segment` uses for a greyscale volume.

    Parameters
    ----------
    volume : (nx, ny, nz) array
    segment_options : dict, optional
        The :func:`morpho.ct.segment` options of the scan (``threshold``, ``denoise_sigma``, ``invert``, ``mask``).

    Returns
    -------
    raw : (nx, ny, nz) float
        The grey values as ``segment`` prepares them (inverted with ``invert=True``: grains bright; outside the
        field of view: the pore level).
    denoised : (nx, ny, nz) float
    level : float
        The threshold of the denoised grey values.
    inside : (nx, ny, nz) bool or None
        The field of view (None: all of the volume).
    """

    so = dict(segment_options or {})
    raw, den, level, fov = grey_level(volume, so.get("threshold"), so.get("denoise_sigma", 1.0),
                                      so.get("invert", False), so.get("mask", "auto"))
    return raw, den, float(level), None if fov is None else ~fov


# ---------------------------------------------------------------------------------------------- imaging model
def class_levels(raw, level):
    """Grey levels (pore, grain) of a whole scan: the histogram modes of the voxels below and above ``level``."""

    return tuple(class_mode(v) if v.size >= 16 else None for v in (raw[raw <= level], raw[raw > level]))


def estimate_imaging(raw, result, origin, voxel_size, own_mask=None, other_mask=None, levels=(None, None), shell=6,
                     supersample=4, plateau=3, min_plateau=50):
    """Blur, noise and grey levels of a scan around one fitted grain.

    The grey levels are the medians of the scan in the grain's interior (its mask eroded by ``plateau`` voxels)
    and in the pore shell around it (beyond ``plateau + 1`` voxels of the mask, within ``shell``), or the
    scan-wide ``levels`` where a plateau has fewer than ``min_plateau`` voxels (small grains; the grain level then
    is the least-squares one of the shell if the scan-wide one disagrees with it by more than 15% of the
    contrast); the noise is the
    robust spread (1.4826 MAD) of both plateaus; the point-spread width ``psf_sigma`` minimises the squared
    misfit of ``pore + (grain - pore) * G_sigma(occupancy)`` in the shell (occupancy of the fitted solid by
    :func:`render_occupancy`), on a grid of 0.1 voxel refined by a parabola.

    Parameters
    ----------
    raw : (a, b, c) float
        Grey values of a patch of the scan (grains bright), voxel ``(i, j, k)`` centred at
        ``origin + voxel_size * (i, j, k)``.
    result : FitResult
        The fitted grain (world coordinates of the scan).
    origin : (3,) float
    voxel_size : float
    own_mask : (a, b, c) bool, optional
        The grain's voxels (default: the rendered solid's voxels more than half inside).
    other_mask : (a, b, c) bool, optional
        Voxels of other grains; they and their 3-voxel neighbourhood are left out.
    levels : (pore, grain), optional
        Scan-wide grey levels (:func:`class_levels`), the fall-back of a missing plateau.
    shell, plateau, min_plateau : int
    supersample : int

    Returns
    -------
    dict
        ``psf_sigma`` (voxels), ``noise`` (grey units), ``pore``, ``grain`` (grey levels), ``n_voxels`` used and
        ``rms_misfit`` (RMS residual of the grey model in the shell).
    """
    from scipy import ndimage as ndi

    raw = np.asarray(raw, dtype=np.float64)
    occ = render_occupancy(result.shape, result.rotation, result.center, raw.shape, origin, voxel_size, supersample)
    core = np.asarray(own_mask, dtype=bool) if own_mask is not None else occ > 0.5
    region = ndi.binary_dilation(core, iterations=int(shell))
    if other_mask is not None and np.any(other_mask):
        region &= ~ndi.binary_dilation(other_mask, iterations=3)
    r = raw[region]
    if r.size < 50:
        raise ValueError(f"only {r.size} scan voxels around the grain are free of other grains; the imaging "
                         "model cannot be estimated")
    inner = ndi.binary_erosion(core, iterations=int(plateau)) & region
    outer = region & ~ndi.binary_dilation(core, iterations=int(plateau) + 1)
    flat = []
    lv = []
    for sel, fallback in ((outer, levels[0]), (inner, levels[1])):
        v = raw[sel]
        if v.size >= min_plateau:
            med = float(np.median(v))
            lv.append(med)
            flat.append(v - med)
        else:
            lv.append(None if fallback is None else float(fallback))
    pore, grain = lv
    grain_plateau = raw[inner].size >= min_plateau
    if pore is None:
        raise ValueError(f"the pore grey level cannot be estimated: fewer than {min_plateau} pore voxels around the "
                         "grain and no scan-wide level")
    blurred = [ndi.gaussian_filter(occ, float(s), mode="constant")[region] if s > 0 else occ[region]
               for s in SIGMA_GRID]
    if not grain_plateau:
        # no interior plateau (a small grain): the grain level that fits the shell best (least squares at each
        # sigma); it replaces a scan-wide level that disagrees with it by more than 15% of the contrast (the
        # scan-wide histogram mode of a scan of few small grains is itself a partial-volume value)
        best_ls = None
        for b in blurred:
            den = float(np.dot(b, b))
            if den <= 0:
                continue
            g_ls = pore + float(np.dot(r - pore, b)) / den
            e = float(np.sum((r - pore - (g_ls - pore) * b) ** 2))
            if best_ls is None or e < best_ls[0]:
                best_ls = (e, g_ls)
        if best_ls is not None and (grain is None or abs(grain - best_ls[1]) > 0.15 * abs(best_ls[1] - pore)):
            grain = best_ls[1]
    if grain is None or not grain > pore:
        raise ValueError("the grey model of the grain has no contrast (grain not brighter than pore)")
    sse = [float(np.sum((r - pore - (grain - pore) * b) ** 2)) for b in blurred]
    k = int(np.argmin(sse))
    sigma = float(SIGMA_GRID[k])
    if 0 < k < len(SIGMA_GRID) - 1:  # parabolic refinement of the minimum
        y0, y1, y2 = sse[k - 1], sse[k], sse[k + 1]
        den = y0 - 2 * y1 + y2
        if den > 0:
            sigma = float(SIGMA_GRID[k] + 0.5 * (y0 - y2) / den * (SIGMA_GRID[1] - SIGMA_GRID[0]))
    b = ndi.gaussian_filter(occ, sigma, mode="constant") if sigma > 0 else occ
    res = r - pore - (grain - pore) * b[region]
    rr = np.concatenate(flat) if flat and sum(len(f) for f in flat) >= min_plateau else res
    noise = float(1.4826 * np.median(np.abs(rr - np.median(rr))))
    return {"psf_sigma": sigma, "noise": noise, "pore": pore, "grain": grain, "n_voxels": int(r.size),
            "rms_misfit": float(np.sqrt(np.mean(res ** 2)))}


# ---------------------------------------------------------------------------------------------- bootstrap
def _relabel(res, rotation):
    """14 parameters of a refit in the labelling of ``rotation``: shape (8, :func:`morpho.fit.align_shape_parameters`),
    centre (3), rotation vector (3) of the relabelled frame relative to ``rotation``; and the angle (radians)."""
    from scipy.spatial.transform import Rotation

    p, _, ang = align_shape_parameters(res, rotation)
    # the same relabelling as align_shape_parameters: the signed z-preserving permutation closest to ``rotation``
    rr = min((res.rotation @ m.T for m in z_preserving_permutations()),
             key=lambda r: -np.trace(rotation.T @ r))
    phi = Rotation.from_matrix(rotation.T @ rr).as_rotvec()
    return np.r_[p, res.center, phi], ang


def _params_shape(x):
    """PolySuperellipsoid of an 8-vector, kept inside the fit's bounds."""
    r = np.maximum(np.asarray(x[:6], dtype=np.float64), 1e-3 * float(np.max(x[:6])))
    return PolySuperellipsoid(r, float(np.clip(x[6], EPS_BOUNDS[0], EPS_BOUNDS[1])),
                              float(np.clip(x[7], EPS_BOUNDS[0], EPS_BOUNDS[1])))


def reimage_draw(shape, rotation, center, origin, voxel_size, level, imaging, rng, preset="balanced",
                 robust=False, segment_options=None, fit_options=None, supersample=4):
    """Render one synthetic scan of a posed solid, segment it as the scan was and refit it.

    Parameters
    ----------
    shape : PolySuperellipsoid
    rotation : (3, 3) float
    center : (3,) float
        Pose of the solid in the scan's world coordinates.
    origin : (3,) float
        World position of the centre of the scan's voxel ``(0, 0, 0)`` (the draw uses the scan's voxel grid).
    voxel_size : float
    level : float
        The scan's grey threshold.
    imaging : dict
        :func:`estimate_imaging` output (blur, noise, grey levels).
    rng : numpy.random.Generator
        Noise source.
    preset, robust, segment_options, fit_options
        Those of the scan's fit (``segment_options`` without the threshold).
    supersample : int

    Returns
    -------
    params : (14,) float or None
        The refit in the labelling of ``rotation``: 8 shape parameters, the centre, the rotation vector of the
        refitted frame about the axes of ``rotation``; None when the grain was lost or its frame differs.
    status : str
        ``"ok"``, ``"lost"`` or ``"frame"``.
    """
    from scipy import ndimage as ndi

    vs = float(voxel_size)
    rot = np.asarray(rotation, dtype=np.float64)
    c = np.asarray(center, dtype=np.float64)
    origin = np.asarray(origin, dtype=np.float64)
    lo, hi = _patch_box(shape, rot, c, origin, vs, MARGIN)
    o = origin + vs * lo
    occ = render_occupancy(shape, rot, c, hi - lo, o, vs, supersample)
    g = imaging["pore"] + (imaging["grain"] - imaging["pore"]) * occ
    if imaging["psf_sigma"] > 0:
        g = ndi.gaussian_filter(g, imaging["psf_sigma"], mode="nearest")
    g = g + rng.normal(0.0, imaging["noise"], g.shape)
    try:
        grains = segment(g, voxel_size=vs, threshold=float(level), labelled=False, **(segment_options or {}))
    except ValueError:
        return None, "lost"
    if not grains:
        return None, "lost"
    gr = min(grains, key=lambda q: float(np.linalg.norm(q.centroid + o - c)))
    if abs(gr.voxel_volume / shape.volume - 1.0) > MAX_VOLUME_DEVIATION:
        return None, "lost"
    try:
        ref = fit_points(gr.points + o, preset, robust=robust, **(fit_options or {}))
    except ValueError:
        return None, "lost"
    p, ang = _relabel(ref, rot)
    if ang > MAX_FRAME_ANGLE:
        return None, "frame"
    return p, "ok"


def reimage_bootstrap(result, origin, voxel_size, level, imaging, k=DEFAULT_K, seed=0, preset="balanced",
                      robust=False, segment_options=None, fit_options=None, supersample=4):
    """Re-imaging estimate of one fitted CT grain: bias-corrected parameters and their covariance.

    ``k`` draws in three rounds (``k/4``, ``k/4``, ``k/2``), each rendered around the current estimate. Every draw
    renders the solid at perturbed parameters (antithetic pairs of Gaussian perturbations of the half-axes,
    0.3 voxel, and exponents, 0.04, and a uniform sub-voxel shift of the centre) and refits it
    (:func:`reimage_draw`). After each round, a linear regression of all refits so far on their rendered
    parameters gives the pipeline's mean response ``m(theta) = c + M (theta - theta_bar)`` and the residual
    covariance ``S`` of a refit, and the estimate moves to the ``theta`` whose mean refit is the scan's fit,
    ``theta = theta_bar + M^-1 (theta_fit - c)`` (a Newton step of the indirect-inference equation
    ``m(theta) = theta_fit``); its covariance is ``M^-1 S M^-T (1 + 1 / n)`` (the scan's fit scatters like a refit,
    ``S``; the mean response adds ``S / n``; ``n`` usable draws). Where ``M`` is not determined (fewer than 24
    usable draws, or an eigenvalue of modulus outside [0.2, 5]) the round takes a plain bootstrap step instead,
    ``theta + (theta_fit - mean refit)``, with the spread of that round's refits (minus their perturbations).

    Returns
    -------
    dict
        ``theta`` (11,) corrected shape and centre, ``covariance`` (14, 14), ``bias`` (11,) = fit - theta,
        ``n_ok``, ``n_frame_miss``, ``n_lost``, ``estimator`` ("regression" or "bootstrap"), ``response`` (11, 11)
        M or None.
    """
    rng = np.random.default_rng(seed)
    vs = float(voxel_size)
    so = {kk: v for kk, v in dict(segment_options or {}).items()
          if kk not in ("threshold", "invert", "labelled", "return_labels", "voxel_size", "mask")}
    so["mask"] = None  # a rendered patch has no field-of-view border
    so["min_voxels"] = min(int(so.get("min_voxels", 200)), 8)  # a draw holds one grain: keep it whatever its size
    fo = {kk: v for kk, v in dict(fit_options or {}).items() if kk not in ("reference", "source", "grain_id")}
    rot = np.asarray(result.rotation, dtype=np.float64)
    fit11 = np.r_[result.shape.radii, result.shape.eps1, result.shape.eps2, result.center]
    r_scale = PERTURB_RADIUS * vs
    counts = {"ok": 0, "lost": 0, "frame": 0}
    X, Y = [], []

    def one_round(theta, n_draws):
        xs, ys = [], []
        for j in range(n_draws):
            if j % 2 == 0:  # antithetic pairs: the perturbations average out to first order
                d = np.r_[rng.normal(0.0, r_scale, 6), rng.normal(0.0, PERTURB_EPS, 2),
                          rng.uniform(-0.5, 0.5, 3) * vs]
            x = theta + (d if j % 2 == 0 else -d)
            x[:6] = np.maximum(x[:6], 0.3 * theta[:6])
            x[6:8] = np.clip(x[6:8], EPS_BOUNDS[0], EPS_BOUNDS[1])
            p, status = reimage_draw(_params_shape(x), rot, x[8:11], origin, vs, level, imaging, rng, preset,
                                     robust, so, fo, supersample)
            counts[status] += 1
            if p is not None:
                xs.append(x)
                ys.append(p)
        return xs, ys

    def regression(Xa, Ya):
        """Linear response of the refits: ``(xbar, c, M (14, 11), S (14, 14))`` or None if not determined."""
        n = len(Ya)
        if n < 2 * 12:
            return None
        xbar = Xa.mean(axis=0)
        D = np.c_[np.ones(n), Xa - xbar]
        coef, *_ = np.linalg.lstsq(D, Ya, rcond=None)
        M = coef[1:].T
        resid = Ya - D @ coef
        ev = np.linalg.eigvals(M[:11])
        logger.debug("re-imaging response eigenvalues %s", np.round(np.sort_complex(ev), 3))
        if not (np.all(np.isfinite(ev)) and np.all(np.abs(ev) > 0.2) and np.all(np.abs(ev) < 5.0)):
            return None
        return xbar, coef[0], M, resid.T @ resid / (n - D.shape[1])

    theta = fit11.copy()
    estimator = "bootstrap"
    reg = None
    cov_boot = None
    sizes = [max(2, int(round(f * int(k)))) for f in ROUNDS[:-1]]
    sizes.append(max(2, int(k) - sum(sizes)))
    for r, n_r in enumerate(sizes):
        xs, ys = one_round(theta, n_r)
        X += xs
        Y += ys
        if len(Y) < 4:
            continue
        Xa, Ya = np.array(X), np.array(Y)
        reg = regression(Xa, Ya)
        if reg is not None:
            xbar, c, M, S = reg
            theta = xbar + np.linalg.solve(M[:11], fit11 - c[:11])
            estimator = "regression"
        else:
            # plain bootstrap step around the current centre of the draws (antithetic: perturbations cancel)
            xa, ya = np.array(xs).reshape(-1, 11), np.array(ys).reshape(-1, 14)
            if len(xa) >= 2:
                theta = theta + (fit11 - ya[:, :11].mean(axis=0))
                cov_boot = np.cov(np.c_[ya[:, :11] - xa, ya[:, 11:]], rowvar=False, ddof=1) * (1.0 + 1.0 / len(xa))
            estimator = "bootstrap"
        theta[:6] = np.maximum(theta[:6], 0.3 * fit11[:6])
        theta[6:8] = np.clip(theta[6:8], EPS_BOUNDS[0], EPS_BOUNDS[1])
    out = {"n_ok": len(Y), "n_frame_miss": counts["frame"], "n_lost": counts["lost"]}
    if len(Y) < max(4, int(k) // 2) or (reg is None and cov_boot is None):
        out.update(theta=fit11, covariance=None, bias=np.zeros(11), estimator="failed", response=None)
        return out
    if reg is not None:
        xbar, c, M, S = reg
        T = np.eye(14)
        T[:11, :11] = np.linalg.inv(M[:11])
        cov = T @ S @ T.T * (1.0 + 1.0 / len(Y))
        out.update(theta=theta, covariance=0.5 * (cov + cov.T), bias=fit11 - theta, estimator=estimator,
                   response=M[:11])
    else:
        out.update(theta=theta, covariance=cov_boot, bias=fit11 - theta, estimator=estimator, response=None)
    return out


def _undetermined():
    """Covariance (14, 14) and shape_std (8,) of parameters the re-imaging could not determine (see FitResult)."""
    cov = np.full((14, 14), np.nan)
    np.fill_diagonal(cov, np.inf)
    return cov, np.full(8, np.inf)


def _corrected_result(result, boot, k, imaging, level, cpu, wall):
    """The bias-corrected FitResult with the re-imaging covariance, or the input result marked failed."""

    info = {"method": "reimage", "k": int(k), "k_used": int(boot["n_ok"]), "n_frame_miss": int(boot["n_frame_miss"]),
            "n_lost": int(boot["n_lost"]), "estimator": boot["estimator"], "psf_sigma_vox": imaging["psf_sigma"],
            "noise": imaging["noise"], "grey_pore": imaging["pore"], "grey_grain": imaging["grain"],
            "grey_rms_misfit": imaging["rms_misfit"], "threshold": float(level), "cpu_s": float(cpu),
            "wall_s": float(wall)}
    if boot["covariance"] is None:
        info.update(status="failed", bias_corrected=False,
                    note="too few usable re-imaged refits (most refits chose another axis as z, or lost the "
                         "grain): the fit is kept uncorrected and its error bars are not determined (infinite "
                         "shape_std; the asymptotic ones, far too small for CT, in asymptotic_shape_std)",
                    asymptotic_shape_std=None if result.shape_std is None else [float(v) for v in result.shape_std])
        extra = dict(result.extra)
        extra["reimage"] = info
        cov, std = _undetermined()
        return dataclasses.replace(result, extra=extra, covariance=cov, shape_std=std)
    theta, cov = boot["theta"], boot["covariance"]
    shape = _params_shape(theta[:8])
    center = np.asarray(theta[8:11], dtype=np.float64)
    _, rp = shape.principal_frame()
    rot = np.asarray(result.rotation)
    prot = rot @ rp
    info.update(status="ok", bias_corrected=True,
                note="shape and centre are bias-corrected: the parameters whose mean re-imaged refit equals the "
                     "fit (fitted_* keep the uncorrected fit, bias = fitted - corrected); covariance and shape_std "
                     "are the spread of the re-imaged refits mapped to the corrected parameters",
                bias=[float(v) for v in boot["bias"]], fitted_shape=result.shape.to_dict(),
                fitted_center=[float(v) for v in result.center],
                asymptotic_shape_std=None if result.shape_std is None else [float(v) for v in result.shape_std])
    extra = dict(result.extra)
    extra["reimage"] = info
    return dataclasses.replace(result, shape=shape, center=center, centroid=center + rot @ shape.centroid,
                               principal_rotation=prot, principal_quaternion=matrix_to_quaternion(prot),
                               covariance=cov, shape_std=np.sqrt(np.diagonal(cov)[:8]), extra=extra)


def _reimage_one(payload):
    """Worker: re-image one grain; returns ``(grain_id, result dict or None, error or None)``."""
    (gid, res_dict, raw, origin_patch, own, other, origin_scan, vs, level, levels, k, seed, preset, robust, so, fo,
     reference) = payload

    t0, c0 = time.perf_counter(), time.process_time()
    try:
        res = FitResult.from_dict(res_dict)
        imaging = estimate_imaging(raw, res, origin_patch, vs, own_mask=own, other_mask=other, levels=levels)
        boot = reimage_bootstrap(res, origin_scan, vs, level, imaging, k=k, seed=seed, preset=preset,
                                 robust=robust, segment_options=so, fit_options=fo)
        out = _corrected_result(res, boot, k, imaging, level, time.process_time() - c0, time.perf_counter() - t0)
        if reference is not None and out.extra["reimage"]["status"] == "ok":
            out.volume_error, out.iou = compare_to_reference(out, reference)
        return gid, out.to_dict(), None
    except (ValueError, RuntimeError) as exc:
        return gid, None, f"{type(exc).__name__}: {exc}"



def _grain_patch(grain, raw, level, denoised):
    """Scan patch around a Grain: raw grey values, its origin, own mask and other-grain mask (same patch)."""
    from scipy import ndimage as ndi

    vs = grain.voxel_size
    pad = MARGIN
    lo = np.maximum(grain.bbox[0] - pad, 0)
    hi = np.minimum(grain.bbox[1] + pad, raw.shape)
    sl = tuple(slice(a, b) for a, b in zip(lo, hi))
    patch = raw[sl]
    own = np.zeros(patch.shape, dtype=bool)
    # the grain's mask: its array index (0, 0, 0) is at grain.origin
    off = np.round((grain.origin / vs) - lo).astype(np.int64)
    m = grain.mask
    src = tuple(slice(max(0, -off[d]), min(m.shape[d], patch.shape[d] - off[d])) for d in range(3))
    dst = tuple(slice(max(0, off[d]), max(0, off[d]) + (src[d].stop - src[d].start)) for d in range(3))
    own[dst] = m[src]
    other = (denoised[sl] > level) & ~ndi.binary_dilation(own, iterations=2)
    return patch, lo * vs, own, other


def apply_reimage(doc, grains_by_id, volume, segment_options=None, preset="balanced", robust=False,
                  fit_options=None, k=DEFAULT_K, seed=0, workers=1, voxel_size=1.0):
    """Replace the uncertainty of every fitted grain of a batch document by its re-imaging estimate (in place).

    Parameters
    ----------
    doc : dict
        Batch document of :func:`morpho.batch.fit_batch` (its ``"grains"`` are replaced).
    grains_by_id : dict
        ``str(grain_id) -> morpho.ct.Grain`` of the grains of ``volume``.
    volume : (nx, ny, nz) array
        The scan (greyscale).
    segment_options, preset, robust, fit_options
        Those of the scan's fit.
    k : int
    seed : int
    workers : int
        Processes (1 = in this process).
    voxel_size : float

    Returns
    -------
    dict
        Summary: ``k``, ``n_grains``, ``n_ok``, ``n_failed``, ``cpu_s_total``, ``cpu_s_per_grain_median``.
    """

    so = dict(segment_options or {})
    vol = np.asarray(volume)
    labelled = so.get("labelled")
    if labelled is None and so.get("threshold") is None:
        labelled = is_label_image(vol)  # segment's own recognition of a label image
    if labelled:
        raise ValueError("uncertainty='reimage' needs a greyscale scan (its blur and noise are estimated from the "
                         "grey values); the volume is a label image")
    raw, denoised, level, inside = scan_level(vol, so)
    levels = class_levels(raw if inside is None else raw[inside], level)
    fo = dict(fit_options or {})
    payloads = []
    for i, g in enumerate(doc["grains"]):
        grain = grains_by_id.get(str(g["grain_id"]))
        if grain is None:
            continue
        patch, o_patch, own, other = _grain_patch(grain, raw, level, denoised)
        gseed = int(np.random.SeedSequence([int(seed), i]).generate_state(1)[0])
        payloads.append((str(g["grain_id"]), g, patch, o_patch, own, other, np.zeros(3), float(voxel_size), level,
                         levels, int(k), gseed, preset, robust, so, fo, grain))
    t0 = time.perf_counter()
    if workers and int(workers) > 1 and len(payloads) > 1:
        with ProcessPoolExecutor(int(workers)) as ex:
            outs = list(ex.map(_reimage_one, payloads))
    else:
        outs = [_reimage_one(p) for p in payloads]
    by_id = {gid: (d, err) for gid, d, err in outs}
    for i, g in enumerate(doc["grains"]):
        if str(g["grain_id"]) not in by_id:
            continue  # not a grain of this volume
        d, err = by_id[str(g["grain_id"])]
        if d is None:
            logger.warning("grain %s: re-imaging failed (%s); its error bars are not determined", g["grain_id"], err)
            g.setdefault("extra", {})["reimage"] = {
                "method": "reimage", "status": "failed", "error": err, "bias_corrected": False, "cpu_s": None,
                "asymptotic_shape_std": g.get("shape_std"),
                "note": "the fit is kept uncorrected and its error bars are not determined (infinite shape_std)"}
            cov, std = _undetermined()
            g["covariance"] = [[None] * len(cov)] * len(cov)
            g["shape_std"] = [None] * len(std)
            continue
        info = d["extra"]["reimage"]
        if info["status"] != "ok":
            logger.warning("grain %s: only %d of %d re-imaged refits usable; its error bars are not determined",
                           g["grain_id"], info["k_used"], k)
        doc["grains"][i] = d
    summary = reimage_summary(doc, k, time.perf_counter() - t0)
    logger.info("reimage: %d grains, K=%d, %.2f s CPU per grain (median), %d failed", summary["n_grains"], k,
                summary["cpu_s_per_grain_median"] or 0.0, summary["n_failed"])
    return summary


def reimage_summary(doc, k, wall):
    """Counts and cost of the re-imaging of a batch document's grains (from their ``extra["reimage"]``)."""
    infos = [g.get("extra", {}).get("reimage") for g in doc["grains"]]
    infos = [i for i in infos if i]
    cpus = [i["cpu_s"] for i in infos if i.get("cpu_s") is not None]
    return {"method": "reimage", "k": int(k), "n_grains": len(infos),
            "n_ok": sum(i.get("status") == "ok" for i in infos),
            "n_failed": sum(i.get("status") != "ok" for i in infos),
            "cpu_s_total": float(np.sum(cpus)) if cpus else 0.0,
            "cpu_s_per_grain_median": float(np.median(cpus)) if cpus else None, "wall_s": float(wall),
            "bias_corrected": True,
            "note": "shape/center bias-corrected and covariance/shape_std from K re-imaged refits per grain "
                    "(extra.reimage of each grain; status 'failed': error bars not determined, infinite shape_std)"}


def store_reimage(doc, summary, output=None):
    """Record the re-imaging summary in a batch document, refresh its statistics and rewrite ``output``."""

    keep = {kk: v for kk, v in doc["summary"].items() if kk not in summarize([], [])}
    keep["uncertainty"] = summary
    if output is not None:
        new = write_results(output, doc["grains"], doc["failures"], keep)
        doc["summary"] = new["summary"]
    else:
        doc["summary"] = {**summarize(doc["grains"], doc["failures"]), **keep}
    return doc
