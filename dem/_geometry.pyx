# cython: language_level=3, boundscheck=False, wraparound=False, cdivision=True
"""Compiled poly-superellipsoid geometry kernels (private; use :mod:`dem.geometry`).

C translations of the NumPy reference kernels in :mod:`morpho.geometry`: the support function in the
overflow-free log form, the inside-outside function as ``log F`` and the gradient normal. All run without the GIL;
the batch wrappers loop with ``prange`` (OpenMP when compiled with it, serial otherwise).
"""
from cython.parallel cimport prange
from libc.math cimport exp, log, fabs, sqrt, INFINITY, fmax, log1p
import numpy as np
cimport numpy as cnp
from dem._vec cimport q_rotate, q_rotate_inv

cnp.import_array()


cdef inline double _logaddexp(double a, double b) noexcept nogil:
    cdef double m
    if a == -INFINITY:
        return b
    if b == -INFINITY:
        return a
    m = fmax(a, b)
    return m + log1p(exp(-fabs(a - b)))


cdef inline double _log0(double x) noexcept nogil:
    if x <= 0.0:
        return -INFINITY
    return log(x)


cdef void quat_rotate(const double* q, const double* v, double* out) noexcept nogil:
    # q v q* for a unit q (the inline kernel of dem/_vec.pxd, exported for the other extensions)
    q_rotate(q, v, out)


cdef void quat_rotate_inv(const double* q, const double* v, double* out) noexcept nogil:
    q_rotate_inv(q, v, out)


cdef inline double _log_lp_norm(double la, double lb, double q) noexcept nogil:
    # log((a^q + b^q)^(1/q)) from the logs of a and b (either may be -inf), without overflow
    return _logaddexp(q * la, q * lb) / q


cdef void support_local(const double* shape, const double* n, double* out) noexcept nogil:
    # overflow-free support point (see morpho.geometry.support): everything from log a = log|nx| + log rx
    cdef double rx = shape[0] if n[0] >= 0.0 else shape[1]
    cdef double ry = shape[2] if n[1] >= 0.0 else shape[3]
    cdef double rz = shape[4] if n[2] >= 0.0 else shape[5]
    cdef double e1 = shape[6]
    cdef double e2 = shape[7]
    cdef double k1 = e1 / (2.0 - e1)
    cdef double k2 = e2 / (2.0 - e2)
    cdef double la = _log0(fabs(n[0])) + log(rx)
    cdef double lb = _log0(fabs(n[1])) + log(ry)
    cdef double lc = _log0(fabs(n[2])) + log(rz)
    cdef double lg = _log_lp_norm(la, lb, 2.0 / (2.0 - e1))
    cdef double lh
    if lg == -INFINITY:
        out[0] = 0.0
        out[1] = 0.0
        out[2] = rz if n[2] >= 0.0 else -rz
        return
    lh = _log_lp_norm(lg, lc, 2.0 / (2.0 - e2))
    out[0] = exp(k2 * (lg - lh) + k1 * (la - lg)) * rx
    out[1] = exp(k2 * (lg - lh) + k1 * (lb - lg)) * ry
    out[2] = exp(k2 * (lc - lh)) * rz
    if n[0] < 0.0:
        out[0] = -out[0]
    if n[1] < 0.0:
        out[1] = -out[1]
    if n[2] < 0.0:
        out[2] = -out[2]


cdef void support_world(const double* shape, const double* pos, const double* q, const double* n,
                        double* out) noexcept nogil:
    cdef double nl[3]
    cdef double sl[3]
    quat_rotate_inv(q, n, nl)
    support_local(shape, nl, sl)
    quat_rotate(q, sl, out)
    out[0] += pos[0]
    out[1] += pos[1]
    out[2] += pos[2]


cdef inline void _log_parts(const double* shape, const double* p, double* log_a, double* lx, double* ly,
                            double* lz) noexcept nogil:
    cdef double rx = shape[0] if p[0] >= 0.0 else shape[1]
    cdef double ry = shape[2] if p[1] >= 0.0 else shape[3]
    cdef double e1 = shape[6]
    lx[0] = _log0(fabs(p[0]) / rx)
    ly[0] = _log0(fabs(p[1]) / ry)
    lz[0] = _log0(fabs(p[2]) / (shape[4] if p[2] >= 0.0 else shape[5]))
    log_a[0] = _logaddexp((2.0 / e1) * lx[0], (2.0 / e1) * ly[0])


cdef double log_inside_outside_local(const double* shape, const double* p) noexcept nogil:
    cdef double log_a, lx, ly, lz
    _log_parts(shape, p, &log_a, &lx, &ly, &lz)
    return _logaddexp((shape[6] / shape[7]) * log_a, (2.0 / shape[7]) * lz)


