# cython: language_level=3, boundscheck=False, wraparound=False, cdivision=True, initializedcheck=False
"""Timing loops of the inline C math kernels of ``dem/_fastmath.h`` against the C library (private; for
``scripts/bench_fastmath.py`` and the tests).

:func:`bench_throughput` and :func:`bench_latency` time ``log2``, ``exp2`` and ``pow`` (ours and libm's) in C loops
without the GIL; :func:`apply` evaluates any of the timed kernels, libm's included, on arrays.
"""
from libc.math cimport log2 as libm_log2, exp2 as libm_exp2, pow as libm_pow
from dem._clock cimport now as _now

import numpy as np
cimport numpy as cnp

cnp.import_array()

__all__ = ["KERNELS", "apply", "bench_throughput", "bench_latency"]

#: Kernel names accepted by :func:`apply` and the ``bench_*`` loops, with their number of arguments.
#: ``baseline`` is the identity (loop and glue overhead only).
KERNELS = {
    "dem_log2": 1, "dem_exp2": 1, "dem_powr": 2, "dem_powr_fast": 2,
    "libm_log2": 1, "libm_exp2": 1, "libm_pow": 2, "libm_exp2_log2": 2,
    "baseline": 1,
}

cdef enum:
    K_DEM_LOG2, K_DEM_EXP2, K_DEM_POWR, K_DEM_POWR_FAST, K_LIBM_LOG2, K_LIBM_EXP2, K_LIBM_POW, K_LIBM_EXP2_LOG2, \
        K_BASELINE

_KERNEL_IDS = {
    "dem_log2": K_DEM_LOG2, "dem_exp2": K_DEM_EXP2, "dem_powr": K_DEM_POWR, "dem_powr_fast": K_DEM_POWR_FAST,
    "libm_log2": K_LIBM_LOG2, "libm_exp2": K_LIBM_EXP2, "libm_pow": K_LIBM_POW,
    "libm_exp2_log2": K_LIBM_EXP2_LOG2, "baseline": K_BASELINE,
}

# written by the benchmark loops so that the compiler cannot drop the timed work
cdef double _sink = 0.0


include "_fastmath_common.pxi"


def _kernel_id(kernel, y):
    try:
        kid = _KERNEL_IDS[kernel]
    except KeyError:
        raise ValueError(f"unknown kernel {kernel!r}; expected one of {sorted(_KERNEL_IDS)}") from None
    if (KERNELS[kernel] == 2) != (y is not None):
        raise ValueError(f"kernel {kernel!r} takes {KERNELS[kernel]} argument(s)")
    return kid


cdef void _throughput_loop(int kid, const double* x, const double* y, double* out, Py_ssize_t n,
                           Py_ssize_t repeat) noexcept nogil:
    # one explicit loop per kernel, so that each inline kernel is compiled (and scheduled) inside its own loop
    cdef Py_ssize_t i, rep
    for rep in range(repeat):
        if kid == K_DEM_LOG2:
            for i in range(n):
                out[i] = dem_log2(x[i])
        elif kid == K_DEM_EXP2:
            for i in range(n):
                out[i] = dem_exp2(x[i])
        elif kid == K_DEM_POWR:
            for i in range(n):
                out[i] = dem_powr(x[i], y[i])
        elif kid == K_DEM_POWR_FAST:
            for i in range(n):
                out[i] = dem_powr_fast(x[i], y[i])
        elif kid == K_LIBM_LOG2:
            for i in range(n):
                out[i] = libm_log2(x[i])
        elif kid == K_LIBM_EXP2:
            for i in range(n):
                out[i] = libm_exp2(x[i])
        elif kid == K_LIBM_POW:
            for i in range(n):
                out[i] = libm_pow(x[i], y[i])
        elif kid == K_LIBM_EXP2_LOG2:
            for i in range(n):
                out[i] = libm_exp2(y[i] * libm_log2(x[i]))
        else:
            for i in range(n):
                out[i] = x[i]


def apply(kernel, x, y=None):
    """Evaluate one of the benchmark kernels elementwise (libm's functions included, for accuracy comparisons).

    Parameters
    ----------
    kernel : str
        One of :data:`KERNELS`.
    x, y : array_like of float
        Arguments (``y`` only for the two-argument kernels, same shape as ``x``).

    Returns
    -------
    numpy.ndarray
        ``f(x [, y])`` with the shape of ``x``.
    """
    kid = _kernel_id(kernel, y)
    if y is None:
        a, fa = _as_flat(x)
        fb = fa
    else:
        a, fa, fb = _pair(x, y)
    out = np.empty_like(fa)
    if fa.shape[0] == 0:
        return out.reshape(a)
    cdef const double[::1] xv = fa
    cdef const double[::1] yv = fb
    cdef double[::1] ov = out
    cdef Py_ssize_t n = fa.shape[0]
    cdef int k = kid
    with nogil:
        _throughput_loop(k, &xv[0], &yv[0], &ov[0], n, 1)
    return out.reshape(a)


