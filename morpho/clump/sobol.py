"""Joint optimisation of centres and radii on Sobol sets (``method="optimized-sobol"``, the optimiser before the
grid methods).

Starting from a greedy set (warm start: a smaller candidate and coverage set than ``method="greedy"``, 600 and
2048 points, run without early stop and topped up to exactly ``n_spheres`` spheres at the deepest uncovered
points), all centres and radii are optimised together to minimise the symmetric-difference volume
``|clump \u2206 PSE|`` between the union of the spheres and the exact PSE:

* The volume is estimated on scrambled-Sobol point sets ``x_j`` (seeded, independent of the Sobol sets used by
  :func:`clump_quality`) in the (slightly enlarged) bounding box, with the exact PSE indicator
  ``t_j = [shape.inside_outside(x_j, log=True) <= 0]``. The stages run coarse to fine, each on its own set
  (default ``n_points=(2**12, 2**14)``): the cheap coarse stage makes the long moves, the fine one polishes.
* The union indicator is smoothed: with ``z_ij = (r_i - |x_j - c_i|) / h`` and ``S_j = sum_i exp(z_ij)``,
  ``u_j = S_j / (1 + S_j)`` (a sigmoid of a soft-min of the sphere signed distances, width ``h``). The objective
  ``sum_j (t_j + u_j - 2 t_j u_j) / sum_j t_j`` (the smoothed symmetric difference over the grain volume) and its
  analytic gradient are evaluated on the sparse sphere-point pairs with ``z_ij > -6`` (a KD-tree), skipping the
  points whose soft union stays above ``exp(6)`` within the trust box (``u = 1`` to 0.25 %).
* scipy's L-BFGS-B minimises it in short runs inside a trust box (each run may move every coordinate by at most
  ``2 h``, which keeps the pair lists and the frozen points valid; the lists are rebuilt between runs), with
  ``h`` = 0.5 then 0.25 times the mean point spacing of the stage's set (continuation from smooth to sharp).
* ``allow_protrusion=False`` (default) keeps every sphere inscribed: the radius is not a free variable but the soft
  inscribed radius ``D(c) = -tau log sum_f exp(-(d_f - n_f . c)/tau) <= min_f (d_f - n_f . c)`` of the inner
  polytope (``tau = h / 4``), and the final radius is the exact polytope depth of the final centre, so the clump
  never leaves the grain (the DEM exports rely on that). ``allow_protrusion=True`` frees the radii: protruding
  spheres fill corners and edges, which gives a clearly higher IoU and a volume error near zero, but the
  protrusion is unbounded (:func:`clump_protrusion` measures it). A capped variant ``r = (D(c) + delta)
  sigmoid(a)`` was tried and dropped: with constrained radii the optimiser exploited the soft union (many
  overlapping spheres whose soft indicators add up) and the hard IoU got worse than the inscribed one.
* Spheres that end redundant (no point covered by them alone) are moved to the worst-covered region and the last
  stage is re-run; spheres still redundant after that are dropped (logged), so a clump has fewer spheres than asked
  only when the extra ones cannot improve it.

Cost of ``"optimized-sobol"``: the objective and its gradient cost about one pass over the active sphere-point
pairs, 0.4-5 s per grain at 10-50 spheres; the grid method replaces it as the default (see above).
"""
import itertools
import logging

import numpy as np

from . import _common
from .coverage import greedy_spheres
from .registry import ClumpMethod, register_method

logger = logging.getLogger(__name__)

__all__ = ["optimize", "build"]

#: Greedy candidate centres and coverage points of the optimiser's warm start.
GREEDY_SETS = (600, 2048)
#: Soft-min cut-off: sphere-point pairs with ``z = (r - |x - c|) / h < -_ZCUT`` are dropped (``exp(-6) = 0.25 %``).
_ZCUT = 6.0
#: Trust-box half width of one L-BFGS-B run, per coordinate, in units of the smoothing width ``h``.
_TRUST = 2.0
#: Relative improvement below which a stage stops, and the most trust-box runs of the coarse and the last stages.
_STAGE_TOL = 1e-4
_STAGE_RUNS = (12, 12)
#: Soft-depth planes kept per sphere: within ``_PLANE_CUT tau`` (+ the move) of the nearest one.
_PLANE_CUT = 12.0


