"""Grid method (``method="optimized-grid"``, the previous default).

The objective of the optimiser below, evaluated by compiled kernels (:mod:`morpho._clump_cy`, NumPy references in
:mod:`morpho.clump.reference` used as a fallback and in the tests) on the nodes of regular grids instead of Sobol sets:

* Grids: about ``2**12`` then ``2**14`` nodes (``2**15`` with free radii) in the slightly padded bounding box, with
  the exact PSE indicator at the nodes. The nodes near a sphere are the sub-block of the grid in its bounding box, so
  no KD-tree, pair lists or trust boxes are needed: one L-BFGS run per grid (40 then 20 iterations for inscribed
  spheres, 30 then 40 for free radii), smoothing ``h`` = 0.5 then 0.25 grid spacings, soft-union pairs cut at
  ``z > -4`` and nodes with some ``z > 4`` saturated (``u = 1``, no gradient through them).
* Inscribed spheres: radius = soft depth in a coarse inner polytope (resolution 8) while optimising, with per-sphere
  lists of the nearby planes rebuilt only when a centre has moved by ``h / 2``; the final radius is the exact depth
  in the fine polytope (``resolution``, default 24), which is at least the soft one: every sphere stays inscribed.
* Warm start: lazy greedy maximum coverage (:func:`morpho._clump_cy.greedy_cover`) of the coarse grid's inside
  nodes by 600 candidate spheres centred on a seeded subset of them.
* Spheres that cover no grain node alone after a stage are moved to the deepest uncovered nodes and the stage is
  re-run briefly (kept if better); the ones still redundant at the end are dropped (logged).
* The optimiser is a lean projected L-BFGS (:func:`morpho.clump.gridtools.lbfgs_box`): scipy's L-BFGS-B wrapper
  cost as much per evaluation as the compiled objective.

At the same IoU metric and points it was 10-40 times faster than ``"optimized-sobol"`` at about the same IoU. The
planes of the inner polytope are built directly from the surface grid of :meth:`PolySuperellipsoid.mesh` (same
triangles, without trimesh).
"""
import logging

import numpy as np

from . import _common
from .gridtools import (GRID_CANDIDATES, GRID_ZCUT, GRID_ZDEEP, grain_grid, grid_top_up, lbfgs_box, redundant_spheres,
                        scaled_frame, warm_start)
from .kernels import grid_kernels
from .registry import ClumpMethod, register_method

logger = logging.getLogger(__name__)

__all__ = ["GRID_DEFAULTS", "grid_clump", "build"]

#: Grid method defaults per radius mode (inscribed / free): nodes of the coarse and the fine grid (in the padded
#: box), smoothing widths in units of each grid's spacing and L-BFGS-B iterations per stage. Free radii need the
#: finer last grid to grow the small corner spheres (measured in ``benchmarks/clump.md``).
GRID_DEFAULTS = {
    "inscribed": {"n_points": (2 ** 12, 2 ** 14), "smoothing": (0.5, 0.25), "maxiter": (40, 20)},
    "free": {"n_points": (2 ** 12, 2 ** 15), "smoothing": (0.5, 0.25), "maxiter": (30, 40)},
}
#: Grid method: soft-depth width (units of h), plane window (units of tau), centre move (units of h) after which a
#: sphere's plane list is rebuilt, coarse polytope resolution of the soft depth, L-BFGS tolerance, optimiser and the
#: iterations of the re-run after moving redundant spheres (per stage, the last entry for the later ones).
_GRID_TAU = 0.25
_GRID_PLANE_CUT = 8.0
_GRID_MOVE = 0.5
_GRID_OPT_RESOLUTION = 8
_GRID_FTOL = 1e-7
_GRID_OPTIMIZER = "lbfgs"
_GRID_REDO_ITERS = (20, 15)


