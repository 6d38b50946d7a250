"""Sphere clumps that approximate a poly-superellipsoid (for DEM codes that only collide spheres).

Four methods are available through :func:`sphere_clump`: ``method="optimized"`` (the default, the fast method),
``method="optimized-grid"`` (the previous default, the grid method) and ``method="optimized-sobol"`` (the optimiser
before it) all refine a greedy set of inscribed spheres (``method="greedy"``) by minimising the same smoothed
symmetric-difference volume; the first two evaluate it on regular grids with compiled kernels.

Fast method (``method="optimized"``, default)
---------------------------------------------
The objective of the grid method below on one fine grid (``2**14`` nodes, ``2**15`` with free radii, smoothing
``h`` = 0.25 spacings), with the time per grain cut 3-5 fold (``benchmarks/clump.md``, side by side with the grid
method in one run) at the same IoU:

* the whole L-BFGS loop is compiled (:func:`morpho._clump_cy.lbfgs_box` on :class:`morpho._clump_cy.ClumpProblem`,
  which composes the soft depth and the objective): no Python per evaluation (that overhead was about a sixth of the
  grid method's time at 10 spheres);
* the objective kernel :class:`morpho._clump_cy.FastGrid` flags every sphere's saturated nodes first and skips them
  for all spheres, walks only the z range of each sphere in each grid column and uses an inlined ``exp``;
* the exact PSE indicator on the grid is separable per octant (:func:`_grid_indicator`, the same values as
  :meth:`PolySuperellipsoid.contains`, 5-10 times cheaper);
* the greedy warm start covers the inside nodes of a coarse grid of its own (``2**12`` nodes) with per-candidate
  bounding blocks (:func:`morpho._clump_cy.greedy_cover_grid`) instead of all candidate-node distances;
* one optimisation stage: the coarse stage of the grid method did not raise the IoU once the warm start has its own
  grid; 60 L-BFGS iterations (+ 20 after moving redundant spheres) up to 24 spheres, 40 + 15 (free radii 32 + 8)
  above, where an evaluation costs more and the IoU hardly moves with more iterations (:data:`FAST_DEFAULTS`).

Every compiled kernel has a NumPy reference in this module (``_np_*``, ``_Np*``) used as a fallback without the
build and in the tests. As in the grid method, inscribed spheres get the exact depth in the fine polytope at the end
(every sphere stays inside the grain) and results are deterministic for a seed.

Grid method (``method="optimized-grid"``, the previous default)
---------------------------------------------------------------
The objective of the optimiser below, evaluated by compiled kernels (:mod:`morpho._clump_cy`, NumPy references in
this module used as a fallback and in the tests) on the nodes of regular grids instead of Sobol sets:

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
* The optimiser is a lean projected L-BFGS (:func:`_lbfgs_box`): scipy's L-BFGS-B wrapper cost as much per
  evaluation as the compiled objective.

At the same IoU metric and points it was 10-40 times faster than ``"optimized-sobol"`` at about the same IoU. The
planes of the inner polytope are built directly from the surface grid of :meth:`PolySuperellipsoid.mesh` (same
triangles, without trimesh).

Greedy maximum coverage with inscribed spheres (``method="greedy"``)
--------------------------------------------------------------------
1. The PSE is meshed (vertices exactly on the surface). Because the PSE is convex, the mesh is a convex polytope
   *inside* the solid, and the distance from an interior point ``p`` to the polytope boundary is exactly
   ``min_f (d_f - n_f . p)`` over the face planes. A sphere of that radius about ``p`` is therefore inscribed in the
   polytope, hence in the PSE: every clump sphere lies inside the grain (no protrusion).
2. Candidate centres are scrambled-Sobol points inside the polytope, each with its maximal inscribed radius (a
   discrete medial-axis transform). Coverage points are a second Sobol set inside the exact PSE.
3. Spheres are chosen greedily: each step adds the candidate sphere that covers the most not-yet-covered coverage
   points (a sparse candidate x point incidence matrix; the objective is submodular, so greedy is within
   ``1 - 1/e`` of the best choice of that many candidates). The first pick is the largest inscribed sphere.

The greedy set plateaus (mean IoU about 0.81 at 20 spheres and 0.89 at 50 on the benchmark grains): the radii are
tied to a fixed candidate set and the corners and edges stay empty.

Joint optimisation of centres and radii on Sobol sets (``method="optimized-sobol"``, the previous default)
----------------------------------------------------------------------------------------------------------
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

The sphere count is the user's speed/accuracy trade-off; :func:`clump_quality` measures the volume error and the
IoU by quasi-Monte Carlo in the common bounding box (``benchmarks/clump.md``). DEM exports set mass and inertia from
the exact PSE values, not from the spheres; their default (:mod:`morpho.export`) is the inscribed optimised clump,
because the protrusion of free radii is unbounded (up to 40 % of the equivalent diameter on one grain of a
100-grain library at 20 spheres, see that benchmark). :func:`clump_shapes` and
:func:`clump_library` build many clumps once per unique shape, optionally in worker processes and with a progress
bar, with results independent of the worker count.

Cost of ``"optimized-sobol"``: the objective and its gradient cost about one pass over the active sphere-point
pairs, 0.4-5 s per grain at 10-50 spheres; the grid method replaces it as the default (see above).

Coordinates of :class:`SphereClump` are in the shape's geometric frame (origin at the octant centre).
"""
import contextlib
import ctypes
import itertools
import logging
import sys
from dataclasses import dataclass

import numpy as np

logger = logging.getLogger(__name__)

__all__ = ["SphereClump", "sphere_clump", "clump_quality", "clump_protrusion", "clump_shapes", "clump_library"]


@dataclass(frozen=True)
class SphereClump:
    """Spheres approximating a grain.

    Attributes
    ----------
    centers : (k, 3) float
        Sphere centres in the shape's geometric frame.
    radii : (k,) float
    """

    centers: np.ndarray
    radii: np.ndarray

    def __post_init__(self):
        c = np.asarray(self.centers, dtype=np.float64).reshape(-1, 3)
        r = np.asarray(self.radii, dtype=np.float64).reshape(-1)
        if len(c) != len(r) or len(r) == 0:
            raise ValueError("a clump needs k >= 1 centres (k, 3) and k radii")
        if np.any(r <= 0) or not np.all(np.isfinite(c)):
            raise ValueError("clump radii must be > 0 and centres finite")
        object.__setattr__(self, "centers", c)
        object.__setattr__(self, "radii", r)

    def __len__(self):
        return len(self.radii)

    def contains(self, points):
        """(n,) bool: points inside at least one sphere."""
        p = np.asarray(points, dtype=np.float64)
        inside = np.zeros(len(p), dtype=bool)
        for c, r in zip(self.centers, self.radii):
            d = p - c
            inside |= np.einsum("ij,ij->i", d, d) <= r * r
        return inside

    def transformed(self, rotation, translation):
        """Clump with centres ``rotation @ c + translation`` (radii unchanged)."""
        R = np.asarray(rotation, dtype=np.float64)
        t = np.asarray(translation, dtype=np.float64)
        return SphereClump(self.centers @ R.T + t, self.radii.copy())

    def in_principal_frame(self, centroid, rotation):
        """Centres relative to the mass centre, in principal axes: ``R_p^T (c - centroid)``.

        Parameters
        ----------
        centroid : (3,) float
            Mass centre in the shape frame.
        rotation : (3, 3) float
            Principal -> shape rotation (columns are principal axes), as in :mod:`morpho.mass`.
        """
        R = np.asarray(rotation, dtype=np.float64)
        return SphereClump((self.centers - np.asarray(centroid, dtype=np.float64)) @ R, self.radii.copy())

    @property
    def sum_of_sphere_volumes(self):
        """float: sum of the sphere volumes (counts overlaps several times, as some DEM codes do)."""
        return float(np.sum(4.0 / 3.0 * np.pi * self.radii ** 3))

    def to_dict(self):
        return {"centers": self.centers.tolist(), "radii": self.radii.tolist()}


