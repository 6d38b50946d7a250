"""Validated NumPy-facing wrappers of the compiled PSE geometry kernels (:mod:`dem._geometry`).

The NumPy reference implementation is :mod:`morpho.geometry`; the tests check these kernels against it.
"""
import numpy as np

from morpho.validate import as_directions

from . import _geometry
from ._validate import as_points, as_quaternions, as_shapes

__all__ = ["support", "support_world", "log_inside_outside", "surface_normal", "radial_distance"]


def _shapes_for(shapes, n):
    s = as_shapes(shapes)
    if len(s) not in (1, n):
        raise ValueError(f"shapes has {len(s)} rows, expected 1 or {n}")
    return s


def support(shapes, directions):
    """Shape-frame support points (n, 3) of ``shapes`` (1 or n rows of 8) in non-zero ``directions`` (n, 3)."""
    d = as_directions(directions)
    s = _shapes_for(shapes, len(d))
    out = np.empty_like(d)
    _geometry.support_batch(s, d, out)
    return out


def support_world(shapes, positions, quaternions, directions):
    """World support points (n, 3) of posed shapes: ``pos + R(q) S(R(q)^T n)``."""
    d = as_directions(directions)
    n = len(d)
    s = as_shapes(shapes, n)
    p = as_points(positions, name="positions")
    if len(p) == 1 and n != 1:
        p = np.repeat(p, n, axis=0)
    if len(p) != n:
        raise ValueError(f"positions has {len(p)} rows, expected {n}")
    q = as_quaternions(quaternions, n)
    out = np.empty_like(d)
    _geometry.support_world_batch(s, np.ascontiguousarray(p), q, d, out)
    return out


def log_inside_outside(shapes, points):
    """``log F`` (n,) of shape-frame points; finite everywhere except ``-inf`` at the origin."""
    p = as_points(points)
    s = _shapes_for(shapes, len(p))
    out = np.empty(len(p))
    _geometry.log_io_batch(s, p, out)
    return out


def surface_normal(shapes, points):
    """Unit gradient normals (n, 3) of shape-frame points (the origin is rejected)."""
    p = as_points(points)
    if np.any(~np.any(p != 0.0, axis=1)):
        raise ValueError("surface_normal is undefined at the origin of the shape frame")
    s = _shapes_for(shapes, len(p))
    out = np.empty_like(p)
    _geometry.normal_batch(s, p, out)
    return out


def radial_distance(shapes, points):
    """Signed distance (n,) to the surface along the ray from the origin (negative inside)."""
    p = as_points(points)
    s = _shapes_for(shapes, len(p))
    out = np.empty(len(p))
    _geometry.radial_batch(s, p, out)
    return out
