"""Narrow-phase contact detection between poly-superellipsoid grains, walls and facets (validated wrappers).

The kernels live in :mod:`dem._contact` (Cython, ``nogil``; the DEM engine calls them directly through
``dem/_contact.pxd``); :mod:`dem._contact_ref` is a NumPy/Python reference implementation of the same algorithm used
as the test oracle.

Conventions: shape rows ``(rx+, rx-, ry+, ry-, rz+, rz-, eps1, eps2)``; positions are the world positions of the
geometric centres (octant origins); quaternions ``(w, x, y, z)`` rotate shape-frame vectors into the world; the
contact normal points from A to B; ``overlap > 0`` is a penetration depth, ``overlap <= 0`` means no contact (for
separated pairs ``-overlap`` is a proven lower bound of the gap, not necessarily the gap itself).

One *support call* is one evaluation of the Minkowski-difference support ``S_A(c) - S_B(-c)`` (one support point of
each body), the unit of the paper (Zhao & Zhao 2019, section 5.3.3).
"""
import logging
import warnings
from typing import NamedTuple

import numpy as np

from morpho.validate import as_points

from . import _contact, contact_pairs
from ._validate import as_quaternions, as_shapes

logger = logging.getLogger(__name__)

__all__ = ["METHODS", "Contacts", "detect_pairs", "detect_walls", "detect_facets", "bounding_radius",
           "default_tolerances", "method_names"]

# the constructed test and benchmark pairs moved to dem.contact_pairs; the old names stay for one release
_MOVED = ("paper_pairs", "extreme_pairs", "certain_contacts")


def __getattr__(name):
    if name in _MOVED:
        warnings.warn(f"dem.contact.{name} moved to dem.contact_pairs.{name}", DeprecationWarning, stacklevel=2)
        return getattr(contact_pairs, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

#: Names of the ``method`` codes returned by the detectors (index = code).
METHODS = tuple(_contact.METHOD_NAMES)


class Contacts(NamedTuple):
    """Result of a batched contact detection (n pairs).

    Attributes
    ----------
    overlap : (n,) float
        Penetration depth (> 0) or minus a lower bound of the gap (<= 0, no contact).
    normal : (n, 3) float
        Unit contact normal from A to B (particle to wall/facet for walls and facets).
    point_a, point_b : (n, 3) float
        World contact points on the surface of A and of B (on the plane/facet for walls and facets).
    iterations : (n,) int32
        Iterations of the path(s) that ran (LM steps, GJK iterations, descent steps).
    support_calls : (n,) int32
        Minkowski-difference support evaluations (one support point of each body).
    method : (n,) int32
        Path that decided, an index into :data:`METHODS`.
    """

    overlap: np.ndarray
    normal: np.ndarray
    point_a: np.ndarray
    point_b: np.ndarray
    iterations: np.ndarray
    support_calls: np.ndarray
    method: np.ndarray

    @property
    def contact(self):
        """(n,) bool: True where the bodies overlap."""
        return self.overlap > 0.0


def default_tolerances():
    """Default kernel tolerances, a dict with ``e_l``, ``e_m``, ``e_c``, ``max_iter``, ``gjk_max_iter``."""
    return dict(_contact.tolerance_defaults())


def method_names(codes):
    """Names (n,) of the method codes ``codes`` (n,)."""
    return np.asarray(METHODS, dtype=object)[np.asarray(codes, dtype=np.int64)]


def _tolerances(kwargs):
    tol = default_tolerances()
    unknown = set(kwargs) - set(tol)
    if unknown:
        raise TypeError(f"unknown tolerance(s) {sorted(unknown)}; expected a subset of {sorted(tol)}")
    for key, value in kwargs.items():
        if value is None:
            continue
        if key in ("max_iter", "gjk_max_iter"):
            if int(value) != value or int(value) < 1:
                raise ValueError(f"{key} must be a positive integer, got {value!r}")
            tol[key] = int(value)
        else:
            value = float(value)
            if not np.isfinite(value) or value < 0.0:
                raise ValueError(f"{key} must be a finite number >= 0, got {value!r}")
            tol[key] = value
    if not tol["e_l"] < 1.0:
        raise ValueError(f"e_l must be < 1, got {tol['e_l']}")
    return tol


def _rows(x, n, name):
    p = as_points(x, name=name)
    if len(p) == 1 and n != 1:
        p = np.repeat(p, n, axis=0)
    if len(p) != n:
        raise ValueError(f"{name} has {len(p)} rows, expected {n} (or 1)")
    return np.ascontiguousarray(p, dtype=np.float64)


def _outputs(n):
    return (np.empty(n), np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3)), np.empty(n, dtype=np.int32),
            np.empty(n, dtype=np.int32), np.empty(n, dtype=np.int32))