METHODS = ("optimized", "optimized-grid", "optimized-sobol", "greedy")

#: Soft-min cut-off: sphere-point pairs with ``z = (r - |x - c|) / h < -_ZCUT`` are dropped (``exp(-6) = 0.25 %``).
_ZCUT = 6.0
#: Trust-box half width of one L-BFGS-B run, per coordinate, in units of the smoothing width ``h``.
_TRUST = 2.0
#: Relative improvement below which a stage stops, and the most trust-box runs of the coarse and the last stages.
_STAGE_TOL = 1e-4
_STAGE_RUNS = (12, 12)
#: Soft-depth planes kept per sphere: within ``_PLANE_CUT tau`` (+ the move) of the nearest one.
_PLANE_CUT = 12.0


def _sobol(n, lo, hi, rng):
    from scipy.stats import qmc

    m = int(np.ceil(np.log2(max(n, 2))))
    u = qmc.Sobol(d=3, scramble=True, seed=rng).random_base2(m)
    return lo + u * (hi - lo)


def _check_inputs(shape, n_spheres, method):
    if not hasattr(shape, "inside_outside") or not hasattr(shape, "aabb"):
        raise TypeError(f"shape must be a PolySuperellipsoid, got {type(shape).__name__}")
    if isinstance(n_spheres, bool) or not isinstance(n_spheres, (int, np.integer)):
        raise TypeError(f"n_spheres must be an integer, got {type(n_spheres).__name__}")
    if n_spheres < 1:
        raise ValueError(f"n_spheres must be a positive integer, got {n_spheres!r}")
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")


class _Polytope:
    """Face planes ``n_f . x <= d_f`` of the inner mesh polytope and its depth ``min_f (d_f - n_f . x)``."""

    def __init__(self, shape, resolution):
        mesh = shape.mesh(int(resolution))
        self.normals = np.asarray(mesh.face_normals, dtype=np.float64)
        self.offsets = np.einsum("ij,ij->i", self.normals, np.asarray(mesh.triangles_center, dtype=np.float64))

    def scaled(self, mid, scale):
        """The same polytope in the coordinates ``(x - mid) / scale``."""
        out = _Polytope.__new__(_Polytope)
        out.normals = self.normals
        out.offsets = (self.offsets - self.normals @ mid) / scale
        return out

    def depth(self, p):
        """(n,) float: ``min_f (d_f - n_f . p)`` (the distance to the boundary for interior points, else < 0)."""
        p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
        out = np.empty(len(p))
        for s in range(0, len(p), 1024):
            out[s:s + 1024] = np.min(self.offsets[None, :] - p[s:s + 1024] @ self.normals.T, axis=1)
        return out


def _greedy(shape, n_spheres, poly, n_candidates, n_cover, rng, min_gain):
    """Greedy maximum coverage with inscribed candidate spheres: centres (m, 3) and radii (m,), m <= n_spheres."""
    from scipy import sparse
    from scipy.spatial import cKDTree

    lo, hi = shape.aabb
    fill = shape.volume / float(np.prod(hi - lo))
    cand = _sobol(int(n_candidates / fill) + 1, lo, hi, rng)
    r = poly.depth(cand)
    keep = r > 0
    cand, r = cand[keep], r[keep]
    # the centre of the largest inscribed sphere is refined by a few pattern-search steps from the best candidate
    best = int(np.argmax(r))
    c0, r0 = cand[best].copy(), r[best]
    step = 0.25 * r0
    dirs = np.vstack([np.eye(3), -np.eye(3)])
    for _ in range(40):
        trial = c0 + step * dirs
        rt = poly.depth(trial)
        j = int(np.argmax(rt))
        if rt[j] > r0:
            c0, r0 = trial[j], rt[j]
        else:
            step *= 0.5
    cand = np.vstack([c0[None, :], cand])
    r = np.concatenate([[r0], r])
    cover = _sobol(int(n_cover / fill) + 1, lo, hi, rng)
    cover = cover[shape.contains(cover)]
    tree = cKDTree(cover)
    lists = tree.query_ball_point(cand, r)
    indptr = np.zeros(len(cand) + 1, dtype=np.int64)
    indptr[1:] = np.cumsum(np.fromiter(map(len, lists), dtype=np.int64, count=len(lists)))
    indices = np.fromiter(itertools.chain.from_iterable(lists), dtype=np.int64, count=int(indptr[-1]))
    A = sparse.csr_matrix((np.ones(len(indices), dtype=np.float64), indices, indptr), shape=(len(cand), len(cover)))
    Acsc = A.tocsc()
    gains = np.asarray(A.sum(axis=1)).ravel()
    covered = np.zeros(len(cover), dtype=bool)
    chosen = []
    for _ in range(int(n_spheres)):
        i = int(np.argmax(gains))
        if gains[i] <= max(0.0, float(min_gain) * len(cover)):
            break
        chosen.append(i)
        row = A.indices[A.indptr[i]:A.indptr[i + 1]]
        new = row[~covered[row]]
        covered[new] = True
        gains -= np.asarray(Acsc[:, new].sum(axis=1)).ravel()
        gains[i] = -1.0
    logger.debug("greedy clump: %d spheres cover %.4f of the coverage points", len(chosen), covered.mean())
    return cand[chosen], r[chosen]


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


_BLAS_CONTROLS = {}


def _blas_thread_controls():
    """``[(get_num_threads, set_num_threads)]`` of the OpenBLAS copies of numpy and scipy (found once in
    ``/proc/self/maps`` after scipy's BLAS is loaded, then cached: reading the map costs about a millisecond)."""
    if "all" in _BLAS_CONTROLS:
        return _BLAS_CONTROLS["all"]
    import scipy.linalg  # noqa: F401  (loads scipy's BLAS copy)

    try:
        with open("/proc/self/maps") as fh:
            paths = tuple(sorted({ln.split()[-1] for ln in fh if "openblas" in ln.lower() and ".so" in ln.split()[-1]}))
    except OSError:
        paths = ()
    out = []
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for suffix in ("64_", "", "_64"):
            for prefix in ("scipy_openblas", "openblas"):
                get, put = f"{prefix}_get_num_threads{suffix}", f"{prefix}_set_num_threads{suffix}"
                if hasattr(lib, get) and hasattr(lib, put):
                    out.append((getattr(lib, get), getattr(lib, put)))
                    break
            else:
                continue
            break
    _BLAS_CONTROLS["all"] = out
    return out


@contextlib.contextmanager
def _single_thread_blas():
    """Best-effort: run the block with one OpenBLAS thread (numpy's and scipy's copies), then restore.

    L-BFGS-B calls BLAS on short vectors thousands of times; on a loaded machine idle-spinning OpenBLAS worker
    threads made the optimisation 2-8 times slower. Only Linux (``/proc/self/maps``) and OpenBLAS builds are
    handled; elsewhere this does nothing.
    """
    restore = []
    for get, put in _blas_thread_controls():
        n = int(get())
        put(1)
        restore.append((put, n))
    try:
        yield
    finally:
        for put, n in restore:
            put(n)


def _union_counts(X, c, r):
    """(N,) number of spheres containing each point and (N,) index of the last one."""
    from scipy.spatial import cKDTree

    lists = cKDTree(X).query_ball_point(c, r)
    cnt = np.zeros(len(X), dtype=np.int64)
    owner = np.full(len(X), -1, dtype=np.int64)
    for i, ids in enumerate(lists):
        ids = np.asarray(ids, dtype=np.int64)
        cnt[ids] += 1
        owner[ids] = i
    return cnt, owner