class _SoftSymDiff:
    """Smoothed symmetric difference between a sphere union and the grain on fixed points, with its gradient.

    ``X`` (N, 3) are the points and ``t`` (N,) the exact grain indicator. :meth:`build` selects the sphere-point
    pairs that matter while the spheres stay within ``margin`` (in ``|x - c| - r``) of the current ones: pairs with
    ``z < -_ZCUT`` are dropped and points whose soft union ``S`` stays above ``exp(_ZCUT)`` for every such move
    (deep inside one sphere or inside several) are frozen at ``u = 1``.
    """

    def __init__(self, X, t):
        from scipy.spatial import cKDTree

        self.X = X
        self.t = t
        self.nin = float(t.sum())
        self.tree = cKDTree(X)

    def build(self, c, r, h, margin):
        from scipy import sparse

        k = len(c)
        lists = self.tree.query_ball_point(c, np.maximum(r, 0.0) + _ZCUT * h + margin)
        lengths = np.fromiter(map(len, lists), dtype=np.int64, count=k)
        I = np.repeat(np.arange(k), lengths)
        J = np.fromiter(itertools.chain.from_iterable(lists), dtype=np.int64, count=int(lengths.sum()))
        d = self.X[J] - c[I]
        # a point is frozen at u = 1 when its soft union stays above exp(_ZCUT) for every move in the trust box
        # (each z can drop by at most margin / h)
        zlow = (r[I] - np.sqrt(np.einsum("ij,ij->i", d, d)) - margin) / h
        smin = np.bincount(J, np.exp(np.minimum(zlow, 40.0)), len(self.X))
        frozen = smin > np.exp(_ZCUT)
        keep = ~frozen[J]
        I, J = I[keep], J[keep]
        active = np.zeros(len(self.X), dtype=bool)
        active[J] = True
        self.I = I
        self.J = np.searchsorted(np.flatnonzero(active), J)
        self.XJ = self.X[J]
        self.ta = self.t[active]
        self.twa = 1.0 - 2.0 * self.ta
        # frozen points count 1 - t, points far from every sphere count t
        self.const = (float(self.t[~active & ~frozen].sum()) + float((1.0 - self.t[frozen]).sum())) / self.nin
        seg = np.searchsorted(I, np.arange(k + 1))
        self.A = sparse.csr_matrix((np.ones(len(I)), np.arange(len(I)), seg), shape=(k, len(I)))
        self.h = float(h)
        return len(I)

    def __call__(self, c, r):
        """Objective (float) and its gradients with respect to the centres (k, 3) and radii (k,)."""
        h = self.h
        d = self.XJ - c[self.I]
        rho = np.sqrt(np.einsum("ij,ij->i", d, d)) + 1e-12
        z = (r[self.I] - rho) * (1.0 / h)
        np.clip(z, -40.0, 40.0, out=z)
        e = np.exp(z)
        S = np.bincount(self.J, e, len(self.ta))
        u = S / (1.0 + S)
        val = self.const + (float(self.ta.sum()) + float(u.sum()) - 2.0 * float(np.sum(self.ta * u))) / self.nin
        g = e * (self.twa / ((1.0 + S) ** 2 * (h * self.nin)))[self.J]
        gr = self.A @ g
        gc = self.A @ ((g / rho)[:, None] * d)
        return val, gc, gr


class _SoftDepth:
    """Soft inscribed radius ``-tau log sum_f exp(-(d_f - n_f . c) / tau)`` (<= polytope depth) and its gradient.

    :meth:`build` keeps, per sphere, the planes within ``_PLANE_CUT tau + 2 move`` of the nearest one (the others weigh
    less than ``exp(-12)``) while the centre moves by at most ``move``.
    """

    def __init__(self, poly):
        self.N = poly.normals
        self.o = poly.offsets

    def build(self, c, tau, move):
        dep = self.o[None, :] - c @ self.N.T  # (k, F)
        dmin = dep.min(axis=1, keepdims=True)
        near = dep <= dmin + _PLANE_CUT * tau + 2.0 * move
        m = int(near.sum(axis=1).max())
        idx = np.argsort(np.where(near, dep, np.inf), axis=1)[:, :m]
        self.mask = np.take_along_axis(near, idx, axis=1)
        self.nx, self.ny, self.nz = (np.ascontiguousarray(self.N[idx, a]) for a in range(3))
        self.oo = np.where(self.mask, self.o[idx], np.inf)  # masked planes never win and weigh exp(-inf) = 0
        self.tau = float(tau)
        return m

    def __call__(self, c):
        dep = self.oo - self.nx * c[:, 0:1] - self.ny * c[:, 1:2] - self.nz * c[:, 2:3]
        dmin = np.min(dep, axis=1, keepdims=True)
        e = np.exp((dmin - dep) / self.tau)
        s = e.sum(axis=1)
        D = dmin[:, 0] - self.tau * np.log(s)
        w = e / s[:, None]
        dD = -np.stack([np.sum(w * self.nx, axis=1), np.sum(w * self.ny, axis=1), np.sum(w * self.nz, axis=1)], axis=1)
        return D, dD