def _count(*arrays):
    n = 1
    for a in arrays:
        a = np.asarray(a)
        if a.ndim == 2 and len(a) != 1:
            n = len(a)
    return n


def detect_pairs(shape_a, pos_a, quat_a, shape_b, pos_b, quat_b, normal_guess=None, threads=0, **tolerances):
    """Contact between posed poly-superellipsoid pairs.

    Parameters
    ----------
    shape_a, shape_b : (n, 8) or (8,) float
        Shape rows ``(rx+, rx-, ry+, ry-, rz+, rz-, eps1, eps2)`` (a single row is broadcast).
    pos_a, pos_b : (n, 3) or (3,) float
        World positions of the geometric centres.
    quat_a, quat_b : (n, 4) or (4,) float
        Orientations (w, x, y, z), normalised here.
    normal_guess : (n, 3) float, optional
        Warm-start normals (A to B), e.g. the normals of the previous time step; rows that are zero or not finite
        start cold (from the centre-to-centre direction).
    threads : int
        0 uses OpenMP threads (when compiled with OpenMP), 1 runs serially.
    **tolerances
        ``e_l`` (collinearity), ``e_m`` (minimum LM step), ``e_c`` (acceptance, relative to the mean radius),
        ``max_iter``, ``gjk_max_iter``; see :func:`default_tolerances`.

    Returns
    -------
    Contacts

    Notes
    -----
    Coincident and nearly coincident centres: a pair whose geometric centres lie closer than the larger inscribed
    radius of the two bodies is certified in contact (the centre of one lies inside the other), whatever GJK says
    (for symmetric pairs its first two support points are opposite and it reads the origin as touching). The
    normal is then the minimiser of the penetration ``f(c) = h_A(c) + h_B(-c) - c.(pos_b - pos_a)`` found by the
    deep-overlap seed search (centre direction, principal axes and diagonals of both bodies, then a descent; with
    centres closer than 1e-6 of the pair's size the descent runs from every seed, since symmetry makes the axes
    stationary points of ``f``, saddles as often as minima): at exact coincidence the direction of the smallest
    combined extent (for two identical bodies, their smallest width), ties resolved by the fixed seed order (the
    centre direction, +x at exact coincidence, first). The overlap is the true penetration along that normal.
    Two spheres at one point separate along +x.
    """
    tol = _tolerances(tolerances)
    n = _count(shape_a, shape_b, pos_a, pos_b, quat_a, quat_b)
    sa = as_shapes(shape_a, n, name="shape_a")
    sb = as_shapes(shape_b, n, name="shape_b")
    pa = _rows(pos_a, n, "pos_a")
    pb = _rows(pos_b, n, "pos_b")
    qa = as_quaternions(quat_a, n, name="quat_a")
    qb = as_quaternions(quat_b, n, name="quat_b")
    if normal_guess is None:
        cache = np.zeros((n, 3))
        have = np.zeros(n, dtype=np.uint8)
    else:
        try:
            cache = np.array(normal_guess, dtype=np.float64, copy=True)
        except (TypeError, ValueError):
            raise TypeError("normal_guess must be a numeric (n, 3) array") from None
        if cache.ndim == 1:
            cache = np.repeat(cache[None, :], n, axis=0)
        if cache.shape != (n, 3):
            raise ValueError(f"normal_guess must have shape ({n}, 3), got {cache.shape}")
        good = np.all(np.isfinite(cache), axis=1) & np.any(cache != 0.0, axis=1)
        cache[~good] = 0.0
        have = good.astype(np.uint8)
        cache = np.ascontiguousarray(cache)
    out = _outputs(n)
    _contact.pairs_batch(sa, pa, qa, sb, pb, qb, cache, have, tol["e_l"], tol["e_m"], tol["e_c"],
                         tol["max_iter"], tol["gjk_max_iter"], *out, threads=int(threads))
    return Contacts(*out)


