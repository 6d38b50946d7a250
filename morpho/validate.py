"""Input validation (public interface) shared by :mod:`morpho` and the packages built on it (``dem``).

Re-exports the checks of :mod:`morpho._validate`; each raises a ``ValueError``/``TypeError`` naming the argument:

* :func:`as_points` -- ``(n, 3)`` C-contiguous float64 points, finite;
* :func:`as_directions` -- ``(n, 3)`` finite, non-zero directions;
* :func:`check_positive`, :func:`check_eps`, :func:`check_radii` -- scalar and shape-parameter checks;
* :func:`check_real`, :func:`check_int` -- a number (or an integer) within optional bounds.
"""
from ._validate import as_directions, as_points, check_eps, check_int, check_positive, check_radii, check_real

__all__ = ["as_points", "as_directions", "check_eps", "check_radii", "check_positive", "check_real", "check_int"]