def optimize(shape, c, r, poly, n_spheres, free, stages, maxiter, rng):
    """Joint L-BFGS-B optimisation of centres and radii (see the module docstring); returns centres and radii.

    ``free=False``: inscribed radii ``r = D(c)`` (the soft polytope depth), only the centres are variables;
    ``free=True``: centres and radii are free. ``stages`` is a sequence of ``(n_points, smoothing)``: each stage
    has its own Sobol point set and smoothing width ``h = smoothing x`` its mean point spacing (coarse to fine).
    A stage stops when a trust-box run improves the objective by less than ``_STAGE_TOL`` (relative) or after
    ``_STAGE_RUNS`` runs (the coarse stages do the long moves cheaply, the last one polishes).
    """
    from scipy.optimize import minimize

    lo, hi = shape.aabb
    mid = 0.5 * (lo + hi)
    L = float(np.max(hi - lo))
    mode = "free" if free else "inscribed"
    pad = 0.0 if mode == "inscribed" else 0.05
    blo, bhi = (lo - mid) / L - pad * (hi - lo) / L, (hi - mid) / L + pad * (hi - lo) / L
    sets = []
    for n, s in stages:
        X = _common.sobol(int(n), blo, bhi, rng)
        t = shape.contains(X * L + mid).astype(np.float64)
        spacing = (float(np.prod(bhi - blo)) / len(X)) ** (1.0 / 3.0)
        sets.append((X, t, float(s) * spacing))
    # scaled polytope: n . (x L + mid) <= d  <=>  n . x <= (d - n . mid) / L
    spoly = poly.scaled(mid, L)
    c = (np.asarray(c, dtype=np.float64) - mid) / L
    r = np.asarray(r, dtype=np.float64) / L
    c, r = top_up(c, r, n_spheres, sets[0][0], sets[0][1], spoly, mode != "inscribed")
    k = len(r)
    depth = _SoftDepth(spoly) if mode != "free" else None
    rmin = 1e-3
    sq3 = np.sqrt(3.0)

    def run_stage(c, r, F, h, rtol, max_runs):
        delta = _TRUST * h
        for chunk in range(int(max_runs)):
            # largest change of |x - c| - r within the trust box
            margin = (sq3 + 1.0) * delta if mode == "free" else 2.0 * sq3 * delta
            if depth is not None:
                depth.build(c, 0.25 * h, sq3 * delta)
            if mode == "free":
                p0 = np.concatenate([c.ravel(), r])
                lb, ub = p0 - delta, p0 + delta
                lb[3 * k:] = np.maximum(lb[3 * k:], rmin)

                def fun(p):
                    v, gc, gr = F(p[:3 * k].reshape(k, 3), p[3 * k:])
                    return v, np.concatenate([gc.ravel(), gr])
            else:
                p0 = c.ravel().copy()
                lb, ub = p0 - delta, p0 + delta

                def fun(p):
                    cc = p.reshape(k, 3)
                    rr, drc = depth(cc)
                    v, gc, gr = F(cc, rr)
                    return v, (gc + gr[:, None] * drc).ravel()
            lb[:3 * k] = np.minimum(np.maximum(lb[:3 * k], np.tile(blo, k)), p0[:3 * k])
            ub[:3 * k] = np.maximum(np.minimum(ub[:3 * k], np.tile(bhi, k)), p0[:3 * k])
            npairs = F.build(c, r, h, margin)
            f0 = fun(p0)[0]
            res = minimize(fun, p0, jac=True, method="L-BFGS-B", bounds=list(zip(lb, ub)),
                           options={"maxiter": int(maxiter)})
            p = res.x if res.fun <= f0 else p0
            c = p[:3 * k].reshape(k, 3).copy()
            r = p[3 * k:].copy() if mode == "free" else depth(c)[0]
            f_end = min(res.fun, f0)
            logger.debug("clump optimisation h=%.4g run %d: %d pairs, %d evaluations, objective %.5f -> %.5f",
                         h, chunk, npairs, res.nfev, f0, f_end)
            if f0 - f_end < rtol * f_end:
                break
        return c, r

    def finish(c, r):
        # inscribed: the exact polytope depth >= the soft depth, so the spheres stay inscribed
        return (c, spoly.depth(c)) if mode == "inscribed" else (c, r)

    if depth is not None:
        depth.build(c, 0.25 * sets[0][2], 0.0)
        r = depth(c)[0]
    last = len(sets) - 1
    for j, (X, t, h) in enumerate(sets):
        F = _SoftSymDiff(X, t)
        c, r = run_stage(c, r, F, h, _STAGE_TOL, _STAGE_RUNS[1] if j == last else _STAGE_RUNS[0])
    c, r = finish(c, r)
    X, t, h = sets[-1]
    # redundant spheres (nothing covered by them alone): move them to the worst-covered places and redo the last stage
    for attempt in range(2):
        cnt, owner = _common.union_counts(X, c, np.maximum(r, 0.0))
        unique = np.bincount(owner[cnt == 1], minlength=k)
        bad = np.flatnonzero((unique < 1e-4 * F.nin) | (r <= 0.0))
        if len(bad) == 0:
            break
        keep = np.setdiff1d(np.arange(k), bad)
        if attempt == 1:
            logger.info("sphere_clump: %d of %d spheres add nothing after optimisation and are dropped", len(bad), k)
            c, r = c[keep], r[keep]
            break
        c, r = top_up(c[keep], r[keep], k, X, t, spoly, mode != "inscribed")
        if depth is not None:
            depth.build(c, 0.25 * h, 0.0)
            r = depth(c)[0]
        c, r = finish(*run_stage(c, r, F, h, _STAGE_TOL, _STAGE_RUNS[1]))
    return c * L + mid, r * L


