# Poly-superellipsoid geometry kernels in C doubles, callable without the GIL from other dem modules.
#
# A shape is 8 doubles: (rx+, rx-, ry+, ry-, rz+, rz-, eps1, eps2). Quaternions are (w, x, y, z) and rotate
# shape-frame vectors into the world: v_world = R(q) v_shape; pos is the world position of the geometric centre.

cdef void quat_rotate(const double* q, const double* v, double* out) noexcept nogil
cdef void quat_rotate_inv(const double* q, const double* v, double* out) noexcept nogil
cdef void support_local(const double* shape, const double* n, double* out) noexcept nogil
cdef void support_world(const double* shape, const double* pos, const double* q, const double* n,
                        double* out) noexcept nogil
cdef double log_inside_outside_local(const double* shape, const double* p) noexcept nogil
cdef double log_inside_outside_world(const double* shape, const double* pos, const double* q,
                                     const double* p) noexcept nogil
cdef void normal_local(const double* shape, const double* p, double* out) noexcept nogil
cdef double radial_distance_local(const double* shape, const double* p) noexcept nogil


cdef inline void quat_matrix(const double* q, double* R) noexcept nogil:
    # row-major rotation matrix of a UNIT quaternion (w, x, y, z): world = R local, column c = world image of axis c
    cdef double w = q[0], x = q[1], y = q[2], z = q[3]
    R[0] = 1.0 - 2.0 * (y * y + z * z)
    R[1] = 2.0 * (x * y - w * z)
    R[2] = 2.0 * (x * z + w * y)
    R[3] = 2.0 * (x * y + w * z)
    R[4] = 1.0 - 2.0 * (x * x + z * z)
    R[5] = 2.0 * (y * z - w * x)
    R[6] = 2.0 * (x * z - w * y)
    R[7] = 2.0 * (y * z + w * x)
    R[8] = 1.0 - 2.0 * (x * x + y * y)


# Signed radial distance in pow form (exp2/log2, about 7 libm calls instead of 8 log/exp/log1p and 4 divisions):
# inline here so dem._contact gets it without a cross-module call. Falls back to the log form
# (radial_distance_local) when a coordinate is tiny or huge (|p|max outside [1e-140, 1e140]) or a ratio of
# coordinate to half-axis is. Same answer as the log form to ~1e-15 relative of the surface radius.
from libc.math cimport fabs as _g_fabs, sqrt as _g_sqrt

cdef extern from "_fastmath.h" nogil:
    # inline log2 / exp2 (dem/_fastmath.h, tested in tests/test_fastmath.py): no call, no errno, below about
    # 0.51 ulp; inlined, independent chains (e.g. the two support evaluations of dem._contact) can overlap.
    # The one declaration for the dem kernels: dem._contact cimports it from here
    double _g_log2 "dem_log2"(double x)
    double _g_exp2 "dem_exp2"(double x)


cdef inline double radial_distance_pow(const double* shape, const double* p) noexcept nogil:
    # F(p) = (x^(2/e1) + y^(2/e1))^(e1/e2) + z^(2/e2) with x = |px|/rx etc.; radial = |p| - |p| F(p)^(-e2/2).
    # With xm = max(x, y), t = min/max, T = t^(2/e1), L1 = log2(1 + T), g = xm 2^(e1 L1 / 2) (so g^(2/e2) is the
    # xy term): F^(-e2/2) = 2^(-e1 L1/2 - e2 L2/2) / xm when g >= z, else 2^(-e2 L2/2) / z, L2 = log2(1 + V),
    # V = (min(g, z)/max(g, z))^(2/e2). Every exponent is of a ratio in [0, 1] or bounded by 2 in magnitude.
    cdef double ax = _g_fabs(p[0])
    cdef double ay = _g_fabs(p[1])
    cdef double az = _g_fabs(p[2])
    cdef double rx = shape[0] if p[0] >= 0.0 else shape[1]
    cdef double ry = shape[2] if p[1] >= 0.0 else shape[3]
    cdef double rz = shape[4] if p[2] >= 0.0 else shape[5]
    cdef double e1 = shape[6]
    cdef double e2 = shape[7]
    cdef double m, x, y, z, xm, pk, rk, t, T, L1, lzg, V, L2, E, s
    m = ax if ax >= ay else ay
    if az > m:
        m = az
    if not (m > 1e-140 and m < 1e140):
        return radial_distance_local(shape, p)
    x = ax / rx
    y = ay / ry
    z = az / rz
    if x >= y:
        xm = x
        pk = ax
        rk = rx
        t = y / x if x > 0.0 else 0.0
    else:
        xm = y
        pk = ay
        rk = ry
        t = x / y
    if not ((xm == 0.0 or (xm > 1e-140 and xm < 1e140)) and (z == 0.0 or (z > 1e-140 and z < 1e140))):
        return radial_distance_local(shape, p)
    s = _g_sqrt(ax * ax + ay * ay + az * az)     # |p|: no over/underflow for m in (1e-140, 1e140)
    if xm > 0.0:
        T = _g_exp2((2.0 / e1) * _g_log2(t)) if t > 0.0 else 0.0
        L1 = _g_log2(1.0 + T)
        if z > 0.0:
            lzg = _g_log2(z / xm) - 0.5 * e1 * L1      # log2(z / g)
        else:
            lzg = -1e300
    else:
        L1 = 0.0
        lzg = 1e300
    if lzg <= 0.0:
        # g >= z
        V = _g_exp2((2.0 / e2) * lzg) if lzg > -1e300 else 0.0
        L2 = _g_log2(1.0 + V)
        E = _g_exp2(-0.5 * e1 * L1 - 0.5 * e2 * L2)
    else:
        V = _g_exp2(-(2.0 / e2) * lzg) if lzg < 1e300 else 0.0
        L2 = _g_log2(1.0 + V)
        E = _g_exp2(-0.5 * e2 * L2)
        pk = az
        rk = rz
    # rho = |p| F^(-e2/2) = (|p| / pk) rk E (pk / rk is the larger of xm and z)
    return s - (s / pk) * rk * E
