"""Input validation shared by the public functions of :mod:`morpho`."""
import math
import numbers

import numpy as np

__all__ = ["as_points", "as_directions", "check_eps", "check_radii", "check_positive", "check_real", "check_int"]


def as_points(points, name="points", min_points=0, allow_empty=True):
    """Return ``points`` as a C-contiguous ``(n, 3)`` float64 array, rejecting NaN/inf and bad shapes.

    Parameters
    ----------
    points : (n, 3) or (3,) array_like
        Coordinates. A single point ``(3,)`` is accepted and returned as ``(1, 3)``.
    name : str
        Name used in error messages.
    min_points : int
        Minimum number of rows.
    allow_empty : bool
        Whether zero rows are accepted.

    Returns
    -------
    (n, 3) float ndarray
    """
    if isinstance(points, (str, bytes)):
        raise TypeError(f"{name} must be an array of shape (n, 3), got a string")
    try:
        arr = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be numeric with shape (n, 3): {exc}") from None
    if arr.ndim == 1 and arr.shape[0] == 3:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (n, 3), got {arr.shape}")
    if arr.shape[0] == 0 and not allow_empty:
        raise ValueError(f"{name} is empty")
    if arr.shape[0] < min_points:
        raise ValueError(f"{name} has {arr.shape[0]} rows, at least {min_points} are needed")
    if not np.all(np.isfinite(arr)):
        bad = int(np.count_nonzero(~np.isfinite(arr).all(axis=1)))
        raise ValueError(f"{name} contains {bad} row(s) with NaN or infinite coordinates")
    return np.ascontiguousarray(arr)


def as_directions(directions, name="directions"):
    """Like :func:`as_points`, and also reject zero vectors."""
    arr = as_points(directions, name=name)
    zero = ~np.any(arr != 0.0, axis=1)
    if np.any(zero):
        raise ValueError(f"{name} contains {int(zero.sum())} zero vector(s); a direction must be non-zero")
    return arr


def check_positive(value, name):
    """Return ``value`` as a finite positive float or raise ``ValueError``/``TypeError``."""
    if isinstance(value, bool) or not isinstance(value, (numbers.Real, np.floating, np.integer)):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__}")
    try:
        v = float(value)
    except OverflowError:  # an integer beyond the float range
        raise ValueError(f"{name} must be finite and > 0, got {value!r:.60}") from None
    if not np.isfinite(v) or v <= 0.0:
        raise ValueError(f"{name} must be finite and > 0, got {value!r}")
    return v


def check_eps(value, name):
    """Return ``value`` as a float in the open interval (0, 2) or raise."""
    if isinstance(value, bool) or not isinstance(value, (numbers.Real, np.floating, np.integer)):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__}")
    try:
        v = float(value)
    except OverflowError:  # an integer beyond the float range
        v = float("inf")
    if not np.isfinite(v) or not (0.0 < v < 2.0):
        raise ValueError(f"{name} must lie in the open interval (0, 2) for a convex shape, got {value!r}")
    return v


def check_radii(radii):
    """Return the six half-axes ``(rx+, rx-, ry+, ry-, rz+, rz-)`` as a tuple of positive floats."""
    if isinstance(radii, (str, bytes)):
        raise TypeError("radii must be six numbers (rx+, rx-, ry+, ry-, rz+, rz-)")
    try:
        arr = np.asarray(radii, dtype=np.float64)
    except OverflowError:  # an integer beyond the float range
        raise ValueError(f"radii must be finite, got {radii!r:.120}") from None
    except (TypeError, ValueError):
        raise TypeError("radii must be six numbers (rx+, rx-, ry+, ry-, rz+, rz-)") from None
    if arr.shape != (6,):
        raise ValueError(f"radii must have six entries (rx+, rx-, ry+, ry-, rz+, rz-), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"radii must be finite, got {arr.tolist()}")
    if np.any(arr <= 0.0):
        names = ["rx+", "rx-", "ry+", "ry-", "rz+", "rz-"]
        bad = [f"{n}={v!r}" for n, v in zip(names, arr.tolist()) if v <= 0.0]
        raise ValueError(f"radii must be > 0, got {', '.join(bad)}")
    return tuple(float(r) for r in arr)


def check_real(value, name, lo=None, hi=None, lo_open=False, hi_open=False, allow_inf=False, allow_none=False):
    """Return ``value`` as a float within the given bounds or raise ``TypeError``/``ValueError`` naming ``name``.

    Parameters
    ----------
    value : real number or None
    name : str
        Name used in error messages.
    lo, hi : float, optional
        Bounds (None: unbounded on that side).
    lo_open, hi_open : bool
        Whether the bound itself is excluded (``> lo`` instead of ``>= lo``; ``< hi`` instead of ``<= hi``).
    allow_inf : bool
        Whether ``inf`` (and ``-inf``) is accepted (NaN never is).
    allow_none : bool
        Whether ``None`` is accepted (returned as None); otherwise None is "required".

    Returns
    -------
    float or None
    """
    if value is None:
        if allow_none:
            return None
        raise ValueError(f"{name} is required")
    if isinstance(value, bool) or not isinstance(value, (numbers.Real, np.floating, np.integer)):
        raise TypeError(f"{name} must be a number, got {type(value).__name__}")
    try:
        v = float(value)
    except OverflowError:  # an integer beyond the float range
        raise ValueError(f"{name} must be finite, got {value!r:.60}") from None
    if math.isnan(v) or (math.isinf(v) and not allow_inf):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if lo is not None and (v <= lo if lo_open else v < lo):
        raise ValueError(f"{name} must be {'>' if lo_open else '>='} {lo}, got {value!r}")
    if hi is not None and (v >= hi if hi_open else v > hi):
        raise ValueError(f"{name} must be {'<' if hi_open else '<='} {hi}, got {value!r}")
    return v


def check_int(value, name, lo=None, hi=None):
    """Return ``value`` as an int in ``[lo, hi]`` or raise ``TypeError`` (not an integer; bools are refused) /
    ``ValueError`` (out of range) naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, (numbers.Integral, np.integer)):
        raise TypeError(f"{name} must be an integer, got {value!r}")
    v = int(value)
    if lo is not None and v < lo:
        raise ValueError(f"{name} must be >= {lo}, got {v}")
    if hi is not None and v > hi:
        raise ValueError(f"{name} must be <= {hi}, got {v}")
    return v
