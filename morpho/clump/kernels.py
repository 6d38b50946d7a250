"""The clump kernels in use: the compiled ones of :mod:`morpho._clump_cy` (``setup.py`` builds ``morpho/*.pyx``)
or, without the build, their NumPy references (:mod:`morpho.clump.reference`, much slower; a warning says so).
"""
import logging

from . import reference

try:  # the compiled kernels; NumPy references otherwise
    from .. import _clump_cy as compiled
except ImportError:  # pragma: no cover - exercised only without the build
    compiled = None

logger = logging.getLogger(__name__)

__all__ = ["grid_kernels", "fast_kernels"]  # and ``compiled``: the module morpho._clump_cy, or None


def grid_kernels():
    """``(plane_depth, SoftDepth, GridObjective, greedy_cover)`` of the grid method: compiled, or the NumPy
    references."""
    if compiled is not None:
        return compiled.plane_depth, compiled.SoftDepth, compiled.GridObjective, compiled.greedy_cover
    logger.warning("morpho._clump_cy is not built (python setup.py build_ext --inplace): sphere clumps use the "
                   "NumPy reference kernels, which are much slower")
    return reference.plane_depth, reference.SoftDepth, reference.GridObjective, reference.greedy_cover


def fast_kernels():
    """``(plane_depth, SoftDepth, FastGrid, ClumpProblem, lbfgs, greedy_cover_grid)`` of the fast method: compiled,
    or the NumPy references."""
    if compiled is not None:
        return (compiled.plane_depth, compiled.SoftDepth, compiled.FastGrid, compiled.ClumpProblem,
                compiled.lbfgs_box, compiled.greedy_cover_grid)
    logger.warning("morpho._clump_cy is not built (python setup.py build_ext --inplace): sphere clumps use the "
                   "NumPy reference kernels, which are much slower")
    return (reference.plane_depth, reference.SoftDepth, reference.GridObjective, reference.ClumpProblem,
            reference.lbfgs, reference.greedy_cover_grid)
