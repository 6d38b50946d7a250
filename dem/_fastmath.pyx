# cython: language_level=3, boundscheck=False, wraparound=False, cdivision=True, initializedcheck=False
"""Vectorised access to the inline C math kernels of ``dem/_fastmath.h`` (private; for tests).

The kernels themselves are meant to be used from Cython through ``cdef extern from "_fastmath.h"``; this module
exposes them on NumPy arrays (:func:`log2`, :func:`exp2`, :func:`powr`, :func:`powr_fast`). Their timing loops
against the C library are in ``dem._fastmath_bench``.
"""
import numpy as np
cimport numpy as cnp

cnp.import_array()

__all__ = ["log2", "exp2", "powr", "powr_fast"]

include "_fastmath_common.pxi"


def log2(x):
    """Base-2 logarithm, elementwise, by the inline kernel ``dem_log2``.

    Parameters
    ----------
    x : array_like of float
        Input values (any shape; converted to contiguous float64).

    Returns
    -------
    numpy.ndarray
        ``log2(x)`` with the shape of ``x``; IEEE special values (``log2(0) = -inf``, ``log2(x < 0) = nan``).
    """
    a, fa = _as_flat(x)
    out = np.empty_like(fa)
    cdef const double[::1] xv = fa
    cdef double[::1] ov = out
    cdef Py_ssize_t i, n = fa.shape[0]
    with nogil:
        for i in range(n):
            ov[i] = dem_log2(xv[i])
    return out.reshape(a)


def exp2(x):
    """Base-2 exponential, elementwise, by the inline kernel ``dem_exp2``.

    Parameters
    ----------
    x : array_like of float
        Exponents (any shape; converted to contiguous float64).

    Returns
    -------
    numpy.ndarray
        ``2**x`` with the shape of ``x`` (``inf`` on overflow, gradual underflow to 0).
    """
    a, fa = _as_flat(x)
    out = np.empty_like(fa)
    cdef const double[::1] xv = fa
    cdef double[::1] ov = out
    cdef Py_ssize_t i, n = fa.shape[0]
    with nogil:
        for i in range(n):
            ov[i] = dem_exp2(xv[i])
    return out.reshape(a)


def powr(x, y):
    """Power ``x**y`` for ``x > 0``, elementwise, by the accurate inline kernel ``dem_powr``.

    Parameters
    ----------
    x : array_like of float
        Bases (``x > 0``; other values follow the IEEE 754 ``powr`` conventions).
    y : array_like of float
        Exponents, same shape as ``x`` (no broadcasting).

    Returns
    -------
    numpy.ndarray
        ``x**y`` with the shape of ``x``.

    Raises
    ------
    ValueError
        If ``x`` and ``y`` do not have the same shape.
    """
    a, fa, fb = _pair(x, y)
    out = np.empty_like(fa)
    cdef const double[::1] xv = fa
    cdef const double[::1] yv = fb
    cdef double[::1] ov = out
    cdef Py_ssize_t i, n = fa.shape[0]
    with nogil:
        for i in range(n):
            ov[i] = dem_powr(xv[i], yv[i])
    return out.reshape(a)


def powr_fast(x, y):
    """Power ``x**y`` as ``exp2(y * log2(x))`` with the inline kernels (``dem_powr_fast``; less accurate).

    Parameters
    ----------
    x : array_like of float
        Bases (``x > 0``).
    y : array_like of float
        Exponents, same shape as ``x`` (no broadcasting).

    Returns
    -------
    numpy.ndarray
        ``x**y`` with the shape of ``x``.

    Raises
    ------
    ValueError
        If ``x`` and ``y`` do not have the same shape.
    """
    a, fa, fb = _pair(x, y)
    out = np.empty_like(fa)
    cdef const double[::1] xv = fa
    cdef const double[::1] yv = fb
    cdef double[::1] ov = out
    cdef Py_ssize_t i, n = fa.shape[0]
    with nogil:
        for i in range(n):
            ov[i] = dem_powr_fast(xv[i], yv[i])
    return out.reshape(a)