def bench_throughput(kernel, x, y=None, Py_ssize_t repeat=1):
    """Time ``out[i] = f(x[i] [, y[i]])`` over the arrays, ``repeat`` times, in C without the GIL.

    Parameters
    ----------
    kernel : str
        One of :data:`KERNELS`.
    x, y : array_like of float
        Arguments (``y`` only for the two-argument kernels, same shape as ``x``); keep them small enough for the
        L1 cache (a few thousand elements) to time the arithmetic.
    repeat : int
        Number of passes over the arrays.

    Returns
    -------
    float
        Nanoseconds per call (independent calls: throughput).
    """
    global _sink
    kid = _kernel_id(kernel, y)
    if y is None:
        a, fa = _as_flat(x)
        fb = fa
    else:
        a, fa, fb = _pair(x, y)
    if repeat < 1 or fa.shape[0] == 0:
        raise ValueError("need repeat >= 1 and a non-empty x")
    out = np.empty_like(fa)
    cdef const double[::1] xv = fa
    cdef const double[::1] yv = fb
    cdef double[::1] ov = out
    cdef Py_ssize_t n = fa.shape[0]
    cdef int k = kid
    cdef double t0, t1
    with nogil:
        t0 = _now()
        _throughput_loop(k, &xv[0], &yv[0], &ov[0], n, repeat)
        t1 = _now()
        _sink += ov[n - 1]
    return (t1 - t0) * 1e9 / (n * repeat)


cdef double _latency_loop(int kid, const double* a, const double* b, Py_ssize_t n, Py_ssize_t steps,
                          double eps) noexcept nogil:
    # v <- a[j] + eps * f(v [, b[j]]): each call depends on the previous result through one multiply and one add;
    # one explicit loop per kernel, as in _throughput_loop
    cdef Py_ssize_t s, j = 0
    cdef double v = a[0]
    if kid == K_DEM_LOG2:
        for s in range(steps):
            v = a[j] + eps * dem_log2(v)
            j += 1
            if j == n:
                j = 0
    elif kid == K_DEM_EXP2:
        for s in range(steps):
            v = a[j] + eps * dem_exp2(v)
            j += 1
            if j == n:
                j = 0
    elif kid == K_DEM_POWR:
        for s in range(steps):
            v = a[j] + eps * dem_powr(v, b[j])
            j += 1
            if j == n:
                j = 0
    elif kid == K_DEM_POWR_FAST:
        for s in range(steps):
            v = a[j] + eps * dem_powr_fast(v, b[j])
            j += 1
            if j == n:
                j = 0
    elif kid == K_LIBM_LOG2:
        for s in range(steps):
            v = a[j] + eps * libm_log2(v)
            j += 1
            if j == n:
                j = 0
    elif kid == K_LIBM_EXP2:
        for s in range(steps):
            v = a[j] + eps * libm_exp2(v)
            j += 1
            if j == n:
                j = 0
    elif kid == K_LIBM_POW:
        for s in range(steps):
            v = a[j] + eps * libm_pow(v, b[j])
            j += 1
            if j == n:
                j = 0
    elif kid == K_LIBM_EXP2_LOG2:
        for s in range(steps):
            v = a[j] + eps * libm_exp2(b[j] * libm_log2(v))
            j += 1
            if j == n:
                j = 0
    else:
        for s in range(steps):
            v = a[j] + eps * v
            j += 1
            if j == n:
                j = 0
    return v


def bench_latency(kernel, a, b=None, Py_ssize_t steps=100000, double eps=2.0 ** -40):
    """Time a dependent chain ``v <- a[j] + eps * f(v [, b[j]])`` (``j`` cycling over the arrays) in C without the
    GIL.

    Parameters
    ----------
    kernel : str
        One of :data:`KERNELS`; ``"baseline"`` (``f(v) = v``) measures the glue (one multiply, one add, the loop).
    a : array_like of float
        Offsets; ``v`` stays within ``eps |f|`` of them, so they set the argument distribution.
    b : array_like of float, optional
        Second arguments (exponents) of the two-argument kernels, same shape as ``a``.
    steps : int
        Length of the chain.
    eps : float
        Coupling of each result into the next argument (small, so the arguments follow ``a``).

    Returns
    -------
    float
        Nanoseconds per step (latency of the kernel plus the glue).
    """
    global _sink
    kid = _kernel_id(kernel, b)
    if b is None:
        A, fa = _as_flat(a)
        fb = fa
    else:
        A, fa, fb = _pair(a, b)
    if steps < 1 or fa.shape[0] == 0:
        raise ValueError("need steps >= 1 and a non-empty a")
    cdef const double[::1] av = fa
    cdef const double[::1] bv = fb
    cdef Py_ssize_t n = fa.shape[0]
    cdef int k = kid
    cdef double t0, t1, v
    with nogil:
        t0 = _now()
        v = _latency_loop(k, &av[0], &bv[0], n, steps, eps)
        t1 = _now()
        _sink += v
    return (t1 - t0) * 1e9 / steps