def detect_walls(shape, pos, quat, plane_point, plane_normal):
    """Contact between posed grains and planes (one support call per pair).

    Parameters
    ----------
    shape : (n, 8) or (8,) float
    pos : (n, 3) or (3,) float
    quat : (n, 4) or (4,) float
    plane_point : (n, 3) or (3,) float
        A point of each plane.
    plane_normal : (n, 3) or (3,) float
        Non-zero normal of each plane pointing from the wall into the domain (towards the grain); normalised here.

    Returns
    -------
    Contacts
        ``normal`` points from the grain to the wall (``-plane_normal``); ``point_a`` is the deepest grain point,
        ``point_b`` its projection on the plane.
    """
    n = _count(shape, pos, quat, plane_point, plane_normal)
    s = as_shapes(shape, n)
    p = _rows(pos, n, "pos")
    q = as_quaternions(quat, n, name="quat")
    pp = _rows(plane_point, n, "plane_point")
    pn = _rows(plane_normal, n, "plane_normal")
    nrm = np.linalg.norm(pn, axis=1)
    if np.any(~(nrm > 0.0)):
        raise ValueError("plane_normal rows must be non-zero")
    pn = np.ascontiguousarray(pn / nrm[:, None])
    out = _outputs(n)
    _contact.walls_batch(s, p, q, pp, pn, *out)
    return Contacts(*out)


def detect_facets(shape, pos, quat, triangles, **tolerances):
    """Contact between posed grains and triangle facets.

    The facet normal is oriented towards the grain centre. When the deepest grain point along the facet normal
    projects inside the triangle the contact is a face contact (depth along the facet normal); otherwise exact GJK
    decides, and the depth of an edge/vertex contact is the minimum penetration over all directions.

    Parameters
    ----------
    shape : (n, 8) or (8,) float
    pos : (n, 3) or (3,) float
    quat : (n, 4) or (4,) float
    triangles : (n, 3, 3) or (3, 3) float
        Vertices of each triangle (rows).

    Returns
    -------
    Contacts
        ``normal`` points from the grain to the facet.
    """
    tol = _tolerances(tolerances)
    try:
        t = np.asarray(triangles, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError("triangles must be numeric (n, 3, 3)") from None
    if t.ndim == 2:
        t = t[None]
    if t.ndim != 3 or t.shape[1:] != (3, 3):
        raise ValueError(f"triangles must have shape (n, 3, 3), got {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError("triangles contain NaN or infinite values")
    n = _count(shape, pos, quat, t.reshape(len(t), 9))
    if len(t) == 1 and n != 1:
        t = np.repeat(t, n, axis=0)
    if len(t) != n:
        raise ValueError(f"triangles has {len(t)} rows, expected {n} (or 1)")
    s = as_shapes(shape, n)
    p = _rows(pos, n, "pos")
    q = as_quaternions(quat, n, name="quat")
    out = _outputs(n)
    _contact.facets_batch(s, p, q, np.ascontiguousarray(t.reshape(n, 9)), tol["e_l"], tol["e_m"], tol["e_c"],
                          tol["max_iter"], tol["gjk_max_iter"], *out)
    return Contacts(*out)


def bounding_radius(shapes, about=None):
    """Exact bounding radius of each shape about its geometric centre or about given shape-frame points.

    About the geometric centre the maximum distance has a closed form per octant (the squared distance separates
    into a longitude and a latitude factor, each maximised analytically). About another point (e.g. the
    centroid) it is the maximum over directions ``u`` of ``h(u) - u . about``, found by a monotone ascent from
    the octant extreme points.

    Parameters
    ----------
    shapes : (n, 8) or (8,) float
    about : (n, 3) or (3,) float, optional
        Shape-frame points (e.g. centroids). Default: the geometric centre.

    Returns
    -------
    (n,) float
    """
    s = as_shapes(shapes)
    n = len(s)
    out = np.empty(n)
    if about is None:
        _contact.bounding_radius_batch(s, np.zeros((1, 3)), 0, out)
    else:
        a = _rows(about, n, "about")
        _contact.bounding_radius_batch(s, a, 1, out)
    return out
