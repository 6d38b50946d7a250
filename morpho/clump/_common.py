"""Parts shared by the clump methods (package-private; imported as a module: ``from . import _common``).

Input checks, scrambled-Sobol point sets, the inner mesh polytope and its depth, hard union counts, the
single-threaded BLAS block of the optimisers and the parsing of the per-stage settings (``n_points``,
``smoothing``, ``maxiter``, the greedy set sizes, the seeded random streams).
"""
import contextlib
import ctypes

import numpy as np

from . import registry

#: Default Sobol points of the optimisation stages (coarse to fine) and their smoothing widths (see
#: :func:`morpho.clump.sobol.optimize`); also the stage settings the greedy method checks.
DEFAULT_POINTS = (2 ** 12, 2 ** 14)
DEFAULT_SMOOTHING = (0.5, 0.25)


def sobol(n, lo, hi, rng):
    from scipy.stats import qmc

    m = int(np.ceil(np.log2(max(n, 2))))
    u = qmc.Sobol(d=3, scramble=True, seed=rng).random_base2(m)
    return lo + u * (hi - lo)


def check_inputs(shape, n_spheres, method):
    if not hasattr(shape, "inside_outside") or not hasattr(shape, "aabb"):
        raise TypeError(f"shape must be a PolySuperellipsoid, got {type(shape).__name__}")
    if isinstance(n_spheres, bool) or not isinstance(n_spheres, (int, np.integer)):
        raise TypeError(f"n_spheres must be an integer, got {type(n_spheres).__name__}")
    if n_spheres < 1:
        raise ValueError(f"n_spheres must be a positive integer, got {n_spheres!r}")
    registry.get_method(method)


class Polytope:
    """Face planes ``n_f . x <= d_f`` of the inner mesh polytope and its depth ``min_f (d_f - n_f . x)``."""

    def __init__(self, shape, resolution):
        mesh = shape.mesh(int(resolution))
        self.normals = np.asarray(mesh.face_normals, dtype=np.float64)
        self.offsets = np.einsum("ij,ij->i", self.normals, np.asarray(mesh.triangles_center, dtype=np.float64))

    def scaled(self, mid, scale):
        """The same polytope in the coordinates ``(x - mid) / scale``."""
        out = Polytope.__new__(Polytope)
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


_BLAS_CONTROLS = {}


def blas_thread_controls():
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
def single_thread_blas():
    """Best-effort: run the block with one OpenBLAS thread (numpy's and scipy's copies), then restore.

    L-BFGS-B calls BLAS on short vectors thousands of times; on a loaded machine idle-spinning OpenBLAS worker
    threads made the optimisation 2-8 times slower. Only Linux (``/proc/self/maps``) and OpenBLAS builds are
    handled; elsewhere this does nothing.
    """
    restore = []
    for get, put in blas_thread_controls():
        n = int(get())
        put(1)
        restore.append((put, n))
    try:
        yield
    finally:
        for put, n in restore:
            put(n)


def union_counts(X, c, r):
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


def stages(n_points, smoothing, defaults=None):
    """The (points, smoothing width) pairs of the optimisation stages, checked; ``n_points`` / ``smoothing`` left
    None take ``defaults["n_points"]`` / ``defaults["smoothing"]`` (default: :data:`DEFAULT_POINTS`,
    :data:`DEFAULT_SMOOTHING`)."""
    if n_points is None:
        n_points = DEFAULT_POINTS if defaults is None else defaults["n_points"]
    if smoothing is None:
        smoothing = DEFAULT_SMOOTHING if defaults is None else defaults["smoothing"]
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


def stage_iterations(maxiter, stages):
    """L-BFGS iterations per stage of the grid methods: ``maxiter`` (an integer: every stage) as a tuple."""
    iters = (maxiter,) * len(stages) if isinstance(maxiter, (int, np.integer)) else tuple(maxiter)
    if len(iters) != len(stages) or any(isinstance(m, bool) or not isinstance(m, (int, np.integer)) or m < 1
                                        for m in iters):
        raise ValueError(f"maxiter must be a positive integer or one per stage ({len(stages)}), got {maxiter!r}")
    return iters


def run_iterations(maxiter, method):
    """L-BFGS-B iterations per trust-box run of the Sobol optimiser (checked for the greedy method too)."""
    if isinstance(maxiter, bool) or not isinstance(maxiter, (int, np.integer)) or maxiter < 1:
        raise ValueError(f"maxiter must be a positive integer for method {method!r}, got {maxiter!r}")
    return maxiter


def point_counts(n_candidates, n_cover, defaults, grid):
    """Greedy candidate centres and coverage points (``defaults`` when None); ``grid`` methods cover grid nodes and
    ignore ``n_cover``."""
    nc_default, ncov_default = defaults
    n_candidates = nc_default if n_candidates is None else int(n_candidates)
    n_cover = ncov_default if n_cover is None else int(n_cover)
    if n_candidates < 1 or (n_cover < 1 and not grid):
        raise ValueError("n_candidates and n_cover must be positive")
    return n_candidates, n_cover


def seeded_streams(seed):
    """The two random streams of a clump (greedy warm start, optimiser) spawned from ``seed``."""
    return tuple(np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