def _optimize(shape, c, r, poly, n_spheres, free, stages, maxiter, rng):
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
        X = _sobol(int(n), blo, bhi, rng)
        t = shape.contains(X * L + mid).astype(np.float64)
        spacing = (float(np.prod(bhi - blo)) / len(X)) ** (1.0 / 3.0)
        sets.append((X, t, float(s) * spacing))
    # scaled polytope: n . (x L + mid) <= d  <=>  n . x <= (d - n . mid) / L
    spoly = poly.scaled(mid, L)
    c = (np.asarray(c, dtype=np.float64) - mid) / L
    r = np.asarray(r, dtype=np.float64) / L
    c, r = _top_up(c, r, n_spheres, sets[0][0], sets[0][1], spoly, mode != "inscribed")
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
        cnt, owner = _union_counts(X, c, np.maximum(r, 0.0))
        unique = np.bincount(owner[cnt == 1], minlength=k)
        bad = np.flatnonzero((unique < 1e-4 * F.nin) | (r <= 0.0))
        if len(bad) == 0:
            break
        keep = np.setdiff1d(np.arange(k), bad)
        if attempt == 1:
            logger.info("sphere_clump: %d of %d spheres add nothing after optimisation and are dropped", len(bad), k)
            c, r = c[keep], r[keep]
            break
        c, r = _top_up(c[keep], r[keep], k, X, t, spoly, mode != "inscribed")
        if depth is not None:
            depth.build(c, 0.25 * h, 0.0)
            r = depth(c)[0]
        c, r = finish(*run_stage(c, r, F, h, _STAGE_TOL, _STAGE_RUNS[1]))
    return c * L + mid, r * L


def _top_up(c, r, n, X, t, poly, allow_protrusion):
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


# --------------------------------------------------------------------------------------------------------------
# grid method (method="optimized", the default): compiled objective on regular grids, no trust boxes
# --------------------------------------------------------------------------------------------------------------

try:  # the compiled kernels (setup.py builds morpho/*.pyx); NumPy references below otherwise
    from . import _clump_cy as _cy
except ImportError:  # pragma: no cover - exercised only without the build
    _cy = None

#: Grid method defaults per radius mode (inscribed / free): nodes of the coarse and the fine grid (in the padded
#: box), smoothing widths in units of each grid's spacing and L-BFGS-B iterations per stage. Free radii need the
#: finer last grid to grow the small corner spheres (measured in ``benchmarks/clump.md``).
GRID_DEFAULTS = {
    "inscribed": {"n_points": (2 ** 12, 2 ** 14), "smoothing": (0.5, 0.25), "maxiter": (40, 20)},
    "free": {"n_points": (2 ** 12, 2 ** 15), "smoothing": (0.5, 0.25), "maxiter": (30, 40)},
}
#: Inner polytope resolution of the grid method (12 resolution^2 planes) and the greedy warm start sizes.
_GRID_CANDIDATES = 600
#: Grid method: soft-union cut-off ``z > -_GRID_ZCUT``; soft-depth plane window ``_GRID_PLANE_CUT tau`` and the
#: centre move (in units of h) after which a sphere's plane list is rebuilt.
_GRID_ZCUT = 4.0
_GRID_ZDEEP = 4.0
_GRID_TAU = 0.25
_GRID_PLANE_CUT = 8.0
_GRID_MOVE = 0.5
_GRID_RESOLUTION = 24
_GRID_OPT_RESOLUTION = 8
_GRID_FTOL = 1e-7
_GRID_OPTIMIZER = "lbfgs"
_GRID_REDO_ITERS = (20, 15)


def _planes(shape, resolution):
    """Face planes ``(normals (F, 3), offsets (F,))`` of the inner mesh polytope, built without trimesh.

    The same triangles as :meth:`PolySuperellipsoid.mesh` (graded cube grid projected radially onto the surface,
    quads split along the shorter diagonal); each plane is oriented so that the origin (inside the PSE) is on its
    inner side. The intersection of the half-spaces is inside the star-shaped mesh, hence inside the grain.
    """
    from . import geometry as _g

    cube, quads = shape._cube_surface(int(resolution))
    radii, e1, e2 = np.asarray(shape.radii, dtype=np.float64), float(shape.eps1), float(shape.eps2)
    verts = _g.radial_projection(cube * _g.octant_radii(radii, cube >= 0.0), radii, e1, e2)
    v = verts[quads]  # (q, 4, 3)
    use02 = np.linalg.norm(v[:, 0] - v[:, 2], axis=1) <= np.linalg.norm(v[:, 1] - v[:, 3], axis=1)
    # the two triangles of each quad as vertex indices, then one gather (the same triangles as selecting vertices)
    u = use02[:, None]
    t1 = np.where(u, quads[:, [0, 1, 2]], quads[:, [0, 1, 3]])
    t2 = np.where(u, quads[:, [0, 2, 3]], quads[:, [1, 2, 3]])
    tri = verts[np.concatenate([t1, t2])]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(n, axis=1)
    scale = float(np.max(np.abs(verts)))
    ok = norm > 1e-14 * scale * scale
    n = n[ok] / norm[ok, None]
    # triangle centroids ((a + b) + c) / 3: the values of tri.mean(axis=1), twenty times faster
    d = np.einsum("ij,ij->i", n, ((tri[:, 0] + tri[:, 1] + tri[:, 2]) / 3.0)[ok])
    flip = d < 0.0
    n[flip] *= -1.0
    d[flip] *= -1.0
    return np.ascontiguousarray(n), np.ascontiguousarray(d)


