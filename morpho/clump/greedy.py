"""Greedy maximum coverage with inscribed spheres (``method="greedy"``): the set of
:func:`morpho.clump.coverage.greedy_spheres` alone (see that module for the algorithm)."""
import numpy as np

from . import _common
from .coverage import greedy_spheres
from .registry import ClumpMethod, register_method

__all__ = ["build"]

#: Greedy candidate centres and coverage points of ``method="greedy"``.
GREEDY_SETS = (2500, 16384)


def build(shape, n_spheres, *, free, seed, n_candidates, n_cover, resolution, min_gain, n_points, smoothing, maxiter):
    """The ``"greedy"`` entry of the method registry (:mod:`morpho.clump.registry`); ``free`` is ignored (greedy
    spheres are inscribed), the optimiser settings are checked as for ``"optimized-sobol"``."""
    _common.stages(n_points, smoothing)
    _common.run_iterations(40 if maxiter is None else maxiter, "greedy")
    n_candidates, n_cover = _common.point_counts(n_candidates, n_cover, GREEDY_SETS, grid=False)
    # the historical stream (seed -> default_rng) keeps greedy clumps identical to earlier versions
    rng = np.random.default_rng(seed)
    poly = _common.Polytope(shape, resolution)
    return greedy_spheres(shape, n_spheres, poly, n_candidates, n_cover, rng, min_gain)


register_method(ClumpMethod("greedy", build, "greedy maximum coverage with inscribed spheres"))
