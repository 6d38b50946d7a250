"""Small checks and quaternion helpers shared by the simulation's collections (a neutral module: it imports none
of them).

* :func:`vec`, :func:`rows` -- a finite 3-vector (or ``n``-vector) and an ``(n, width)`` block of rows, checked
  (TypeError for non-numbers, ValueError naming the argument for a wrong shape or a non-finite value);
* :func:`shape_row`, :func:`is_sphere` -- a grain's (8,) shape row and the sphere test of shape rows;
* :func:`qmul`, :func:`conj`, :func:`rotate` -- quaternion product, conjugate and rotation (w, x, y, z);
* :func:`atomic_savez` -- an ``.npz`` written atomically.
"""
import math

import numpy as np

from morpho.atomic import atomic_open
from morpho.transforms import quaternion_multiply
from morpho.transforms import rotate as _morpho_rotate

from ._validate import as_shapes

__all__ = ["vec", "rows", "qmul", "conj", "rotate", "shape_row", "is_sphere", "atomic_savez", "positive_number"]


def vec(v, name, n=3):
    """``v`` as a finite float (n,) array (TypeError / ValueError naming ``name`` otherwise)."""
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a numeric {n}-vector") from None
    if a.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite")
    return a


def rows(v, name, n, width=3):
    """``v`` as a finite C-contiguous (n, width) float array; one (width,) row is repeated ``n`` times."""
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be numeric ({n}, {width})") from None
    if a.ndim == 1 and a.shape == (width,):
        a = np.repeat(a[None, :], n, axis=0)
    if a.shape != (n, width):
        raise ValueError(f"{name} must have shape ({n}, {width}), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contain NaN or infinite values")
    return np.ascontiguousarray(a)


def positive_number(value, name):
    """``value`` as a float, finite and > 0 (ValueError naming ``name`` otherwise; booleans refused)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) or not (
            math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


def qmul(a, b):
    """Quaternion product ``a b`` (w, x, y, z; broadcast over rows)."""
    return quaternion_multiply(a, b)


def conj(q):
    """Conjugate quaternion(s) (a copy)."""
    q = np.array(q, dtype=np.float64, copy=True)
    q[..., 1:] *= -1.0
    return q


def rotate(q, v):
    """``v`` rotated by the unit quaternion(s) ``q``."""
    return _morpho_rotate(q, v)


def shape_row(shape):
    """(8,) row of a PolySuperellipsoid, a sphere radius or an 8-vector."""
    if hasattr(shape, "params"):
        return np.asarray(shape.params, dtype=np.float64).copy()
    if isinstance(shape, (int, float, np.integer, np.floating)) and not isinstance(shape, bool):
        r = float(shape)
        if not math.isfinite(r) or r <= 0:
            raise ValueError(f"sphere radius must be finite and > 0, got {shape!r}")
        return np.array([r, r, r, r, r, r, 1.0, 1.0])
    out = as_shapes(shape)
    if len(out) != 1:
        raise ValueError("shape must be one PolySuperellipsoid, one radius or one row of 8 parameters")
    return out[0].copy()


def is_sphere(shape_rows):
    """(n,) bool: the rows with six equal radii and eps1 = eps2 = 1."""
    r = np.atleast_2d(shape_rows)
    return np.all(r[:, :6] == r[:, :1], axis=1) & (r[:, 6] == 1.0) & (r[:, 7] == 1.0)


def atomic_savez(path, **arrays):
    """``np.savez`` to ``path`` atomically (a complete file or none)."""
    # write through an open file so that np.savez never appends ".npz" to the temporary name
    with atomic_open(path, "wb") as fh:
        np.savez(fh, **arrays)