def top_up(c, r, n, X, t, poly, allow_protrusion):
    """Add spheres at the deepest uncovered grain points until there are ``n`` (scaled coordinates)."""
    c = np.asarray(c, dtype=np.float64).reshape(-1, 3)
    r = np.asarray(r, dtype=np.float64)
    if len(r) >= n:
        return c, r
    inside = X[t > 0.5]
    d2 = np.min(np.sum((inside[:, None, :] - c[None, :, :]) ** 2, axis=2) - r[None, :] ** 2, axis=1) \
        if len(r) else np.full(len(inside), np.inf)
    free = inside[d2 > 0]
    dep = poly.depth(free) if len(free) else np.zeros(0)
    cs, rs = [c], [r]
    while sum(len(x) for x in rs) < n:
        if len(free) and np.max(dep) > 0:
            j = int(np.argmax(dep))
            cj, rj = free[j], dep[j]
            far = np.sum((free - cj) ** 2, axis=1) > rj ** 2
            free, dep = free[far], dep[far]
        else:  # everything coverable is covered: a small sphere at the deepest grain point (optimiser moves it)
            dall = poly.depth(inside[:4096])
            j = int(np.argmax(dall))
            cj, rj = inside[j], 0.25 * max(dall[j], 1e-3)
        cs.append(cj[None, :])
        rs.append(np.array([rj]))
    c, r = np.vstack(cs), np.concatenate(rs)
    if allow_protrusion:
        r = np.maximum(r, 1e-3)
    return c, r


def build(shape, n_spheres, *, free, seed, n_candidates, n_cover, resolution, min_gain, n_points, smoothing, maxiter):
    """The ``"optimized-sobol"`` entry of the method registry (:mod:`morpho.clump.registry`)."""
    stages = _common.stages(n_points, smoothing)
    maxiter = _common.run_iterations(40 if maxiter is None else maxiter, "optimized-sobol")
    n_candidates, n_cover = _common.point_counts(n_candidates, n_cover, GREEDY_SETS, grid=False)
    rng_greedy, rng_opt = _common.seeded_streams(seed)
    poly = _common.Polytope(shape, resolution)
    c, r = greedy_spheres(shape, n_spheres, poly, n_candidates, n_cover, rng_greedy, 0.0)
    if n_spheres == 1 and not free:
        return c, r  # one inscribed sphere: the largest one is already optimal
    with _common.single_thread_blas():
        return optimize(shape, c, r, poly, int(n_spheres), free, stages, maxiter, rng_opt)


register_method(ClumpMethod("optimized-sobol", build, "greedy set refined on scrambled-Sobol point sets "
                            "(KD-tree pair lists, trust-box L-BFGS-B runs; the optimiser before the grid methods)"))
