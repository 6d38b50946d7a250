# The inline kernels of dem/_fastmath.h and the argument handling of their NumPy front ends (included by
# dem/_fastmath.pyx and dem/_fastmath_bench.pyx).

cdef extern from "_fastmath.h" nogil:
    double dem_log2(double x) noexcept
    double dem_exp2(double x) noexcept
    double dem_powr(double x, double y) noexcept
    double dem_powr_fast(double x, double y) noexcept


def _as_flat(x):
    # (original shape, contiguous float64 1-d copy or view)
    a = np.asarray(x, dtype=np.float64)
    return a.shape, np.ascontiguousarray(a.reshape(-1))


def _pair(x, y):
    a, fa = _as_flat(x)
    b, fb = _as_flat(y)
    if a != b:
        raise ValueError(f"x and y must have the same shape, got {a} and {b}")
    return a, fa, fb
