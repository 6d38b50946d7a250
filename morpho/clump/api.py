"""The entry point of the clump methods: :func:`sphere_clump` checks the shape and the common settings and hands
the rest to the registered method (:mod:`morpho.clump.registry`)."""
import numpy as np

from . import _common, registry
from .spheres import SphereClump

__all__ = ["sphere_clump"]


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
    _common.check_inputs(shape, n_spheres, method)
    if not isinstance(allow_protrusion, (bool, np.bool_)):
        raise TypeError(f"allow_protrusion must be a bool, got {type(allow_protrusion).__name__}")
    c, r = registry.get_method(method).build(
        shape, n_spheres, free=bool(allow_protrusion), seed=seed, n_candidates=n_candidates, n_cover=n_cover,
        resolution=resolution, min_gain=min_gain, n_points=n_points, smoothing=smoothing, maxiter=maxiter)
    return SphereClump(c, r)
