# cython: language_level=3, boundscheck=False, wraparound=False, cdivision=True
"""Python entry points to single kernels of ``dem._geometry``, for the tests (private; not used by the library).

:func:`radial_batch_log` evaluates the log form of the radial distance (``radial_distance_local``, the fallback of
the exp2/log2 form ``radial_distance_pow`` that :func:`dem.geometry.radial_distance` uses) through the compiled
kernel cimported from ``dem/_geometry.pxd``: what is tested is what the narrow phase calls.
"""
from cython.parallel cimport prange

from dem._geometry cimport radial_distance_local


def radial_batch_log(const double[:, ::1] shapes, const double[:, ::1] pts, double[::1] out):
    """Radial distance of ``pts`` (n, 3) to the shapes (n, 8) or (1, 8), log form, into ``out`` (n,)."""
    cdef Py_ssize_t i, n = pts.shape[0]
    cdef Py_ssize_t stride = 0 if shapes.shape[0] == 1 else 1
    for i in prange(n, nogil=True, schedule="static"):
        out[i] = radial_distance_local(&shapes[i * stride, 0], &pts[i, 0])