cdef double log_inside_outside_world(const double* shape, const double* pos, const double* q,
                                     const double* p) noexcept nogil:
    cdef double d[3]
    cdef double pl[3]
    d[0] = p[0] - pos[0]
    d[1] = p[1] - pos[1]
    d[2] = p[2] - pos[2]
    quat_rotate_inv(q, d, pl)
    return log_inside_outside_local(shape, pl)


cdef double radial_distance_local(const double* shape, const double* p) noexcept nogil:
    # max-scaled norm: neither 1e300 nor 1e-200 coordinates over/underflow
    cdef double m = fmax(fabs(p[0]), fmax(fabs(p[1]), fabs(p[2])))
    cdef double u[3]
    cdef double rmin, s, nrm
    cdef int k
    if m == 0.0:
        rmin = shape[0]
        for k in range(1, 6):
            if shape[k] < rmin:
                rmin = shape[k]
        return -rmin
    u[0] = p[0] / m
    u[1] = p[1] / m
    u[2] = p[2] / m
    s = sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
    nrm = m * s
    u[0] /= s
    u[1] /= s
    u[2] /= s
    return nrm - exp(-0.5 * shape[7] * log_inside_outside_local(shape, u))


cdef void normal_local(const double* shape, const double* p, double* out) noexcept nogil:
    cdef double log_a, lx, ly, lz, gx, gy, gz, gmax, nrm
    cdef double e1 = shape[6]
    cdef double e2 = shape[7]
    _log_parts(shape, p, &log_a, &lx, &ly, &lz)
    gx = -INFINITY
    gy = -INFINITY
    gz = -INFINITY
    if lx > -INFINITY:
        gx = (e1 / e2 - 1.0) * log_a + (2.0 / e1 - 1.0) * lx - log(shape[0] if p[0] >= 0.0 else shape[1])
    if ly > -INFINITY:
        gy = (e1 / e2 - 1.0) * log_a + (2.0 / e1 - 1.0) * ly - log(shape[2] if p[1] >= 0.0 else shape[3])
    if lz > -INFINITY:
        gz = (2.0 / e2 - 1.0) * lz - log(shape[4] if p[2] >= 0.0 else shape[5])
    gmax = fmax(gx, fmax(gy, gz))
    if gmax == -INFINITY:
        out[0] = 0.0
        out[1] = 0.0
        out[2] = 1.0
        return
    out[0] = exp(gx - gmax) if p[0] >= 0.0 else -exp(gx - gmax)
    out[1] = exp(gy - gmax) if p[1] >= 0.0 else -exp(gy - gmax)
    out[2] = exp(gz - gmax) if p[2] >= 0.0 else -exp(gz - gmax)
    nrm = sqrt(out[0] * out[0] + out[1] * out[1] + out[2] * out[2])
    out[0] /= nrm
    out[1] /= nrm
    out[2] /= nrm


# --------------------------------------------------------------------------- batch wrappers (private)
def support_batch(const double[:, ::1] shapes, const double[:, ::1] dirs, double[:, ::1] out):
    cdef Py_ssize_t i, n = dirs.shape[0]
    cdef Py_ssize_t stride = 0 if shapes.shape[0] == 1 else 1
    for i in prange(n, nogil=True, schedule="static"):
        support_local(&shapes[i * stride, 0], &dirs[i, 0], &out[i, 0])


def support_world_batch(const double[:, ::1] shapes, const double[:, ::1] pos, const double[:, ::1] quat,
                        const double[:, ::1] dirs, double[:, ::1] out):
    cdef Py_ssize_t i, n = dirs.shape[0]
    for i in prange(n, nogil=True, schedule="static"):
        support_world(&shapes[i, 0], &pos[i, 0], &quat[i, 0], &dirs[i, 0], &out[i, 0])


def log_io_batch(const double[:, ::1] shapes, const double[:, ::1] pts, double[::1] out):
    cdef Py_ssize_t i, n = pts.shape[0]
    cdef Py_ssize_t stride = 0 if shapes.shape[0] == 1 else 1
    for i in prange(n, nogil=True, schedule="static"):
        out[i] = log_inside_outside_local(&shapes[i * stride, 0], &pts[i, 0])


def normal_batch(const double[:, ::1] shapes, const double[:, ::1] pts, double[:, ::1] out):
    cdef Py_ssize_t i, n = pts.shape[0]
    cdef Py_ssize_t stride = 0 if shapes.shape[0] == 1 else 1
    for i in prange(n, nogil=True, schedule="static"):
        normal_local(&shapes[i * stride, 0], &pts[i, 0], &out[i, 0])


def radial_batch(const double[:, ::1] shapes, const double[:, ::1] pts, double[::1] out):
    cdef Py_ssize_t i, n = pts.shape[0]
    cdef Py_ssize_t stride = 0 if shapes.shape[0] == 1 else 1
    for i in prange(n, nogil=True, schedule="static"):
        out[i] = radial_distance_pow(&shapes[i * stride, 0], &pts[i, 0])
