# Inline 3-vector and quaternion helpers shared by the compiled dem modules (one set for every .pyx).
#
# Vectors are 3 contiguous doubles, quaternions 4 (w, x, y, z). Everything is inline: cimporting this file puts the
# code in the caller's C unit (no cross-module call), and the arithmetic is written out in a fixed order so that
# every module rounds alike.
from libc.math cimport sqrt as _v_sqrt, INFINITY as _V_INF


cdef inline double v_dot(const double* a, const double* b) noexcept nogil:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


cdef inline double v_norm(const double* a) noexcept nogil:
    return _v_sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


cdef inline void v_cross(const double* a, const double* b, double* out) noexcept nogil:
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]


cdef inline int v_normalize(double* a) noexcept nogil:
    """Scale a to unit length; a zero, infinite or NaN vector becomes +x and 0 is returned (1 otherwise)."""
    cdef double n = v_norm(a)
    if not (n > 0.0) or n == _V_INF:
        a[0] = 1.0
        a[1] = 0.0
        a[2] = 0.0
        return 0
    a[0] /= n
    a[1] /= n
    a[2] /= n
    return 1


cdef inline double v_cap(double* v, double n2, double vmax) noexcept nogil:
    """Scale v (squared length ``n2``) down to length ``vmax`` when it is longer (a zero-length v with vmax < 0
    becomes 0); returns the squared length after."""
    cdef double sc
    if n2 > vmax * vmax:
        sc = vmax / _v_sqrt(n2) if n2 > 0.0 else 0.0
        v[0] *= sc
        v[1] *= sc
        v[2] *= sc
        return vmax * vmax
    return n2


cdef inline void v_copy(const double* a, double* out) noexcept nogil:
    out[0] = a[0]
    out[1] = a[1]
    out[2] = a[2]


cdef inline void v_zero(double* a) noexcept nogil:
    a[0] = 0.0
    a[1] = 0.0
    a[2] = 0.0


cdef inline void q_mul(const double* a, const double* b, double* out) noexcept nogil:
    """Hamilton product a b of (w, x, y, z) quaternions."""
    out[0] = a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3]
    out[1] = a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2]
    out[2] = a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1]
    out[3] = a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0]


cdef inline void m_vec(const double* R, const double* v, double* out) noexcept nogil:
    """out = R v for a row-major 3 x 3 matrix R."""
    out[0] = R[0] * v[0] + R[1] * v[1] + R[2] * v[2]
    out[1] = R[3] * v[0] + R[4] * v[1] + R[5] * v[2]
    out[2] = R[6] * v[0] + R[7] * v[1] + R[8] * v[2]


cdef inline void mt_vec(const double* R, const double* v, double* out) noexcept nogil:
    """out = R^T v for a row-major 3 x 3 matrix R."""
    out[0] = R[0] * v[0] + R[3] * v[1] + R[6] * v[2]
    out[1] = R[1] * v[0] + R[4] * v[1] + R[7] * v[2]
    out[2] = R[2] * v[0] + R[5] * v[1] + R[8] * v[2]


cdef inline void q_rotate(const double* q, const double* v, double* out) noexcept nogil:
    """out = q v q* for a unit (w, x, y, z) quaternion: v + 2 w (u x v) + 2 u x (u x v), u = (x, y, z). Inline for
    the per-particle integration; dem._geometry.quat_rotate exports it to the other extensions."""
    cdef double tx = 2.0 * (q[2] * v[2] - q[3] * v[1])
    cdef double ty = 2.0 * (q[3] * v[0] - q[1] * v[2])
    cdef double tz = 2.0 * (q[1] * v[1] - q[2] * v[0])
    out[0] = v[0] + q[0] * tx + (q[2] * tz - q[3] * ty)
    out[1] = v[1] + q[0] * ty + (q[3] * tx - q[1] * tz)
    out[2] = v[2] + q[0] * tz + (q[1] * ty - q[2] * tx)


cdef inline void q_rotate_inv(const double* q, const double* v, double* out) noexcept nogil:
    """out = q* v q (the inverse rotation of q_rotate; exported as dem._geometry.quat_rotate_inv)."""
    cdef double qc[4]
    qc[0] = q[0]
    qc[1] = -q[1]
    qc[2] = -q[2]
    qc[3] = -q[3]
    q_rotate(qc, v, out)