def _np_plane_depth(normals, offsets, points):
    """NumPy reference of :func:`morpho._clump_cy.plane_depth`: (n,) ``min_f (offsets_f - normals_f . p)``."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    out = np.empty(len(p))
    for s in range(0, len(p), 1024):
        out[s:s + 1024] = np.min(offsets[None, :] - p[s:s + 1024] @ normals.T, axis=1)
    return out


def _np_soft_depth(normals, offsets, c, tau):
    """NumPy reference of :class:`morpho._clump_cy.SoftDepth` over every plane: ``D`` (k,) and ``dD`` (k, 3)."""
    dep = offsets[None, :] - c @ normals.T
    dmin = dep.min(axis=1, keepdims=True)
    e = np.exp((dmin - dep) / tau)
    s = e.sum(axis=1)
    return dmin[:, 0] - tau * np.log(s), -(e @ normals) / s[:, None]


def _np_grid_objective(t, origin, spacing, c, r, h, zcut, zdeep=np.inf):
    """NumPy reference of :class:`morpho._clump_cy.GridObjective`: objective, ``gc`` (k, 3) and ``gr`` (k,)."""
    t = np.asarray(t, dtype=np.float64)
    X = _nodes(_axes(origin, spacing, t.shape))
    tt = t.reshape(-1)
    d = X[None, :, :] - c[:, None, :]  # (k, N, 3)
    rho = np.sqrt(np.einsum("kni,kni->kn", d, d)) + 1e-12
    z = (r[:, None] - rho) / h
    near = rho < (r + zcut * h)[:, None]
    sat = np.any(near & (z > zdeep), axis=0)  # saturated nodes: u = 1, no gradient
    e = np.where(near & ~sat[None, :], np.exp(np.minimum(z, 40.0)), 0.0)
    S = e.sum(axis=0)
    u = np.where(sat, 1.0, S / (1.0 + S))
    nin = tt.sum()
    val = 1.0 + float(np.sum(u * (1.0 - 2.0 * tt))) / nin
    g = e * ((1.0 - 2.0 * tt) / ((1.0 + S) ** 2 * h * nin))[None, :]
    gr = g.sum(axis=1)
    gc = np.einsum("kn,kni->ki", g / rho, d)
    return val, gc, gr


def _np_greedy_cover(cand, rc, cover, n_pick, first, min_count):
    """NumPy reference of :func:`morpho._clump_cy.greedy_cover` (plain greedy, ties to the lowest index)."""
    A = np.sum((cover[None, :, :] - cand[:, None, :]) ** 2, axis=2) <= (rc * rc)[:, None]
    covered = np.zeros(len(cover), dtype=bool)
    out = []
    used = np.zeros(len(cand), dtype=bool)
    for step in range(int(n_pick)):
        gains = np.where(used, -1, np.count_nonzero(A & ~covered[None, :], axis=1))
        i = int(first) if step == 0 and first >= 0 else int(np.argmax(gains))
        if not (step == 0 and first >= 0) and gains[i] <= min_count:
            break
        out.append(i)
        used[i] = True
        covered |= A[i]
    return np.asarray(out, dtype=np.int64)


class _NpSoftDepth:
    """Fallback of :class:`morpho._clump_cy.SoftDepth` (every plane at every call)."""

    def __init__(self, normals, offsets, k):
        self.N, self.o, self.tau, self.rebuilds = normals, offsets, 1.0, 0

    def reset(self, tau, move, cut):
        self.tau = float(tau)

    def __call__(self, c, D, dD):
        D[:], dD[:] = _np_soft_depth(self.N, self.o, c, self.tau)


class _NpGridObjective:
    """Fallback of :class:`morpho._clump_cy.GridObjective` (dense NumPy; slow, for builds without the kernels)."""

    def __init__(self, t, origin, spacing):
        self.t, self.origin, self.sp = np.asarray(t, dtype=np.uint8), np.asarray(origin, dtype=np.float64), spacing
        self.nin = float(self.t.sum())

    def __call__(self, c, r, h, zcut, gc, gr, zdeep=np.inf):
        val, gc[:], gr[:] = _np_grid_objective(self.t, self.origin, self.sp, c, r, h, zcut, zdeep)
        return val

    def coverage(self, c, r):
        X = _nodes(_axes(self.origin, self.sp, self.t.shape))
        cnt, owner = _union_counts(X, c, np.maximum(r, 0.0))
        return cnt.astype(np.int32), owner.astype(np.int32)


def _kernels():
    """``(plane_depth, SoftDepth, GridObjective, greedy_cover)``: compiled, or the NumPy references."""
    if _cy is not None:
        return _cy.plane_depth, _cy.SoftDepth, _cy.GridObjective, _cy.greedy_cover
    logger.warning("morpho._clump_cy is not built (python setup.py build_ext --inplace): sphere clumps use the "
                   "NumPy reference kernels, which are much slower")
    return _np_plane_depth, _NpSoftDepth, _NpGridObjective, _np_greedy_cover


def _grid_nodes(blo, bhi, n):
    """Regular grid of about ``n`` nodes covering the box ``[blo, bhi]`` (3,), centred on it: ``origin`` (3,),
    ``spacing``, the node coordinates per axis (3 arrays) and the nodes ``X`` (m, 3) in C (ij) order."""
    ext = bhi - blo
    sp = (float(np.prod(ext)) / float(n)) ** (1.0 / 3.0)
    dims = np.maximum(np.ceil(ext / sp).astype(np.int64) + 1, 2)
    origin = 0.5 * (blo + bhi) - 0.5 * (dims - 1) * sp
    axes = _axes(origin, sp, dims)
    return origin, sp, axes, _nodes(axes)


def _axes(origin, spacing, dims):
    """Node coordinates per axis (3 arrays) of the grid with corner ``origin`` (3,), ``spacing`` and ``dims`` (3,)."""
    return [origin[a] + spacing * np.arange(dims[a]) for a in range(3)]


def _nodes(axes):
    """(m, 3) nodes of the grid with the per-axis coordinates ``axes``, in C (ij) order."""
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def _grid(shape, blo, bhi, n, L, mid):
    """Regular grid of about ``n`` nodes covering the scaled box: ``(t (nx, ny, nz) uint8, origin (3,), spacing)``."""
    origin, sp, axes, X = _grid_nodes(blo, bhi, n)
    t = shape.contains(X * L + mid).reshape(tuple(len(a) for a in axes)).astype(np.uint8)
    return t, origin, sp, X


def _lbfgs_box(fun, x0, lo, hi, maxiter, step0, ftol, m=8):
    """Minimise ``fun`` (returning value and gradient) in the box ``[lo, hi]`` by a projected L-BFGS.

    A lean replacement of scipy's L-BFGS-B for the grid method (whose per-evaluation overhead in Python was as large as
    the compiled objective): the two-loop recursion on the free variables (those not held at a bound by the gradient),
    a projected backtracking (Armijo) line search, ``step0`` the largest move of the first step. Stops after
    ``maxiter`` iterations, when an iteration improves the value by less than ``ftol`` (relative), or when the line
    search fails. Returns ``(x, f, n_evaluations)``.
    """
    x = np.clip(np.asarray(x0, dtype=np.float64), lo, hi)
    f, g = fun(x)
    nfev = 1
    S, Y, RHO = [], [], []
    for _ in range(int(maxiter)):
        free = ~(((x <= lo) & (g > 0.0)) | ((x >= hi) & (g < 0.0)))
        q = np.where(free, g, 0.0)
        if not np.any(q):
            break
        alpha = []
        for s_, y_, rho in zip(reversed(S), reversed(Y), reversed(RHO)):
            a = rho * float(s_ @ q)
            alpha.append(a)
            q = q - a * y_
        if S:
            q = q * (float(S[-1] @ Y[-1]) / float(Y[-1] @ Y[-1]))
        else:
            q = q * (step0 / float(np.max(np.abs(q))))
        for (s_, y_, rho), a in zip(zip(S, Y, RHO), reversed(alpha)):
            b = rho * float(y_ @ q)
            q = q + (a - b) * s_
        d = -np.where(free, q, 0.0)
        if float(g @ d) >= 0.0:  # not a descent direction: restart from the scaled gradient
            S, Y, RHO = [], [], []
            d = -np.where(free, g, 0.0)
            d *= step0 / float(np.max(np.abs(d)))
        t = 1.0
        for _ls in range(20):
            xn = np.clip(x + t * d, lo, hi)
            fn, gn = fun(xn)
            nfev += 1
            if fn <= f + 1e-4 * float(g @ (xn - x)):
                break
            t *= 0.3
        else:
            break
        s_, y_ = xn - x, gn - g
        sy = float(s_ @ y_)
        if sy > 1e-12 * float(y_ @ y_):
            S.append(s_)
            Y.append(y_)
            RHO.append(1.0 / sy)
            if len(S) > m:
                del S[0], Y[0], RHO[0]
        done = f - fn < ftol * max(abs(f), abs(fn), 1e-12)
        x, f, g = xn, fn, gn
        if done:
            break
    return x, f, nfev


def _warm_start(inside, n_spheres, N, o, Nq, oq, n_candidates, rng, plane_depth, cover, free):
    """Greedy warm start of the grid and fast methods (scaled coordinates): centres (k, 3) and radii (k,).

    Candidates: a seeded subset of ``n_candidates`` of the inside grid nodes ``inside`` (m, 3), each with its depth in
    the coarse polytope ``(Nq, oq)``, plus the largest inscribed sphere (a pattern search from the deepest one); lazy
    greedy maximum coverage of ``inside`` (``cover(cand, rc, n_pick)`` returns the picked candidate indices, the
    largest sphere first), topped up to ``n_spheres`` at the deepest uncovered nodes.
    """
    if len(inside) == 0:
        raise ValueError("the grain is smaller than the clump grid spacing (no grid node inside)")
    m = min(len(inside), int(n_candidates))
    cand = np.ascontiguousarray(inside[np.sort(rng.choice(len(inside), m, replace=False))])
    rc = plane_depth(Nq, oq, cand)
    keep = rc > 0
    cand, rc = cand[keep], rc[keep]
    if len(rc) == 0:
        cand, rc = np.zeros((1, 3)), np.maximum(plane_depth(N, o, np.zeros((1, 3))), 1e-3)
    # the largest inscribed sphere: a pattern search from the deepest candidate
    b = int(np.argmax(rc))
    c0, r0, step = cand[b].copy(), float(rc[b]), 0.25 * float(rc[b])
    dirs = np.vstack([np.eye(3), -np.eye(3)])
    for _ in range(40):
        rt = plane_depth(Nq, oq, np.ascontiguousarray(c0 + step * dirs))
        j = int(np.argmax(rt))
        if rt[j] > r0:
            c0, r0 = c0 + step * dirs[j], float(rt[j])
        else:
            step *= 0.5
    cand = np.ascontiguousarray(np.vstack([c0[None, :], cand]))
    rc = np.concatenate([[r0], rc])
    pick = cover(cand, rc, int(n_spheres))
    c, r = cand[pick], rc[pick]
    if len(r) < n_spheres:  # everything is covered: top up at the deepest nodes left
        d2 = np.min(np.sum((inside[:, None, :] - c[None, :, :]) ** 2, axis=2) - (r ** 2)[None, :], axis=1)
        c, r = _grid_top_up(c, r, n_spheres, inside[d2 > 0], inside, Nq, oq, plane_depth, free)
    return c, r


def _redundant_spheres(c, r, F, t, N, o, plane_depth, free):
    """Spheres (indices) that cover no grain node alone or have no radius, and the hard coverage count per node.

    ``c`` (k, 3) centres, ``r`` (k,) radii (inscribed mode: the exact depth in the fine polytope ``N``, ``o`` is used
    instead), ``F`` the grid objective (its ``coverage`` and ``nin``), ``t`` (m,) bool grain nodes."""
    rr = np.ascontiguousarray(plane_depth(N, o, np.ascontiguousarray(c)) if not free else r)
    cnt, owner = F.coverage(np.ascontiguousarray(c), np.maximum(rr, 0.0))
    unique = np.bincount(owner[(cnt == 1) & t], minlength=len(rr))
    return np.flatnonzero((unique < max(1.0, 1e-4 * F.nin)) | (rr <= 0.0)), cnt


def _scaled_frame(shape, resolution, opt_resolution, free):
    """The normalised frame both grid methods optimise in: ``x = (p - mid) / L`` with ``mid`` the centre and ``L``
    the largest side of the bounding box.

    Returns ``mid`` (3,), ``L``, the fine inner polytope ``N`` (f, 3), ``o`` (f,) and the coarser one the optimiser's
    soft depth uses, ``Nq``, ``oq`` (cheaper, its depth a little smaller; the final radii take the exact depth in
    the fine one, so the spheres end inscribed and a little larger), both scaled
    (``n . (x L + mid) <= d  <=>  n . x <= (d - n . mid) / L``), and the padded box ``blo``, ``bhi`` (3,) of the
    grids (5% of the box with free radii, 2% otherwise)."""
    lo, hi = shape.aabb
    mid = 0.5 * (lo + hi)
    L = float(np.max(hi - lo))
    N, o = _planes(shape, resolution)
    o = (o - N @ mid) / L
    if opt_resolution and opt_resolution < resolution:
        Nq, oq = _planes(shape, opt_resolution)
        oq = (oq - Nq @ mid) / L
    else:
        Nq, oq = N, o
    pad = 0.05 if free else 0.02
    blo, bhi = (lo - mid) / L - pad * (hi - lo) / L, (hi - mid) / L + pad * (hi - lo) / L
    return mid, L, N, o, Nq, oq, blo, bhi


def _grid_clump(shape, n_spheres, free, stages, maxiter, resolution, n_candidates, rng):
    """The grid method (``method="optimized"``): centres (k, 3) and radii (k,) in the shape frame."""
    from scipy.optimize import minimize

    plane_depth, SoftDepth, GridObjective, greedy_cover = _kernels()
    mid, L, N, o, Nq, oq, blo, bhi = _scaled_frame(shape, resolution, _GRID_OPT_RESOLUTION, free)
    grids = []
    for n, s in stages:
        t, origin, sp, X = _grid(shape, blo, bhi, n, L, mid)
        grids.append((GridObjective(t, origin, sp), float(s) * sp, t, X))
    # greedy warm start on the coarse grid: candidates = inside nodes (a seeded subset), cover = all inside nodes
    F0, h0, t0, X0 = grids[0]
    inside = X0[t0.reshape(-1) > 0]
    c, r = _warm_start(inside, n_spheres, N, o, Nq, oq, n_candidates, rng, plane_depth,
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
                v = F(np.ascontiguousarray(p[:3 * k].reshape(k, 3)), np.ascontiguousarray(p[3 * k:]), h, _GRID_ZCUT,
                      gc, gr, _GRID_ZDEEP)
                nfev[0] += 1
                return v, np.concatenate([gc.ravel(), gr])
        else:
            depth.reset(_GRID_TAU * h, _GRID_MOVE * h, _GRID_PLANE_CUT)
            p0 = c.ravel().copy()
            bounds = list(zip(np.tile(blo, k), np.tile(bhi, k)))

            def fun(p):
                cc = np.ascontiguousarray(p.reshape(k, 3))
                depth(cc, D, dD)
                v = F(cc, D, h, _GRID_ZCUT, gc, gr, _GRID_ZDEEP)
                nfev[0] += 1
                return v, (gc + gr[:, None] * dD).ravel()
        blo_, bhi_ = np.array([b[0] for b in bounds]), np.array([b[1] for b in bounds])
        if _GRID_OPTIMIZER == "scipy":
            res = minimize(fun, np.clip(p0, blo_, bhi_), jac=True, method="L-BFGS-B", bounds=bounds,
                           options={"maxiter": int(iters), "ftol": _GRID_FTOL, "gtol": 1e-9})
            x, fx, ne = res.x, float(res.fun), res.nfev
        else:
            x, fx, ne = _lbfgs_box(fun, p0, blo_, bhi_, iters, h, _GRID_FTOL)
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
        return _redundant_spheres(c, r, F, t, N, o, plane_depth, free)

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
            c2, r2 = _grid_top_up(c[keep], r[keep], k, X[tin & (cnt == 0)], X[tin], Nq, oq, plane_depth, free)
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


def _grid_top_up(c, r, n, free_pts, inside, N, o, plane_depth, free):
    """Add spheres at the deepest of the uncovered grain nodes ``free_pts`` until there are ``n`` (scaled
    coordinates); each new sphere removes the nodes it covers from ``free_pts``."""
    c = np.asarray(c, dtype=np.float64).reshape(-1, 3)
    r = np.asarray(r, dtype=np.float64)
    dep = plane_depth(N, o, np.ascontiguousarray(free_pts)) if len(free_pts) else np.zeros(0)
    cs, rs = [c], [r]
    count = len(r)
    while count < n:
        if len(free_pts) and np.max(dep) > 0:
            j = int(np.argmax(dep))
            cj, rj = free_pts[j], dep[j]
            far = np.sum((free_pts - cj) ** 2, axis=1) > rj ** 2
            free_pts, dep = free_pts[far], dep[far]
        else:  # everything coverable is covered: a small sphere at the deepest grain node (the optimiser moves it)
            dall = plane_depth(N, o, np.ascontiguousarray(inside[:4096]))
            j = int(np.argmax(dall))
            cj, rj = inside[j], 0.25 * max(dall[j], 1e-3)
        cs.append(cj[None, :])
        rs.append(np.array([rj]))
        count += 1
    c, r = np.vstack(cs), np.concatenate(rs)
    if free:
        r = np.maximum(r, 1e-3)
    return c, r

# --------------------------------------------------------------------------------------------------------------
# fast method (method="optimized", the default): the grid method's objective with column-run kernels, the whole
# L-BFGS loop compiled, separable grid indicator
# --------------------------------------------------------------------------------------------------------------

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


def _grid_indicator(shape, axes):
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


def _fast_grid(shape, blo, bhi, n, L, mid):
    """Like :func:`_grid` (same nodes), with the separable indicator: ``(t, origin, spacing, X (n, 3))``."""
    origin, sp, axes, X = _grid_nodes(blo, bhi, n)
    t = _grid_indicator(shape, [axes[a] * L + mid[a] for a in range(3)])
    return t, origin, sp, X


class _NpClumpProblem:
    """NumPy reference of :class:`morpho._clump_cy.ClumpProblem` (objective of the optimisation vector)."""

    def __init__(self, grid, depth, k, h, zcut, zdeep):
        self.F, self.depth, self.k, self.h, self.zcut, self.zdeep, self.nfev = grid, depth, int(k), h, zcut, zdeep, 0
        self.n = 3 * self.k if depth is not None else 4 * self.k

    def __call__(self, x):
        k = self.k
        x = np.asarray(x, dtype=np.float64)
        c = np.ascontiguousarray(x[:3 * k].reshape(k, 3))
        gc, gr = np.empty((k, 3)), np.empty(k)
        self.nfev += 1
        if self.depth is None:
            v = self.F(c, np.ascontiguousarray(x[3 * k:]), self.h, self.zcut, gc, gr, self.zdeep)
            return v, np.concatenate([gc.ravel(), gr])
        D, dD = np.empty(k), np.empty((k, 3))
        self.depth(c, D, dD)
        v = self.F(c, D, self.h, self.zcut, gc, gr, self.zdeep)
        return v, (gc + gr[:, None] * dD).ravel()

    def radii(self, x):
        k = self.k
        x = np.asarray(x, dtype=np.float64)
        if self.depth is None:
            return x[3 * k:].copy()
        D, dD = np.empty(k), np.empty((k, 3))
        self.depth(np.ascontiguousarray(x[:3 * k].reshape(k, 3)), D, dD)
        return D


def _np_lbfgs(problem, x0, lo, hi, maxiter, step0, ftol, m=8):
    """NumPy reference of :func:`morpho._clump_cy.lbfgs_box`: :func:`_lbfgs_box` on ``problem``."""
    return _lbfgs_box(problem, x0, lo, hi, maxiter, step0, ftol, m)


def _fast_kernels():
    """``(plane_depth, SoftDepth, FastGrid, ClumpProblem, lbfgs, greedy_cover_grid)``: compiled, or the NumPy
    references."""
    if _cy is not None:
        return _cy.plane_depth, _cy.SoftDepth, _cy.FastGrid, _cy.ClumpProblem, _cy.lbfgs_box, _cy.greedy_cover_grid
    logger.warning("morpho._clump_cy is not built (python setup.py build_ext --inplace): sphere clumps use the "
                   "NumPy reference kernels, which are much slower")
    return _np_plane_depth, _NpSoftDepth, _NpGridObjective, _NpClumpProblem, _np_lbfgs, _np_greedy_cover_grid


def _np_greedy_cover_grid(cand, rc, t, origin, spacing, n_pick, first, min_count):
    """NumPy reference of :func:`morpho._clump_cy.greedy_cover_grid`: :func:`_np_greedy_cover` on the grain nodes."""
    X = _nodes(_axes(origin, spacing, t.shape))
    return _np_greedy_cover(cand, rc, X[np.asarray(t).reshape(-1) > 0], n_pick, first, min_count)


def _fast_clump(shape, n_spheres, free, stages, maxiter, redo, resolution, n_candidates, rng):
    """The fast method (``method="optimized"``): centres (k, 3) and radii (k,) in the shape frame."""
    plane_depth, SoftDepth, Grid, Problem, lbfgs, greedy_grid = _fast_kernels()
    mid, L, N, o, Nq, oq, blo, bhi = _scaled_frame(shape, resolution, _FAST_OPT_RESOLUTION, free)
    grids = []
    for n, s in stages:
        t, origin, sp, X = _fast_grid(shape, blo, bhi, n, L, mid)
        grids.append((Grid(t, origin, sp), float(s) * sp, t, X))
    # greedy warm start on a coarse grid of its own (the optimisation grids may be finer)
    tw, ow, spw, Xw = _fast_grid(shape, blo, bhi, _FAST_WARM_POINTS, L, mid)
    c, r = _warm_start(Xw[tw.reshape(-1) > 0], n_spheres, N, o, Nq, oq, n_candidates, rng, plane_depth,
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
        P = Problem(F, depth, k, h, _GRID_ZCUT, _GRID_ZDEEP)
        x0 = np.concatenate([c[0].ravel(), c[1]]) if free else c.ravel()
        x, fx, ne = lbfgs(P, x0, xlo, xhi, int(iters), h, ftol, _FAST_MEMORY)
        cc = np.ascontiguousarray(x[:3 * k].reshape(k, 3))
        rr = P.radii(x)
        logger.debug("fast clump stage h=%.4g: %d evaluations, objective %.5f", h, ne, fx)
        return cc, rr, fx

    def state(c, r):
        return (c, r) if free else c

    def redundant(c, r, F, t):
        return _redundant_spheres(c, r, F, t, N, o, plane_depth, free)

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
            c2, r2 = _grid_top_up(c[keep], r[keep], k, X[tin & (cnt == 0)], X[tin], Nq, oq, plane_depth, free)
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


#: Default Sobol points of the optimisation stages (coarse to fine) and their smoothing widths (see _optimize).
DEFAULT_POINTS = (2 ** 12, 2 ** 14)
DEFAULT_SMOOTHING = (0.5, 0.25)
#: Greedy candidate centres and coverage points: for ``method="greedy"`` and for the optimiser's warm start.
_GREEDY_SETS = {"greedy": (2500, 16384), "optimized-sobol": (600, 2048), "optimized-grid": (_GRID_CANDIDATES, 0),
                "optimized": (_GRID_CANDIDATES, 0)}


def _stages(n_points, smoothing):
    try:
        sm = tuple(float(s) for s in smoothing)
    except TypeError:
        raise TypeError("smoothing must be a sequence of positive widths") from None
    if len(sm) == 0 or any(not np.isfinite(s) or s <= 0 for s in sm):
        raise ValueError("smoothing must be a non-empty sequence of positive widths")
    pts = (n_points,) * len(sm) if isinstance(n_points, (int, np.integer)) else tuple(n_points)
    for n in pts:
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)):
            raise TypeError(f"n_points entries must be integers, got {type(n).__name__}")
        if n < 64:
            raise ValueError(f"n_points entries must be >= 64, got {n}")
    if len(pts) != len(sm):
        raise ValueError(f"n_points must be an integer or have one entry per smoothing stage ({len(sm)}), "
                         f"got {n_points!r}")
    return tuple(zip(pts, sm))


def sphere_clump(shape, n_spheres=10, n_candidates=None, n_cover=None, resolution=24, seed=0, min_gain=1e-3,
                 method="optimized", allow_protrusion=False, n_points=None, smoothing=None, maxiter=None):
    """Clump of ``n_spheres`` spheres approximating a PSE (see the module docstring for the methods).

    Parameters
    ----------
    shape : PolySuperellipsoid
    n_spheres : int
        Number of spheres (>= 1). The optimised methods return exactly this many unless some spheres add nothing
        (then they are dropped and the reason is logged); ``method="greedy"`` stops early by ``min_gain``.
    n_candidates : int, optional
        Approximate number of greedy candidate centres inside the grain (default 2500 for ``method="greedy"``,
        600 for the warm start of the optimised methods).
    n_cover : int, optional
        Approximate number of greedy coverage points inside the grain (default 16384 for ``"greedy"``, 2048 for
        the warm start of ``"optimized-sobol"``; ``"optimized"`` and ``"optimized-grid"`` cover the inside nodes
        of a coarse grid and ignore it).
    resolution : int
        Mesh resolution of the inner polytope (``12 resolution^2`` faces) that bounds the inscribed radii.
    seed : int or None
        Seed of all random choices (the result is deterministic for a given seed).
    min_gain : float
        Greedy only: stop early when the best new sphere would cover less than this fraction of the grain volume.
    method : {"optimized", "optimized-grid", "optimized-sobol", "greedy"}
        ``"optimized"`` (default, the fast method): the greedy set refined by minimising the smoothed
        symmetric-difference volume on a fine regular grid, objective and L-BFGS loop compiled.
        ``"optimized-grid"``: the previous default (the same objective on a coarse then a fine grid, the L-BFGS loop
        in Python; 3-5 times slower at about the same IoU, kept for comparison). ``"optimized-sobol"``: the
        optimiser before it (scrambled-Sobol sets with KD-tree pair lists and trust-box L-BFGS-B runs, 10-100 times
        slower still). ``"greedy"``: the greedy inscribed set alone.
    allow_protrusion : bool
        Optimised methods only. ``False`` (default): every sphere stays inscribed in the grain (union volume below
        the PSE volume). ``True``: free radii, spheres may stick out of the grain where that lowers the symmetric
        difference: a clearly higher IoU and a union volume error near zero, but the protrusion is not bounded
        (a few % of the equivalent diameter from 20 spheres up, much more with 1-10 spheres on flat grains; see
        :func:`clump_protrusion` and ``benchmarks/clump.md``).
    n_points : int or sequence of int, optional
        Optimised methods: points of the objective per stage, one per ``smoothing`` entry (an integer: the same
        count for every stage). ``"optimized"``: grid nodes in the box, default ``(2**14,)``, ``(2**15,)`` with
        free radii (:data:`FAST_DEFAULTS`); ``"optimized-grid"``: default ``(2**12, 2**14)``, ``(2**12, 2**15)``
        with free radii (:data:`GRID_DEFAULTS`); ``"optimized-sobol"``: Sobol points rounded up to powers of two,
        default ``(2**12, 2**14)``.
    smoothing : sequence of float, optional
        Optimised methods: smoothing widths of the successive stages, in units of the stage's point spacing
        (default ``(0.25,)`` for ``"optimized"``, ``(0.5, 0.25)`` for the others).
    maxiter : int or sequence of int, optional
        Optimised methods: L-BFGS iterations per stage (``"optimized"``: default 60 up to 24 spheres, else 40, 32
        with free radii; the re-run after moving redundant spheres gets at most 20, 15 or 8 of them;
        ``"optimized-grid"``: default ``(40, 20)``, ``(30, 40)`` with free radii) or per trust-box run
        (``"optimized-sobol"``, an integer, default 40).

    Returns
    -------
    SphereClump
        In the shape's geometric frame.

    Raises
    ------
    TypeError
        If ``shape`` is not a PSE, ``n_spheres`` is not an integer or ``allow_protrusion`` is not a bool.
    ValueError
        If ``n_spheres < 1``, ``method`` is unknown or the stage settings are invalid.
    """
    _check_inputs(shape, n_spheres, method)
    if not isinstance(allow_protrusion, (bool, np.bool_)):
        raise TypeError(f"allow_protrusion must be a bool, got {type(allow_protrusion).__name__}")
    free = bool(allow_protrusion)
    fast = method == "optimized"
    grid = fast or method == "optimized-grid"
    gdef = (FAST_DEFAULTS if fast else GRID_DEFAULTS)["free" if free else "inscribed"]
    if n_points is None:
        n_points = gdef["n_points"] if grid else DEFAULT_POINTS
    if smoothing is None:
        smoothing = gdef["smoothing"] if grid else DEFAULT_SMOOTHING
    stages = _stages(n_points, smoothing)
    few = fast and n_spheres <= _FAST_FEW
    if maxiter is None:
        maxiter = gdef["maxiter_few" if few else "maxiter"] if grid else 40
    if grid:
        iters = (maxiter,) * len(stages) if isinstance(maxiter, (int, np.integer)) else tuple(maxiter)
        if len(iters) != len(stages) or any(isinstance(m, bool) or not isinstance(m, (int, np.integer)) or m < 1
                                            for m in iters):
            raise ValueError(f"maxiter must be a positive integer or one per stage ({len(stages)}), got {maxiter!r}")
    elif isinstance(maxiter, bool) or not isinstance(maxiter, (int, np.integer)) or maxiter < 1:
        raise ValueError(f"maxiter must be a positive integer for method {method!r}, got {maxiter!r}")
    nc_default, ncov_default = _GREEDY_SETS[method]
    n_candidates = nc_default if n_candidates is None else int(n_candidates)
    n_cover = ncov_default if n_cover is None else int(n_cover)
    if n_candidates < 1 or (n_cover < 1 and not grid):
        raise ValueError("n_candidates and n_cover must be positive")
    rng_greedy, rng_opt = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
    if fast:
        redo = tuple(min(int(m), int(gdef["redo_few" if few else "redo"])) for m in iters)
        with _single_thread_blas():
            c, r = _fast_clump(shape, int(n_spheres), free, stages, iters, redo, resolution, n_candidates,
                               rng_greedy)
        return SphereClump(c, r)
    if grid:
        with _single_thread_blas():
            c, r = _grid_clump(shape, int(n_spheres), free, stages, iters, resolution, n_candidates, rng_greedy)
        return SphereClump(c, r)
    if method == "greedy":
        # the historical stream (seed -> default_rng) keeps greedy clumps identical to earlier versions
        rng_greedy = np.random.default_rng(seed)
    poly = _Polytope(shape, resolution)
    greedy_gain = min_gain if method == "greedy" else 0.0
    c, r = _greedy(shape, n_spheres, poly, n_candidates, n_cover, rng_greedy, greedy_gain)
    if method == "greedy" or (n_spheres == 1 and not free):
        return SphereClump(c, r)  # one inscribed sphere: the largest one is already optimal
    with _single_thread_blas():
        c, r = _optimize(shape, c, r, poly, int(n_spheres), free, stages, maxiter, rng_opt)
    return SphereClump(c, r)


def clump_protrusion(shape, clump, resolution=48):
    """How far each sphere sticks out of the (convex) PSE.

    For a convex body ``K`` with support function ``h_K``, the largest distance of a point of the sphere
    ``(c, r)`` outside ``K`` is ``max(0, r - min_n (h_K(n) - n . c))``. The minimum runs over the exact outward
    normals ``n`` at the vertices of a ``shape.mesh(resolution)`` (graded towards the edges), where
    ``h_K(n) = n . s`` for the surface vertex ``s``; sampling the normals can only miss a little protrusion (a
    lower bound that converges with ``resolution``).

    Parameters
    ----------
    shape : PolySuperellipsoid
    clump : SphereClump
        In the shape's geometric frame.
    resolution : int
        Mesh resolution that samples the normals.

    Returns
    -------
    (k,) float
        Protrusion of each sphere (0 for inscribed spheres), in the units of the shape.
    """
    if not isinstance(clump, SphereClump):
        raise TypeError(f"clump must be a SphereClump, got {type(clump).__name__}")
    v = np.asarray(shape.mesh(int(resolution)).vertices, dtype=np.float64)
    v = v[np.any(v != 0.0, axis=1)]
    n = shape.surface_normal(v)
    hs = np.einsum("ij,ij->i", n, v)
    out = np.empty(len(clump))
    for s in range(0, len(clump), 64):
        c = clump.centers[s:s + 64]
        out[s:s + 64] = clump.radii[s:s + 64] - np.min(hs[None, :] - c @ n.T, axis=1)
    return np.maximum(out, 0.0)


def clump_quality(shape, clump, n_points=2 ** 17, seed=0):
    """Volume error, IoU and protrusion of a clump against its PSE (scrambled-Sobol QMC in the common box).

    Parameters
    ----------
    shape : PolySuperellipsoid
    clump : SphereClump
        In the shape's geometric frame.
    n_points : int
        Number of QMC points (rounded up to a power of two).
    seed : int or None
        Seed of the Sobol scrambling; use a seed the clump was not built with for an independent check
        (:func:`sphere_clump` derives its own point sets from its seed, never this stream).

    Returns
    -------
    dict
        ``n_spheres``, ``clump_volume`` (QMC volume of the union), ``volume_error`` (relative, union vs exact PSE
        volume), ``sum_volume_error`` (relative, sum of sphere volumes vs PSE), ``iou``, ``max_protrusion``
        (largest distance of a sphere point outside the PSE, :func:`clump_protrusion`) and
        ``max_protrusion_rel`` (the same over the PSE's equivalent diameter).
    """
    lo, hi = shape.aabb
    lo = np.minimum(lo, (clump.centers - clump.radii[:, None]).min(axis=0))
    hi = np.maximum(hi, (clump.centers + clump.radii[:, None]).max(axis=0))
    rng = np.random.default_rng(seed)
    x = _sobol(int(n_points), lo, hi, rng)
    a = shape.contains(x)
    b = clump.contains(x)
    box = float(np.prod(hi - lo))
    vb = box * b.mean()
    v = shape.volume
    union = np.count_nonzero(a | b)
    prot = float(np.max(clump_protrusion(shape, clump)))
    return {"n_spheres": len(clump), "clump_volume": vb, "volume_error": (vb - v) / v,
            "sum_volume_error": (clump.sum_of_sphere_volumes - v) / v,
            "iou": float(np.count_nonzero(a & b) / union) if union else 0.0,
            "max_protrusion": prot, "max_protrusion_rel": prot / shape.equivalent_diameter}


def _clump_task(shape, n_spheres, seed, kwargs):
    """Worker entry point of :func:`clump_library` (module level, so that it pickles)."""
    c = sphere_clump(shape, n_spheres=n_spheres, seed=seed, **kwargs)
    return c.centers, c.radii


def _check_workers(workers):
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)):
        raise TypeError(f"workers must be an integer, got {type(workers).__name__}")
    if workers < 0:
        raise ValueError(f"workers must be >= 0 (0 = one per CPU core), got {workers}")
    import os

    return int(workers) if workers > 0 else max(1, os.cpu_count() or 1)


def clump_shapes(shapes, n_spheres=10, seed=0, workers=1, progress=False, **kwargs):
    """Clumps of many shapes, each unique shape computed once, optionally in worker processes.

    Parameters
    ----------
    shapes : sequence of PolySuperellipsoid
    n_spheres : int
    seed : int or None
        Seed of every clump; a clump depends only on its shape, ``n_spheres``, ``seed`` and ``kwargs``, never on
        ``workers`` or on the other shapes, so results are identical for any worker count.
    workers : int
        Worker processes (``1``: compute in this process; ``0``: one per CPU core). Identical shapes (equal
        parameters) are computed once and shared.
    progress : bool
        Show a tqdm progress bar (on stderr) over the unique shapes.
    **kwargs
        Passed to :func:`sphere_clump` (``method``, ``allow_protrusion``, ...).

    Returns
    -------
    list of SphereClump
        One per input shape, in order, in the shape frames.

    Raises
    ------
    TypeError, ValueError
        For bad ``workers``/``progress`` or bad clump settings (checked before any work starts).
    """
    shapes = list(shapes)
    workers = _check_workers(workers)
    if not isinstance(progress, (bool, np.bool_)):
        raise TypeError(f"progress must be a bool, got {type(progress).__name__}")
    for s in shapes:
        if not hasattr(s, "inside_outside") or not hasattr(s, "aabb"):
            raise TypeError(f"shapes must be PolySuperellipsoids, got {type(s).__name__}")
    if not shapes:
        return []
    # validate the settings once, cheaply, in this process (a worker error would surface late)
    _check_inputs(shapes[0], n_spheres, kwargs.get("method", "optimized"))
    if "allow_protrusion" in kwargs and not isinstance(kwargs["allow_protrusion"], (bool, np.bool_)):
        raise TypeError(f"allow_protrusion must be a bool, got {type(kwargs['allow_protrusion']).__name__}")
    unique = {}
    for s in shapes:
        unique.setdefault(s, len(unique))
    order = list(unique)
    if len(order) < len(shapes):
        logger.info("clumps: %d grains, %d unique shapes computed", len(shapes), len(order))
    from tqdm.auto import tqdm

    results = [None] * len(order)
    bar = tqdm(total=len(order), desc=f"sphere clumps ({n_spheres} spheres)", unit="grain", disable=not progress,
               leave=False)
    try:
        nproc = min(workers, len(order))
        if nproc <= 1:
            for j, s in enumerate(order):
                results[j] = _clump_task(s, n_spheres, seed, kwargs)
                bar.update(1)
        else:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor, as_completed

            # fork where available (Linux): no re-import of the caller's main module, cheap start; the workers
            # only run numpy/scipy code. Elsewhere the platform default (spawn).
            methods = multiprocessing.get_all_start_methods()
            ctx = multiprocessing.get_context("fork" if sys.platform.startswith("linux") and "fork" in methods
                                              else None)
            with ProcessPoolExecutor(max_workers=nproc, mp_context=ctx) as ex:
                futures = {ex.submit(_clump_task, s, n_spheres, seed, kwargs): j for j, s in enumerate(order)}
                for fut in as_completed(futures):
                    results[futures[fut]] = fut.result()
                    bar.update(1)
    finally:
        bar.close()
    clumps = [SphereClump(*res) for res in results]
    return [clumps[unique[s]] for s in shapes]  # identical shapes share one (read-only by convention) clump


def clump_library(library, n_spheres=10, seed=0, workers=1, progress=False, **kwargs):
    """Clumps (list of :class:`SphereClump`, shape frames) of every grain of a :class:`morpho.library.GrainLibrary`.

    Parameters
    ----------
    library : GrainLibrary
    n_spheres : int
    seed : int or None
    workers : int
        Worker processes (see :func:`clump_shapes`; results do not depend on it).
    progress : bool
        Show a tqdm progress bar.
    **kwargs
        Passed to :func:`sphere_clump` (``method``, ``allow_protrusion``, ...).

    Returns
    -------
    list of SphereClump
    """
    return clump_shapes(library.shapes, n_spheres=n_spheres, seed=seed, workers=workers, progress=progress, **kwargs)
