# cython: language_level=3, boundscheck=False, wraparound=False, cdivision=True, initializedcheck=False
"""Python entry points to single kernels of ``morpho._clump_cy``, for the tests (private; not used by the
library).

The kernel is not copied: this module includes the same source as ``morpho._clump_cy`` (``morpho/_fexp.pxi``).
"""
import numpy as np

include "_fexp.pxi"


def fast_exp(const double[::1] z):
    """(n,) float: the kernels' inlined ``exp`` (tested against ``numpy.exp``)."""
    out = np.empty(z.shape[0])
    cdef double[::1] o = out
    cdef Py_ssize_t i
    for i in range(z.shape[0]):
        o[i] = _fexp(z[i])
    return out
