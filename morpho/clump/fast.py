"""Fast method (``method="optimized"``, the default).

The objective of the grid method below on one fine grid (``2**14`` nodes, ``2**15`` with free radii, smoothing
``h`` = 0.25 spacings), with the time per grain cut 3-5 fold (``benchmarks/clump.md``, side by side with the grid
method in one run) at the same IoU:

* the whole L-BFGS loop is compiled (:func:`morpho._clump_cy.lbfgs_box` on :class:`morpho._clump_cy.ClumpProblem`,
  which composes the soft depth and the objective): no Python per evaluation (that overhead was about a sixth of the
  grid method's time at 10 spheres);
* the objective kernel :class:`morpho._clump_cy.FastGrid` flags every sphere's saturated nodes first and skips them
  for all spheres, walks only the z range of each sphere in each grid column and uses an inlined ``exp``;
* the exact PSE indicator on the grid is separable per octant (:func:`grid_indicator`, the same values as
  :meth:`PolySuperellipsoid.contains`, 5-10 times cheaper);
* the greedy warm start covers the inside nodes of a coarse grid of its own (``2**12`` nodes) with per-candidate
  bounding blocks (:func:`morpho._clump_cy.greedy_cover_grid`) instead of all candidate-node distances;
* one optimisation stage: the coarse stage of the grid method did not raise the IoU once the warm start has its own
  grid; 60 L-BFGS iterations (+ 20 after moving redundant spheres) up to 24 spheres, 40 + 15 (free radii 32 + 8)
  above, where an evaluation costs more and the IoU hardly moves with more iterations (:data:`FAST_DEFAULTS`).

Every compiled kernel has a NumPy reference (:mod:`morpho.clump.reference`) used as a fallback without the
build and in the tests. As in the grid method, inscribed spheres get the exact depth in the fine polytope at the end
(every sphere stays inside the grain) and results are deterministic for a seed.
"""
import logging

import numpy as np

from . import _common
from .gridtools import (GRID_CANDIDATES, GRID_ZCUT, GRID_ZDEEP, grid_nodes, grid_top_up, redundant_spheres,
                        scaled_frame, warm_start)
from .kernels import fast_kernels
from .registry import ClumpMethod, register_method

logger = logging.getLogger(__name__)

__all__ = ["FAST_DEFAULTS", "fast_clump", "grid_indicator", "fast_grid", "build"]

#: Fast method defaults per radius mode: grid nodes and smoothing width (grid spacings) of each stage (one fine grid:
#: the coarse stage of the grid method did not raise the IoU once the warm start has its own grid), L-BFGS
#: iterations per stage and those of the re-run after moving redundant spheres (at most the stage's); ``*_few`` apply
#: to clumps of at most :data:`_FAST_FEW` spheres (their evaluations are cheaper and their IoU still rises with more
#: iterations; at 50 spheres it hardly does). Free radii need the finer grid to grow the small corner spheres.
FAST_DEFAULTS = {
    "inscribed": {"n_points": (2 ** 14,), "smoothing": (0.25,), "maxiter": 40, "redo": 15, "maxiter_few": 60,
                  "redo_few": 20},
    "free": {"n_points": (2 ** 15,), "smoothing": (0.25,), "maxiter": 32, "redo": 8, "maxiter_few": 60,
             "redo_few": 20},
}
_FAST_FEW = 24
#: Fast method: relative objective change per iteration below which a stage stops (per stage, the last entry for the
#: later ones), soft-depth polytope resolution, soft-depth width (units of h), plane window (units of tau) and
#: list-rebuild move (units of h).
_FAST_FTOL = (1e-7,)
_FAST_OPT_RESOLUTION = 8
_FAST_TAU = 0.25
_FAST_PLANE_CUT = 8.0
_FAST_MOVE = 0.5
#: Fast method: L-BFGS memory (correction pairs).
_FAST_MEMORY = 8
#: Fast method: nodes of the grid of the greedy warm start (its inside nodes are the points to cover).
_FAST_WARM_POINTS = 2 ** 12


def grid_indicator(shape, axes):
    """Exact PSE indicator on the grid with node coordinates ``axes`` (three 1-d arrays, shape frame), (nx, ny, nz) uint8.

    The inside-outside function is separable per octant: ``log F = logaddexp((e1 / e2) log A(x, y), (2 / e2)
    log|z / rz|)`` with ``log A = logaddexp((2 / e1) log|x / rx|, (2 / e1) log|y / ry|)``, so the per-axis logs are
    computed once per grid line and combined by broadcasting: the same operations as
    :meth:`PolySuperellipsoid.contains` on every node (identical values), at a fraction of the cost.
    """
    rxp, rxm, ryp, rym, rzp, rzm = (float(v) for v in shape.radii)
    e1, e2 = float(shape.eps1), float(shape.eps2)
    x, y, z = (np.asarray(a, dtype=np.float64) for a in axes)
    with np.errstate(divide="ignore"):
        lx = np.log(np.abs(x / np.where(x >= 0.0, rxp, rxm)))
        ly = np.log(np.abs(y / np.where(y >= 0.0, ryp, rym)))
        lz = np.log(np.abs(z / np.where(z >= 0.0, rzp, rzm)))
    log_a = np.logaddexp(((2.0 / e1) * lx)[:, None], ((2.0 / e1) * ly)[None, :])
    log_f = np.logaddexp(((e1 / e2) * log_a)[:, :, None], ((2.0 / e2) * lz)[None, None, :])
    return (log_f <= 0.0).astype(np.uint8)