def grid_clump(shape, n_spheres, free, stages, maxiter, resolution, n_candidates, rng):
    """The grid method (``method="optimized"``): centres (k, 3) and radii (k,) in the shape frame."""
    from scipy.optimize import minimize

    plane_depth, SoftDepth, GridObjective, greedy_cover = grid_kernels()
    mid, L, N, o, Nq, oq, blo, bhi = scaled_frame(shape, resolution, _GRID_OPT_RESOLUTION, free)
    grids = []
    for n, s in stages:
        t, origin, sp, X = grain_grid(shape, blo, bhi, n, L, mid)
        grids.append((GridObjective(t, origin, sp), float(s) * sp, t, X))
    # greedy warm start on the coarse grid: candidates = inside nodes (a seeded subset), cover = all inside nodes
    F0, h0, t0, X0 = grids[0]
    inside = X0[t0.reshape(-1) > 0]
    c, r = warm_start(inside, n_spheres, N, o, Nq, oq, n_candidates, rng, plane_depth,
                       lambda cand, rc, n: greedy_cover(cand, rc, np.ascontiguousarray(inside), n, 0, 0), free)
    if n_spheres == 1 and not free:
        return c * L + mid, plane_depth(N, o, c) * L
    k = len(r)
    depth = None if free else SoftDepth(Nq, oq, k)
    D, dD = np.empty(k), np.empty((k, 3))
    gc, gr = np.empty((k, 3)), np.empty(k)
    rmin = 1e-3
    nfev = [0]

    def run(c, r, F, h, iters):
        if free:
            p0 = np.concatenate([c.ravel(), r])
            bounds = list(zip(np.concatenate([np.tile(blo, k), np.full(k, rmin)]),
                              np.concatenate([np.tile(bhi, k), np.full(k, np.inf)])))

            def fun(p):
                v = F(np.ascontiguousarray(p[:3 * k].reshape(k, 3)), np.ascontiguousarray(p[3 * k:]), h, GRID_ZCUT,
                      gc, gr, GRID_ZDEEP)
                nfev[0] += 1
                return v, np.concatenate([gc.ravel(), gr])
        else:
            depth.reset(_GRID_TAU * h, _GRID_MOVE * h, _GRID_PLANE_CUT)
            p0 = c.ravel().copy()
            bounds = list(zip(np.tile(blo, k), np.tile(bhi, k)))

            def fun(p):
                cc = np.ascontiguousarray(p.reshape(k, 3))
                depth(cc, D, dD)
                v = F(cc, D, h, GRID_ZCUT, gc, gr, GRID_ZDEEP)
                nfev[0] += 1
                return v, (gc + gr[:, None] * dD).ravel()
        blo_, bhi_ = np.array([b[0] for b in bounds]), np.array([b[1] for b in bounds])
        if _GRID_OPTIMIZER == "scipy":
            res = minimize(fun, np.clip(p0, blo_, bhi_), jac=True, method="L-BFGS-B", bounds=bounds,
                           options={"maxiter": int(iters), "ftol": _GRID_FTOL, "gtol": 1e-9})
            x, fx, ne = res.x, float(res.fun), res.nfev
        else:
            x, fx, ne = lbfgs_box(fun, p0, blo_, bhi_, iters, h, _GRID_FTOL)
        c = x[:3 * k].reshape(k, 3).copy()
        if free:
            r = x[3 * k:].copy()
        else:
            depth(np.ascontiguousarray(c), D, dD)
            r = D.copy()
        logger.debug("grid clump stage h=%.4g: %d evaluations, objective %.5f", h, ne, fx)
        return c, r, fx

    if not free:
        depth.reset(_GRID_TAU * h0, _GRID_MOVE * h0, _GRID_PLANE_CUT)
        depth(np.ascontiguousarray(c), D, dD)
        r = D.copy()
    def redundant(c, r, F, t):
        return redundant_spheres(c, r, F, t, N, o, plane_depth, free)

    last = len(grids) - 1
    for j, ((F, h, t, X), iters) in enumerate(zip(grids, maxiter)):
        c, r, fval = run(c, r, F, h, iters)
        tin = t.reshape(-1) > 0
        bad, cnt = redundant(c, r, F, tin)
        redo = _GRID_REDO_ITERS[min(j, len(_GRID_REDO_ITERS) - 1)] if j < last else _GRID_REDO_ITERS[-1]
        if len(bad) and redo > 0:
            # move the spheres that add nothing to the deepest uncovered grain nodes and re-run the stage briefly;
            # keep that if it has fewer such spheres or a lower objective
            keep = np.setdiff1d(np.arange(k), bad)
            c2, r2 = grid_top_up(c[keep], r[keep], k, X[tin & (cnt == 0)], X[tin], Nq, oq, plane_depth, free)
            if not free:
                depth.reset(_GRID_TAU * h, _GRID_MOVE * h, _GRID_PLANE_CUT)
                depth(np.ascontiguousarray(c2), D, dD)
                r2 = D.copy()
            c2, r2, f2 = run(c2, r2, F, h, redo)
            bad2, _ = redundant(c2, r2, F, tin)
            if len(bad2) < len(bad) or f2 < fval:
                c, r, fval, bad = c2, r2, f2, bad2
        if len(bad) and j == last:
            logger.info("sphere_clump: %d of %d spheres add nothing after optimisation and are dropped", len(bad), k)
            keep = np.setdiff1d(np.arange(k), bad)
            c, r = c[keep], r[keep]
    logger.debug("grid clump: %d spheres, %d objective evaluations", len(c), nfev[0])
    if not free:
        r = plane_depth(N, o, np.ascontiguousarray(c))  # exact depth in the fine polytope: inscribed
    return c * L + mid, r * L


def build(shape, n_spheres, *, free, seed, n_candidates, n_cover, resolution, min_gain, n_points, smoothing, maxiter):
    """The ``"optimized-grid"`` entry of the method registry (:mod:`morpho.clump.registry`)."""
    gdef = GRID_DEFAULTS["free" if free else "inscribed"]
    stages = _common.stages(n_points, smoothing, gdef)
    if maxiter is None:
        maxiter = gdef["maxiter"]
    iters = _common.stage_iterations(maxiter, stages)
    n_candidates, n_cover = _common.point_counts(n_candidates, n_cover, (GRID_CANDIDATES, 0), grid=True)
    rng_greedy, _ = _common.seeded_streams(seed)
    with _common.single_thread_blas():
        return grid_clump(shape, int(n_spheres), free, stages, iters, resolution, n_candidates, rng_greedy)


register_method(ClumpMethod("optimized-grid", build, "greedy set refined on a coarse then a fine regular grid "
                            "(compiled objective, L-BFGS loop in Python; the previous default)"))