def fast_grid(shape, blo, bhi, n, L, mid):
    """Like :func:`morpho.clump.gridtools.grain_grid` (same nodes), with the separable indicator:
    ``(t, origin, spacing, X (n, 3))``."""
    origin, sp, axes, X = grid_nodes(blo, bhi, n)
    t = grid_indicator(shape, [axes[a] * L + mid[a] for a in range(3)])
    return t, origin, sp, X


def fast_clump(shape, n_spheres, free, stages, maxiter, redo, resolution, n_candidates, rng):
    """The fast method (``method="optimized"``): centres (k, 3) and radii (k,) in the shape frame."""
    plane_depth, SoftDepth, Grid, Problem, lbfgs, greedy_grid = fast_kernels()
    mid, L, N, o, Nq, oq, blo, bhi = scaled_frame(shape, resolution, _FAST_OPT_RESOLUTION, free)
    grids = []
    for n, s in stages:
        t, origin, sp, X = fast_grid(shape, blo, bhi, n, L, mid)
        grids.append((Grid(t, origin, sp), float(s) * sp, t, X))
    # greedy warm start on a coarse grid of its own (the optimisation grids may be finer)
    tw, ow, spw, Xw = fast_grid(shape, blo, bhi, _FAST_WARM_POINTS, L, mid)
    c, r = warm_start(Xw[tw.reshape(-1) > 0], n_spheres, N, o, Nq, oq, n_candidates, rng, plane_depth,
                       lambda cand, rc, n: greedy_grid(cand, rc, tw, ow, spw, n, 0, 0), free)
    if n_spheres == 1 and not free:
        return c * L + mid, plane_depth(N, o, c) * L
    k = len(r)
    depth = None if free else SoftDepth(Nq, oq, k)
    rmin = 1e-3
    if free:
        xlo = np.concatenate([np.tile(blo, k), np.full(k, rmin)])
        xhi = np.concatenate([np.tile(bhi, k), np.full(k, np.inf)])
    else:
        xlo, xhi = np.tile(blo, k), np.tile(bhi, k)

    def run(c, F, h, iters, ftol):
        if depth is not None:
            depth.reset(_FAST_TAU * h, _FAST_MOVE * h, _FAST_PLANE_CUT)
        P = Problem(F, depth, k, h, GRID_ZCUT, GRID_ZDEEP)
        x0 = np.concatenate([c[0].ravel(), c[1]]) if free else c.ravel()
        x, fx, ne = lbfgs(P, x0, xlo, xhi, int(iters), h, ftol, _FAST_MEMORY)
        cc = np.ascontiguousarray(x[:3 * k].reshape(k, 3))
        rr = P.radii(x)
        logger.debug("fast clump stage h=%.4g: %d evaluations, objective %.5f", h, ne, fx)
        return cc, rr, fx

    def state(c, r):
        return (c, r) if free else c

    def redundant(c, r, F, t):
        return redundant_spheres(c, r, F, t, N, o, plane_depth, free)

    last = len(grids) - 1
    for j, ((F, h, t, X), iters) in enumerate(zip(grids, maxiter)):
        ftol = _FAST_FTOL[min(j, len(_FAST_FTOL) - 1)]
        c, r, fval = run(state(c, r), F, h, iters, ftol)
        tin = t.reshape(-1) > 0
        nredo = redo[min(j, len(redo) - 1)]
        bad, cnt = redundant(c, r, F, tin)
        if len(bad) and nredo > 0:
            # move the spheres that add nothing to the deepest uncovered grain nodes and re-run the stage briefly;
            # keep that if it has fewer such spheres or a lower objective
            keep = np.setdiff1d(np.arange(k), bad)
            c2, r2 = grid_top_up(c[keep], r[keep], k, X[tin & (cnt == 0)], X[tin], Nq, oq, plane_depth, free)
            c2, r2, f2 = run(state(c2, r2), F, h, nredo, ftol)
            bad2, _ = redundant(c2, r2, F, tin)
            if len(bad2) < len(bad) or f2 < fval:
                c, r, fval, bad = c2, r2, f2, bad2
        if len(bad) and j == last:
            logger.info("sphere_clump: %d of %d spheres add nothing after optimisation and are dropped", len(bad), k)
            keep = np.setdiff1d(np.arange(k), bad)
            c, r = c[keep], r[keep]
    if not free:
        r = plane_depth(N, o, np.ascontiguousarray(c))  # exact depth in the fine polytope: inscribed
    return c * L + mid, r * L


def build(shape, n_spheres, *, free, seed, n_candidates, n_cover, resolution, min_gain, n_points, smoothing, maxiter):
    """The ``"optimized"`` entry of the method registry (:mod:`morpho.clump.registry`)."""
    gdef = FAST_DEFAULTS["free" if free else "inscribed"]
    stages = _common.stages(n_points, smoothing, gdef)
    few = n_spheres <= _FAST_FEW
    if maxiter is None:
        maxiter = gdef["maxiter_few" if few else "maxiter"]
    iters = _common.stage_iterations(maxiter, stages)
    n_candidates, n_cover = _common.point_counts(n_candidates, n_cover, (GRID_CANDIDATES, 0), grid=True)
    rng_greedy, _ = _common.seeded_streams(seed)
    redo = tuple(min(int(m), int(gdef["redo_few" if few else "redo"])) for m in iters)
    with _common.single_thread_blas():
        return fast_clump(shape, int(n_spheres), free, stages, iters, redo, resolution, n_candidates, rng_greedy)


register_method(ClumpMethod("optimized", build, "greedy set refined on one fine regular grid, objective and "
                            "L-BFGS loop compiled (the default)"))
